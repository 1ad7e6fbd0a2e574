"""Score a folder of NOCS results pickles: ``python -m agpose.metrics DIR [--iou nocs|catre|exact|all] [--json F]
[--categories nocs|housecat6d]``.

DIR holds ``results*.pkl`` (or is one pickle). Training writes them to ``RUN/results/test/`` and
``RUN/results/val/``: given ``RUN/results`` (or ``RUN``), the ``test/`` folder is scored, else ``val/``.
``--categories housecat6d`` scores HouseCat6D's ten classes (``evaluate_results(..., category_set=...)``); then DIR
may also be the released test's output folder (``test_scene1..5/*.pkl``).
``--iou`` takes the values of ``evaluate_results(results, iou=...)``: ``nocs`` (default; the legacy NOCS IoU of
the paper tables, lenient), ``catre`` (CATRE's corrected IoU), ``exact``, or ``all``.

Prints a Rich table per category and mean (x100, one decimal) and optionally writes the flat dict as JSON
(fractions; NaN as null; with ``--iou all`` one dict per IoU variant). Errors: one ``error: ...`` line on
stderr, exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import sys
from pathlib import Path

from rich.console import Console

from agpose.errors import InputError
from agpose.geometry import CATEGORY_SETS
from agpose.metrics.boxes import IOU_METHODS
from agpose.metrics.evaluate import evaluate_results
from agpose.metrics.results import housecat6d_result_files, load_results
from agpose.metrics.table import render

#: The footnote under each table: what its IoU columns measure.
CAPTIONS = {
    "nocs": "IoU = nocs: the legacy NOCS / AG-Pose 3D IoU of the paper tables (lenient: per-corner intervals, "
    "not a geometric IoU; --iou catre or --iou exact for a corrected IoU)",
    "catre": "IoU = catre: CATRE's corrected IoU (axis-aligned boxes in the camera frame); IoU APs only",
    "exact": "IoU = exact: the true intersection volume of the oriented boxes (not comparable with any published "
    "table); IoU APs only",
}

#: Subfolders that training writes results to (``<results_dir>/<stage>/``), in the order they are preferred.
STAGES = ("test", "val")


def _has_results(folder: Path) -> bool:
    return folder.is_dir() and any(folder.glob("results*.pkl"))


def find_results(path: Path) -> tuple[Path, str | None]:
    """The folder (or pickle) to score for ``path``, and a note when it is a subfolder of it.

    ``path`` itself when it is a file or holds ``results*.pkl``; else ``path/test`` (then ``path/val``), also
    under ``path/results`` (a training run folder).
    """
    if not path.exists():
        raise InputError(f"{path}: no such file or folder (give a folder of results*.pkl or one pickle)")
    if path.is_file() or _has_results(path):
        return path, None
    for base in (path, path / "results"):
        found = [base / s for s in STAGES if _has_results(base / s)]
        if found:
            note = f"scoring {found[0]} (no results*.pkl in {path} itself)"
            if len(found) > 1:
                note += f"; {found[1]} has results too: python -m agpose.metrics {found[1]}"
            return found[0], note
    subdirs = sorted(p.name for p in path.iterdir() if p.is_dir())
    present = f"its subfolders: {', '.join(subdirs)}" if subdirs else "it has no subfolders"
    raise InputError(
        f"no results*.pkl in {path}, nor in {path}/{{test,val}} or {path}/results/{{test,val}} ({present}); "
        "training writes them to RUN/results/test/ and RUN/results/val/ (model.results_dir): give one of those"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m agpose.metrics", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "path", type=Path, help="folder with results*.pkl (or one pickle); RUN/results or RUN: its test/ (else val/)"
    )
    ap.add_argument(
        "--iou",
        default="nocs",
        choices=IOU_METHODS + ("all",),
        help="as evaluate_results(iou=...): nocs (default): legacy IoU (paper tables, lenient) + pose "
        "APs; catre / exact: corrected IoUs, IoU APs only; all: the three",
    )
    ap.add_argument(
        "--categories",
        default="nocs",
        choices=tuple(CATEGORY_SETS),
        help="the benchmark: nocs (default; REAL275 / CAMERA25) or housecat6d (its ten classes, as the released "
        "evaluate_housecat scores them)",
    )
    ap.add_argument("--json", type=Path, help="write the metrics (fractions) to this JSON file")
    ap.add_argument("--trusted", action="store_true", help="load pickles with the unrestricted unpickler")
    args = ap.parse_args(argv)

    console = Console()
    width = 130 if args.categories == "nocs" else 165  # 13 / 16 columns
    if console.width < width:  # never let Rich squeeze the numbers into ellipses
        console = Console(width=width)
    benchmark = "" if args.categories == "nocs" else f"{args.categories}, "
    try:
        released = housecat6d_result_files(args.path) if args.categories == "housecat6d" else []
        source, note = (args.path, None) if released else find_results(args.path)
        results = load_results(released or source, trusted=args.trusted)
        methods = IOU_METHODS if args.iou == "all" else (args.iou,)
        out = {m: evaluate_results(results, iou=m, category_set=args.categories) for m in methods}
    except (ValueError, OSError, pickle.UnpicklingError) as e:  # InputError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    if note:
        console.print(note, soft_wrap=True, markup=False, highlight=False)
    for m, metrics in out.items():
        console.print(render(metrics, f"{source}: {len(results)} images, {benchmark}IoU = {m}"))
        console.print(CAPTIONS[m], soft_wrap=True, markup=False, highlight=False)
    if args.json:
        clean = {m: {k: (None if math.isnan(v) else v) for k, v in d.items()} for m, d in out.items()}
        payload = clean[methods[0]] if len(methods) == 1 else clean
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(payload, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
