"""The NOCS metric as a Rich table: one row per category and the mean, one column per metric (x100)."""

from __future__ import annotations

import math

from rich.table import Table

from agpose.metrics.functional import ALL_METRIC_NAMES

__all__ = ["render", "row_names"]


def row_names(metrics: dict[str, float]) -> list[str]:
    """The names of the flat ``{"{name}/{metric}": ...}`` dict in key order, ``mean`` last (the categories of
    whichever category set made it: NOCS's six, HouseCat6D's ten)."""
    names = list(dict.fromkeys(k.rsplit("/", 1)[0] for k in metrics))
    return [n for n in names if n != "mean"] + ["mean"]


def render(metrics: dict[str, float], title: str) -> Table:
    """A table of the flat ``{"{name}/{metric}": fraction}`` dict, x100 with one decimal (``nan`` kept).

    The columns are the metrics of :data:`agpose.metrics.functional.ALL_METRIC_NAMES` that have a ``mean/`` key,
    in report order; the rows the categories of the dict (:func:`row_names`), then the mean (bold).
    """
    table = Table(title=title)
    cols = [m for m in ALL_METRIC_NAMES if f"mean/{m}" in metrics]
    table.add_column("category", no_wrap=True)
    for m in cols:
        table.add_column(m, justify="right", no_wrap=True, min_width=len(m))
    for name in row_names(metrics):
        cells = []
        for m in cols:
            v = metrics[f"{name}/{m}"]
            cells.append("nan" if math.isnan(v) else f"{100 * v:.1f}")
        table.add_row(name, *cells, style="bold" if name == "mean" else None)
    return table
