"""The NOCS metric as a Rich table: one row per category and the mean, one column per metric (x100)."""

from __future__ import annotations

import math

from rich.table import Table

from agpose.geometry import CATEGORIES
from agpose.metrics.functional import METRIC_NAMES

__all__ = ["render"]


def render(metrics: dict[str, float], title: str) -> Table:
    """A table of the flat ``{"{name}/{metric}": fraction}`` dict, x100 with one decimal (``nan`` kept).

    The columns are the metrics of :data:`agpose.metrics.functional.METRIC_NAMES` that have a ``mean/`` key,
    in report order; the rows the categories, then the mean (bold).
    """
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
