"""The AG-Pose paper's (CVPR 2024) numbers, stored once as data in ``paper_results.json``.

Tables 1 (REAL275) and 2 (CAMERA25) compare methods on IoU50, IoU75, 5deg2cm, 5deg5cm, 10deg2cm, 10deg5cm;
Tables 3-7 are the REAL275 ablations (5deg2cm, 5deg5cm, 10deg2cm, 10deg5cm). Values are percent, ``None``
where the paper prints "---". Each ablation table names the config key its rows vary (``row_key``: an override
such as ``kpt`` or ``model/gafa``) and each row the value of that key (``key``) beside the paper's label.

    >>> paper_value("table4", "16", "5deg2cm")
    47.9
    >>> [r["label"] for r in paper_table("table6")["rows"]][:2]
    ['Full', 'w/o GAFA']

Beside them, ``released`` holds the numbers of the released code's README (the extended version, with the
ResNet and the DINOv2 image backbone, on REAL275, CAMERA25 and HouseCat6D):

    >>> released_results("REAL275")["dino"]["10deg5cm"]
    84.7
"""

from __future__ import annotations

import copy
import json
from functools import lru_cache
from importlib import resources
from typing import Any

from agpose.metrics.functional import TABLE_METRIC_NAMES

__all__ = [
    "TABLE_IDS",
    "normalize_table_id",
    "paper_table",
    "paper_value",
    "released_results",
]

TABLE_IDS = ("table1", "table2", "table3", "table4", "table5", "table6", "table7")
#: Tables of the released code's README that the paper does not have: its HouseCat6D results.
RELEASED_TABLE_IDS = ("housecat6d",)


@lru_cache(maxsize=1)
def _load() -> dict[str, Any]:
    text = resources.files("agpose").joinpath("paper_results.json").read_text(encoding="utf-8")
    return json.loads(text)


def normalize_table_id(table: str | int) -> str:
    """``"table4"``, ``"Table 4"``, ``"4"`` or ``4`` -> ``"table4"``; ValueError for anything else."""
    s = str(table).strip().lower().replace(" ", "").replace("_", "")
    if s.isdigit():
        s = f"table{s}"
    if s not in TABLE_IDS + RELEASED_TABLE_IDS:
        raise ValueError(f"unknown table {table!r}; choose one of {', '.join(TABLE_IDS + RELEASED_TABLE_IDS)}")
    return s


def paper_table(table: str | int) -> dict[str, Any]:
    """One table of the paper: caption, dataset, row_key, row_header, metrics and rows (in the paper's order).

    ``housecat6d`` is the released code's README table in the same form: its rows are the two image backbones,
    and the DINOv2 row (the released default) is the one a run is compared with."""
    tid = normalize_table_id(table)
    if tid == "housecat6d":
        released = _load()["released"]
        rows = [
            {"key": f"AG-Pose ({b})", "label": f"AG-Pose, {released['backbones'][b]}", "values": values}
            for b, values in released["results"]["HouseCat6D"].items()
        ]
        return {
            "caption": "the released code's results on HouseCat6D (its README; not in the CVPR paper)",
            "dataset": "HouseCat6D",
            "row_key": None,
            "row_header": "Method",
            "ours_row": "AG-Pose (dino)",
            "metrics": list(TABLE_METRIC_NAMES),
            "rows": copy.deepcopy(rows),
        }
    return copy.deepcopy(_load()["tables"][tid])


def paper_value(table: str | int, row_key: str, metric: str) -> float | None:
    """The paper's number (percent) for one row (its ``key``) and metric of a table."""
    for row in paper_table(table)["rows"]:
        if row["key"] == str(row_key):
            return row["values"].get(metric)
    raise KeyError(f"{normalize_table_id(table)} has no row {row_key!r}")


def released_results(benchmark: str) -> dict[str, dict[str, float]]:
    """The released code's README numbers on ``benchmark`` (``REAL275``, ``CAMERA25``, ``HouseCat6D``):
    backbone (``resnet``, ``dino``) -> metric -> value in %. KeyError names the benchmarks there are."""
    results: dict[str, dict[str, dict[str, float]]] = _load()["released"]["results"]
    if benchmark not in results:
        raise KeyError(f"no released-code numbers for {benchmark!r}; there are {sorted(results)}")
    return copy.deepcopy(results[benchmark])
