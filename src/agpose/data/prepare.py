"""Check a NOCS data root before training: ``python -m agpose.data.prepare ROOT [--dataset NAME]``.

Reports what is present and what is missing, with the fix for each, and exits non-zero when something
that the chosen dataset(s) need is missing or broken. Besides the tree of ``docs/nocs-data-format.md`` it
opens a sample of frames (``--frames``, spread over each list) as the readers would: label keys, PNG
decoding, the instance mask and the results-pickle keys. ``--generate`` writes the synthetic tree first
when ROOT does not hold one.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agpose.data.nocs import (
    LABEL_KEYS,
    RESULT_GT_KEYS,
    RESULT_PRED_KEYS,
    BadFrameError,
    _frame_of,
    depth_file,
    load_color,
    load_depth,
    load_mask,
    load_pickle,
)

__all__ = ["Check", "check_root", "main", "NEEDS"]

_NOCS_FIX = (
    "download the NOCS data (CAMERA, Real, composed depths, object models, segmentation results) and run the "
    "DPDN preprocessing as in the README section 'Data'"
)
_SYN_FIX = "or, for a synthetic stand-in, run `python -m agpose.data.prepare ROOT --generate`"

#: item -> (relative path, what it is, fix)
ITEMS: dict[str, tuple[str, str, str]] = {
    "camera_train_list": (
        "camera/train_list.txt",
        "CAMERA training list",
        "run the DPDN preprocessing (writes camera/train_list.txt)",
    ),
    "camera_frames": ("camera/train", "CAMERA training frames", "unpack NOCS 'CAMERA train' into camera/train"),
    "camera_composed": (
        "camera_full_depths",
        "CAMERA composed depth",
        "unpack NOCS 'camera_composed_depth' into camera_full_depths/",
    ),
    "camera_models": (
        "obj_models/camera_train.pkl",
        "CAMERA model points",
        "run the SPD shape_data.py preprocessing (obj_models/camera_train.pkl)",
    ),
    "real_train_list": (
        "real/train_list.txt",
        "REAL training list",
        "run the DPDN preprocessing (writes real/train_list.txt)",
    ),
    "real_frames": ("real/train", "REAL training frames", "unpack NOCS 'Real train' into real/train"),
    "real_models": (
        "obj_models/real_train.pkl",
        "REAL model points",
        "run the SPD shape_data.py preprocessing (obj_models/real_train.pkl)",
    ),
    "camera25_results": (
        "segmentation_results/CAMERA25",
        "CAMERA25 test detections",
        "unpack the segmentation results (DPDN/AG-Pose release) into segmentation_results/CAMERA25",
    ),
    "real275_results": (
        "segmentation_results/REAL275",
        "REAL275 test detections",
        "unpack the segmentation results (DPDN/AG-Pose release) into segmentation_results/REAL275",
    ),
}
_CAMERA = ("camera_train_list", "camera_frames", "camera_composed", "camera_models")
_REAL = ("real_train_list", "real_frames", "real_models")
#: dataset -> the items it needs
NEEDS: dict[str, tuple[str, ...]] = {
    "camera25": _CAMERA + ("camera25_results",),
    "real275": _REAL + ("real275_results",),
    "camera_real": _CAMERA + _REAL + ("real275_results",),
    "synthetic": _CAMERA + _REAL + ("camera25_results", "real275_results"),
}
NEEDS["all"] = tuple(dict.fromkeys(NEEDS["synthetic"]))


@dataclass
class Check:
    name: str
    what: str
    path: str
    ok: bool
    detail: str = ""
    fix: str = ""
    needed: bool = True


@dataclass
class Report:
    root: Path
    dataset: str
    checks: list[Check] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks if c.needed)

    def format(self) -> str:
        lines = [f"NOCS data root: {self.root}  (dataset: {self.dataset})"]
        for c in self.checks:
            mark = "ok     " if c.ok else ("MISSING" if c.needed else "absent ")
            lines.append(f"  [{mark}] {c.what:<28} {c.path}" + (f"  ({c.detail})" if c.detail else ""))
            if not c.ok:
                lines.append(f"            fix: {c.fix}")
        lines.append("ready" if self.ok else "NOT ready: fix the MISSING items above")
        return "\n".join(lines)


def _sample(items: list, k: int) -> list:
    if k <= 0 or not items:
        return []
    idx = np.unique(np.linspace(0, len(items) - 1, min(k, len(items))).round().astype(int))
    return [items[i] for i in idx]


def _read_list(path: Path, prefix: str) -> list[str]:
    with open(path) as f:
        return [f"{prefix}/{line.strip()}" for line in f if line.strip()]


def _check_train_frames(root: Path, frames: list[str]) -> list[str]:
    problems = []
    for frame in frames:
        base = root / frame
        try:
            label = load_pickle(f"{base}_label.pkl", "training label", LABEL_KEYS)
            mask = load_mask(f"{base}_mask.png")
            load_color(f"{base}_color.png")
            load_depth(depth_file(root, frame))
            absent = [int(i) for i in label["instance_ids"] if not (mask == int(i)).any()]
            if absent:
                problems.append(f"{base}_mask.png: instance ids {absent} of the label have no mask pixel")
        except BadFrameError as e:
            problems.append(str(e).split(". Fix:")[0])
    return problems


def _check_results(root: Path, files: list[Path]) -> list[str]:
    problems = []
    for p in files:
        try:
            data = load_pickle(p, "segmentation result", RESULT_GT_KEYS + RESULT_PRED_KEYS)
            frame = _frame_of(data["image_path"])
            load_color(root / f"{frame}_color.png")
            load_depth(depth_file(root, frame))
        except BadFrameError as e:
            problems.append(str(e).split(". Fix:")[0])
    return problems


def check_root(root: str | Path, dataset: str = "all", frames: int = 8) -> Report:
    """Check ``root`` for ``dataset`` (a key of :data:`NEEDS`); open ``frames`` sample frames per split."""
    if dataset not in NEEDS:
        raise ValueError(f"dataset must be one of {sorted(NEEDS)}, got {dataset!r}")
    root = Path(root)
    rep = Report(root, dataset)
    needed = set(NEEDS[dataset])
    if not root.is_dir():
        rep.checks.append(Check("root", "data root", str(root), False, "does not exist", f"{_NOCS_FIX}; {_SYN_FIX}"))
        return rep
    for name, (rel, what, fix) in ITEMS.items():
        path = root / rel
        ok, detail = path.exists(), ""
        if ok and rel.endswith("_list.txt"):
            n = len(_read_list(path, rel.split("/")[0]))
            ok, detail = n > 0, f"{n} frames"
        elif ok and rel.startswith("segmentation_results"):
            n = len(list(path.glob("results_*.pkl")))
            ok, detail = n > 0, f"{n} results_*.pkl"
        rep.checks.append(Check(name, what, str(path), ok, detail, fix, name in needed))

    by_name = {c.name: c for c in rep.checks}
    for src, list_name in (("camera", "camera_train_list"), ("real", "real_train_list")):
        c = by_name[list_name]
        if c.ok and frames > 0:
            sample = _sample(_read_list(Path(c.path), src), frames)
            problems = _check_train_frames(root, sample)
            rep.checks.append(
                Check(
                    f"{src}_sample",
                    f"{src} sample frames",
                    f"{len(sample)} opened",
                    not problems,
                    "; ".join(problems[:3]) + (f" (+{len(problems) - 3} more)" if len(problems) > 3 else ""),
                    "re-create the listed files (or drop those frames from the list file)",
                    c.needed,
                )
            )
    for name in ("camera25_results", "real275_results"):
        c = by_name[name]
        if c.ok and frames > 0:
            sample = _sample(sorted(Path(c.path).glob("results_*.pkl")), frames)
            problems = _check_results(root, sample)
            rep.checks.append(
                Check(
                    f"{name}_sample",
                    f"{name.split('_')[0].upper()} sample results",
                    f"{len(sample)} opened",
                    not problems,
                    "; ".join(problems[:3]) + (f" (+{len(problems) - 3} more)" if len(problems) > 3 else ""),
                    "re-create the listed files from the DPDN/AG-Pose segmentation results (they carry every key)",
                    c.needed,
                )
            )
    return rep


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m agpose.data.prepare", description=__doc__.split("\n")[0])
    p.add_argument("root", help="data root (NOCS layout)")
    p.add_argument("--dataset", default="all", choices=sorted(NEEDS), help="what the data must serve (default: all)")
    p.add_argument("--frames", type=int, default=8, help="sample frames opened per split (0: only the tree)")
    p.add_argument("--generate", action="store_true", help="generate the synthetic tree in ROOT if it has none")
    p.add_argument("--n-train", type=int, default=150, help="with --generate: frames per training split")
    p.add_argument("--n-test", type=int, default=50, help="with --generate: frames per test split")
    p.add_argument("--seed", type=int, default=0, help="with --generate")
    a = p.parse_args(argv)
    if a.generate:
        from agpose.data import synthetic

        print(f"generating synthetic data in {a.root} (if not already there)")
        try:
            synthetic.generate(a.root, n_train=a.n_train, n_test=a.n_test, seed=a.seed)
        except (FileExistsError, NotADirectoryError, ValueError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
    rep = check_root(a.root, a.dataset, a.frames)
    print(rep.format())
    return 0 if rep.ok else 1


if __name__ == "__main__":
    sys.exit(main())
