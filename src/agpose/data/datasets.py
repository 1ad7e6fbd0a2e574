"""The datasets agpose trains and tests on, in one place: :data:`DATASETS` (``data.dataset`` of a run).

Each entry says which readers and on-disk layout it has (``nocs``: :mod:`agpose.data.nocs`, the tree of
``docs/nocs-data-format.md``; ``housecat6d``: :mod:`agpose.data.housecat6d`), its category set
(:data:`agpose.geometry.CATEGORY_SETS`), the benchmark its test split is reported as (``agpose.tables``), its
default root, and for the NOCS layout its training sources, test split and the items
``python -m agpose.data.prepare`` checks for it. The run's value check, the data module, the tables and
``prepare`` read it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from agpose.data.nocs import Source, TestSplit

__all__ = ["Dataset", "DATASETS", "CAMERA_ITEMS", "REAL_ITEMS"]

#: What ``agpose.data.prepare`` checks of a tree that trains on the CAMERA frames, and on the REAL frames.
#: What ``agpose.data.prepare`` checks of a tree that trains on the CAMERA frames, and on the REAL frames.
CAMERA_ITEMS = ("camera_train_list", "camera_frames", "camera_composed", "camera_models")
REAL_ITEMS = ("real_train_list", "real_frames", "real_models")


@dataclass(frozen=True)
class Dataset:
    """One value of ``data.dataset``; see the module docstring."""

    name: str
    layout: Literal["nocs", "housecat6d"]
    category_set: str
    benchmark: str
    default_root: str
    sources: tuple[Source, ...] = ()
    test_split: TestSplit | None = None
    prepare_items: tuple[str, ...] = ()


DATASETS: dict[str, Dataset] = {
    d.name: d
    for d in (
        Dataset(
            "synthetic", "nocs", "nocs", "synthetic", "data/synthetic", ("camera", "real"), "REAL275",
            CAMERA_ITEMS + REAL_ITEMS + ("camera25_results", "real275_results"),
        ),
        Dataset("camera25", "nocs", "nocs", "CAMERA25", "data", ("camera",), "CAMERA25", CAMERA_ITEMS + ("camera25_results",)),
        Dataset("real275", "nocs", "nocs", "REAL275", "data", ("real",), "REAL275", REAL_ITEMS + ("real275_results",)),
        Dataset(
            "camera_real", "nocs", "nocs", "REAL275", "data", ("camera", "real"), "REAL275",
            CAMERA_ITEMS + REAL_ITEMS + ("real275_results",),
        ),
        Dataset("housecat6d", "housecat6d", "housecat6d", "HouseCat6D", "data/housecat6d"),
    )
}  # fmt: skip
