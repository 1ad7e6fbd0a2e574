"""Held-out rotation error per category against the optimiser step, from a run's weight snapshots.

    python sweeps/results/heading_cpu/heading_curve.py RUN_DIR [RUN_DIR ...] [--items 192] [-o heading_curve]
        [--keep OLD.csv]

Each RUN_DIR is a run folder whose ``snapshots/step=*.ckpt`` were written during training, e.g. by adding
``'+callbacks.snapshots={_target_:lightning.pytorch.callbacks.ModelCheckpoint,dirpath:${paths.output_dir}/snapshots,filename:"{step}",every_n_train_steps:150,save_top_k:-1,save_weights_only:true}'``
to the training command (its step count must differ from ``callbacks.last_checkpoint.every_n_train_steps``,
50 in the recipes: Lightning refuses two checkpoint callbacks of one state key). For every snapshot it runs
:func:`rotation_errors.errors` (``../rotation_cpu_budget/rotation_errors.py``) on ``--items`` instances of the
held-out REAL-like test frames (GT box and mask, eval mode) and records per category the median error of the
regressed rotation (camera, laptop, mug: the full rotation, heading included; bottle, bowl, can: the up axis)
and of the keypoint-NOCS fit. Writes ``<out>.csv`` (run, step, samples seen, category, both medians, share of
the regressed errors under 10 degrees) and ``<out>.png`` (one panel per run: the regressed medians solid, the
fit dashed, against the samples seen), and prints the table as markdown. The errors of each snapshot are
kept beside it (``step=N.heading<items>.json``), so a later call evaluates only the new snapshots; ``--keep`` takes
the rows of the runs of an earlier ``<out>.csv`` that are not among RUN_DIR (their snapshots may be gone) into the
new table and figure, first. Run it from a folder whose
``data/synthetic`` is the run's data tree (the run's config names ``data/synthetic`` relative to it).
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import re
from pathlib import Path

import numpy as np
from hydra.utils import instantiate
from omegaconf import OmegaConf

import agpose  # noqa: F401  (registers the config resolvers)
from agpose.checkpoint import read_checkpoint
from agpose.data import nocs
from agpose.data.constants import REAL_INTRINSICS
from agpose.geometry import CATEGORIES

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location(
    "rotation_errors", HERE.parent / "rotation_cpu_budget/rotation_errors.py"
)
assert _spec is not None and _spec.loader is not None
rotation_errors = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rotation_errors)

ASYMMETRIC = ("camera", "laptop", "mug")


def snapshots(run: Path) -> list[tuple[int, Path]]:
    """``(step, path)`` of the run's ``snapshots/step=N.ckpt``, by step."""
    found = []
    for p in (run / "snapshots").glob("step=*.ckpt"):
        m = re.fullmatch(r"step=(\d+)(-v\d+)?\.ckpt", p.name)
        if m:
            found.append((int(m.group(1)), p))
    if not found:
        raise SystemExit(f"{run}: no snapshots/step=*.ckpt (train with the snapshot callback of this file's doc)")
    return sorted(found)


def curve(run: Path, n_items: int) -> list[dict]:
    cfg = OmegaConf.load(run / ".hydra/config.yaml")
    cfg.paths.output_dir = str(run)
    cfg.model.net.test_rotation = "regressed"  # the regressed medians; the fit is computed beside them
    module = instantiate(cfg.model)
    batch = int(cfg.data.batch_size)
    nocs.TRAIN_SOURCES["real_test"] = ("real/test_list.txt", "obj_models/real_test.pkl", REAL_INTRINSICS, 1)
    rows = []
    for step, path in snapshots(run):
        cache = path.with_suffix(f".heading{n_items}.json")  # a later call with new snapshots reuses it
        if cache.exists():
            full, fit = (dict(enumerate(v)) for v in json.loads(cache.read_text()))
        else:
            module.load_state_dict(read_checkpoint(path)["state_dict"])
            full, _, fit = rotation_errors.errors(module.net.eval(), cfg, "real_test", n_items)
            cache.write_text(
                json.dumps([[full[c] for c in range(len(CATEGORIES))], [fit[c] for c in range(len(CATEGORIES))]])
            )
        for c, name in enumerate(CATEGORIES):
            if full[c]:
                a = np.array(full[c])
                rows.append(
                    dict(
                        run=str(cfg.get("task_name") or run.resolve().name),
                        step=step,
                        samples=step * batch,
                        category=name,
                        n=len(a),
                        median=round(float(np.median(a)), 1),
                        fit_median=round(float(np.median(fit[c])), 1),
                        under10=round(100 * float(np.mean(a < 10)), 1),
                    )
                )
        print(f"{run}: step {step} done", flush=True)
    return rows


def draw(rows: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = list(dict.fromkeys(r["run"] for r in rows))
    fig, axes = plt.subplots(1, len(runs), figsize=(6 * len(runs), 4.2), squeeze=False, sharey=True)
    for ax, run in zip(axes[0], runs):
        for name in CATEGORIES:
            pts = [
                (r["samples"], r["median"], r["fit_median"]) for r in rows if r["run"] == run and r["category"] == name
            ]
            if not pts:
                continue
            x, med, fit = zip(*pts)
            width = 2.0 if name in ASYMMETRIC else 1.0
            line = ax.plot(x, med, "-o", lw=width, ms=3, label=f"{name}" + ("" if name in ASYMMETRIC else " (up axis)"))
            ax.plot(x, fit, "--", lw=1.0, color=line[0].get_color())
        ax.axhline(10, color="grey", lw=0.8, ls=":")
        ax.set_title(
            f"{run}: held-out median rotation error\n(solid: regressed; dashed: keypoint-NOCS fit)", fontsize=9
        )
        ax.set_xlabel("training samples seen")
        ax.set_yscale("log")
        ax.set_ylim(1, 180)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("degrees")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--items", type=int, default=192)
    ap.add_argument("-o", "--out", type=Path, default=Path("heading_curve"))
    ap.add_argument("--keep", type=Path, help="an earlier <out>.csv whose other runs are kept")
    args = ap.parse_args()
    rows = [row for run in args.runs for row in curve(run, args.items)]
    if args.keep:
        new = {r["run"] for r in rows}
        with open(args.keep, newline="") as f:
            kept = [r for r in csv.DictReader(f) if r["run"] not in new]
        rows = [
            {
                k: v if k in ("run", "category") else int(v) if k in ("step", "samples", "n") else float(v)
                for k, v in r.items()
            }
            for r in kept
        ] + rows
    with open(args.out.with_suffix(".csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    draw(rows, args.out)
    print("| run | step | samples | category | n | median (deg) | fit median (deg) | under 10 deg (%) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(str(v) for v in r.values()) + " |")


if __name__ == "__main__":
    main()
