"""Frames per second of ``prepare --build`` against the released recipe's preprocessing, on one raw tree, in one run.

    python benchmarks/prepare.py DPDN_CHECKOUT SPD_CHECKOUT                 # a synthetic raw tree in a temp dir
    python benchmarks/prepare.py DPDN SPD --n-train 200 --workers 2 --tree /tmp/raw
    python benchmarks/prepare.py DPDN SPD --tree data --no-reference        # ours alone, on a real download

``DPDN_CHECKOUT`` / ``SPD_CHECKOUT``: JiehongLin/Self-DPDN and mentian/object-deformnet, a work tree or a git
directory; the reference runs as ``tests/data/raw_nocs/make_raw_reference.py`` runs it (the pinned commits,
sha256-checked, its imports stubbed, its draws from a seeded generator, the NumPy 2 depth decode mended), on a
copy of the tree, in one fresh Python process. Ours runs ``agpose.data.build_nocs.build`` on another copy, from
a fresh process as the command does, with ``--workers`` processes (default: the cores).

``--rounds R`` (default 2) runs the reference once and then ours ``--our-runs K`` times (default 4), R times over,
each run in a fresh process on a fresh copy: the two sides share the machine's slower and faster minutes, and
ours, ten times faster, is timed over a span of about the reference's (this machine's speed moves by 10-20%
within a minute; one run of ours lasts seconds). The ratios pool the runs (work and seconds summed per side),
and each round's ratios are printed too. Printed per stage, for each side and round: the work done and
its rate. Frames (S2-S5: lists, parsing, CAMERA RANSAC + Umeyama, REAL PnP) count the training frames that exist
on disk; models (S1) the meshes. The tree is written by ``python -m agpose.data.synthetic --layout nocs-raw``
(``--n-train`` frames per training split; its test splits and models are kept small, ``--n-models`` per
category). The goal (issue 38): ours at least 10x the reference's frames per second on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MAKER = REPO / "tests" / "data" / "raw_nocs" / "make_raw_reference.py"


def load_maker():
    sys.path.insert(0, str(REPO / "tests"))
    from script_modules import load_script

    return load_script(MAKER, "agpose_make_raw_reference")


def training_frames(root: Path, source: str) -> int:
    """Training frames of a source that exist on disk (the reference also visits the listed absent ones)."""
    return sum(1 for _ in (root / source / "train").rglob("*_color.png"))


STAGES = ("models (S1)", "camera/train frames (S4)", "real/train frames (S5)")
#: the real download's training frames: 275,000 CAMERA and about 4,300 REAL
DOWNLOAD_MIX = {"camera/train frames (S4)": 275_000, "real/train frames (S5)": 4_300}


def time_reference(checkouts: tuple[Path, Path], tree: Path, dest: Path, n_models: int, per_split: dict) -> dict:
    """The reference on a copy of the tree: ``stage -> (count, seconds)``."""
    maker = load_maker()
    ref = maker.import_reference(maker.read_sources(*checkouts, dest.with_name(dest.name + "-code")))
    _, timings = maker.run_reference(ref, tree, dest, maker.SEEDS["A"])
    s = timings["seconds"]
    return {
        STAGES[0]: (n_models, s["S1 save_nocs_model_to_file"]),
        STAGES[1]: (per_split["camera/train"], s["S4 annotate_camera_train"]),
        STAGES[2]: (per_split["real/train"], s["S5 annotate_real_train"]),
    }


def time_ours(tree: Path, dest: Path, workers: int, per_split: dict) -> dict:
    """``prepare --build`` on a copy of the tree: ``stage -> (count, seconds)``."""
    from agpose.data import build_nocs

    shutil.copytree(tree, dest, symlinks=True)
    summary = build_nocs.build(dest, workers=workers, progress=False, log=lambda *_: None)
    assert summary is not None
    st = summary.stages
    return {
        STAGES[0]: st["models"],
        STAGES[1]: (per_split["camera/train"], st["frames camera/train"][1]),
        STAGES[2]: (per_split["real/train"], st["frames real/train"][1]),
    }


def in_fresh_process(fn, *args):
    """``fn(*args)`` in a new Python process, as a user's command runs: nothing of this process's heap, threads
    or imports (the generator's, the other side's) carries over into the timing (forked from a process that had
    run the reference, our workers labelled about 10% fewer CAMERA frames a second)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as ex:
        return ex.submit(fn, *args).result()


def pooled(runs: list[dict]) -> dict:
    """Runs pooled: ``stage -> (count, seconds)`` summed over them."""
    return {k: (sum(r[k][0] for r in runs), sum(r[k][1] for r in runs)) for k in STAGES}


