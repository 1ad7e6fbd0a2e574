"""Score a folder of NOCS results pickles: ``python -m agpose.metrics DIR [--iou nocs|catre|exact|all] [--json F]``.

Prints a Rich table per category and mean (x100, one decimal) and optionally writes the flat dict as JSON
(fractions; NaN as null; with ``--iou all`` one dict per IoU variant).
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import sys
from pathlib import Path

from rich.console import Console
from rich.table import Table

from agpose.metrics.functional import CATEGORIES, METRIC_NAMES
from agpose.metrics.nocs import evaluate_results
from agpose.metrics.results import load_results


def render(metrics: dict[str, float], title: str) -> Table:
    table = Table(title=title)
    cols = [m for m in METRIC_NAMES if f"mean/{m}" in metrics]
    table.add_column("category", no_wrap=True)
    for m in cols:
        table.add_column(m, justify="right", no_wrap=True, min_width=len(m))
    for name in list(CATEGORIES) + ["mean"]:
        cells = []
        for m in cols:
            v = metrics[f"{name}/{m}"]
            cells.append("nan" if math.isnan(v) else f"{100 * v:.1f}")
        table.add_row(name, *cells, style="bold" if name == "mean" else None)
    return table


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m agpose.metrics", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("path", help="folder with results*.pkl (or one pickle)")
    ap.add_argument("--iou", default="nocs", choices=("nocs", "catre", "exact", "all"),
                    help="nocs: legacy IoU + pose APs (paper tables); catre / exact: IoU APs only")
    ap.add_argument("--json", type=Path, help="write the metrics (fractions) to this JSON file")
    ap.add_argument("--trusted", action="store_true", help="load pickles with the unrestricted unpickler")
    args = ap.parse_args(argv)

    console = Console()
    if console.width < 130:  # 13 columns: never let Rich squeeze the numbers into ellipses
        console = Console(width=130)
    try:
        results = load_results(args.path, trusted=args.trusted)
        methods = ("nocs", "catre", "exact") if args.iou == "all" else (args.iou,)
        out = {m: evaluate_results(results, iou=m) for m in methods}
    except (ValueError, FileNotFoundError, pickle.UnpicklingError) as e:
        console.print(f"[red]error:[/red] {e}")
        return 2
    for m, metrics in out.items():
        console.print(render(metrics, f"{args.path}: {len(results)} images, IoU = {m}"))
    if args.json:
        clean = {m: {k: (None if math.isnan(v) else v) for k, v in d.items()} for m, d in out.items()}
        payload = clean[methods[0]] if len(methods) == 1 else clean
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(payload, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