def print_report(rows: list[tuple[str, dict]], ref_runs: list[dict], our_runs: list[dict]) -> None:
    print(f"\n| {'run':<28} | {'stage':<26} | count | seconds |  per s |")
    print(f"|{'-' * 30}|{'-' * 28}|-------|---------|--------|")
    for name, stages in rows:
        for stage, (n, sec) in stages.items():
            print(f"| {name:<28} | {stage:<26} | {n:5d} | {sec:7.2f} | {n / sec:6.1f} |")
    if not ref_runs:
        return
    rate = {
        side: {k: n / sec for k, (n, sec) in pooled(runs).items()}
        for side, runs in (("ref", ref_runs), ("our", our_runs))
    }
    ratios = {k: rate["our"][k] / rate["ref"][k] for k in STAGES}
    per_round = [{k: (o[k][0] / o[k][1]) / (r[k][0] / r[k][1]) for k in STAGES} for r, o in zip(ref_runs, our_runs)]
    print(
        f"\nours / reference, per second, {len(ref_runs)} rounds pooled: "
        + ", ".join(f"{k} {v:.1f}x" for k, v in ratios.items())
    )
    if len(per_round) > 1:
        print("each round: " + "; ".join(", ".join(f"{v:.1f}x" for v in r.values()) for r in per_round))
    t_ref = sum(n / rate["ref"][k] for k, n in DOWNLOAD_MIX.items())
    t_our = sum(n / rate["our"][k] for k, n in DOWNLOAD_MIX.items())
    print(f"the downloads' training frames at these rates: reference {t_ref / 3600:.1f} h, ours {t_our / 60:.1f} min "
          f"({t_ref / t_our:.1f}x)")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("dpdn", type=Path, nargs="?", help="Self-DPDN checkout (work tree or git dir)")
    p.add_argument("spd", type=Path, nargs="?", help="object-deformnet (SPD) checkout")
    p.add_argument("--tree", type=Path, default=None, help="a raw tree to use (default: generate one)")
    p.add_argument("--n-train", type=int, default=120, help="generated frames per training split (default 120)")
    p.add_argument("--n-models", type=int, default=2, help="generated models per category and split (default 2)")
    p.add_argument("--seed", type=int, default=31, help="generator seed")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="our processes (default: the cores)")
    p.add_argument("--rounds", type=int, default=2, help="reference-then-ours rounds, pooled (default 2)")
    p.add_argument("--our-runs", type=int, default=4, help="runs of ours in each round (default 4)")
    p.add_argument("--no-reference", action="store_true", help="time ours alone")
    a = p.parse_args(argv)
    if not a.no_reference and (a.dpdn is None or a.spd is None):
        p.error("give DPDN_CHECKOUT and SPD_CHECKOUT (or --no-reference)")
    from agpose.data import build_nocs
    from agpose.data.synthetic import generate

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        tree = a.tree
        if tree is None:
            t0 = time.perf_counter()
            tree = generate(
                work / "tree", n_train=a.n_train, n_test=4, seed=a.seed, layout="nocs-raw",
                n_models_train=a.n_models, n_models_test=1, progress=False,
            )  # fmt: skip
            print(f"raw tree: {tree} ({time.perf_counter() - t0:.1f} s to generate)")
        per_split = {f"{s}/train": training_frames(tree, s) for s in ("camera", "real")}
        n_models = len(build_nocs.model_jobs(tree))
        print(f"{sum(per_split.values())} training frames on disk, {n_models} meshes; "
              f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")  # fmt: skip
        rows, ref_runs, our_runs = [], [], []
        for r in range(a.rounds):  # each side in a fresh process, on a fresh copy
            if not a.no_reference:
                args = ((a.dpdn, a.spd), tree, work / f"reference-{r}", n_models, per_split)
                ref_runs.append(in_fresh_process(time_reference, *args))
                rows.append((f"reference (1 process), {r + 1}", ref_runs[-1]))
            shutil.rmtree(work / f"reference-{r}", ignore_errors=True)
            mine = []
            for k in range(a.our_runs):
                mine.append(in_fresh_process(time_ours, tree, work / f"ours-{r}-{k}", a.workers, per_split))
                rows.append((f"agpose ({a.workers} processes), {r + 1}.{k + 1}", mine[-1]))
                shutil.rmtree(work / f"ours-{r}-{k}", ignore_errors=True)
            our_runs.append(pooled(mine))
    print_report(rows, ref_runs, our_runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
