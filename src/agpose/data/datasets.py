"""The datasets agpose trains and tests on, as ``conf/data/`` defines them: :data:`DATASETS` (``data.dataset``).

A dataset is one file of ``conf/data/`` (a delta on ``base.yaml``), and nothing in Python: its ``dataset``
(name), ``layout`` (the readers: ``nocs``, :mod:`agpose.data.nocs`, the tree of ``docs/nocs-data-format.md``;
``housecat6d``, :mod:`agpose.data.housecat6d`), ``category_set`` (:data:`agpose.geometry.CATEGORY_SETS`),
``benchmark`` (what ``agpose.tables`` reports its test split as), ``root`` (its default place), and for the NOCS
layout its training ``sources``, ``test_split`` and the ``prepare_items`` that ``python -m agpose.data.prepare``
checks. The data module gets these keys from the run's config; :data:`DATASETS` reads the same files (without
composing Hydra) for the commands that take a dataset by name (``prepare --dataset``) and for older runs'
``metrics.json`` (``agpose.tables``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from agpose.config import CONFIG_DIR
from agpose.data.nocs import Source, TestSplit

__all__ = ["Dataset", "DATASETS", "read_datasets"]


@dataclass(frozen=True)
class Dataset:
    """One file of ``conf/data/``; see the module docstring."""

    name: str
    layout: str
    category_set: str
    benchmark: str
    default_root: str
    sources: tuple[Source, ...] = ()
    test_split: TestSplit | None = None
    prepare_items: tuple[str, ...] = ()


def read_datasets(config_dir: str | Path = CONFIG_DIR) -> dict[str, Dataset]:
    """Every file of ``<config_dir>/data/`` but ``base.yaml``, over ``base.yaml``'s keys, as a :class:`Dataset`
    (``root``'s ``${paths.data_dir}`` read as ``data``, the default of ``conf/paths/``)."""
    folder = Path(config_dir) / "data"
    base: dict[str, Any] = yaml.safe_load((folder / "base.yaml").read_text())
    out = {}
    for path in sorted(folder.glob("*.yaml")):
        if path.stem == "base":
            continue
        node = {**base, **(yaml.safe_load(path.read_text()) or {})}
        out[str(node["dataset"])] = Dataset(
            name=str(node["dataset"]),
            layout=str(node["layout"]),
            category_set=str(node["category_set"]),
            benchmark=str(node["benchmark"]),
            default_root=str(node["root"]).replace("${paths.data_dir}", "data"),
            sources=tuple(node.get("sources") or ()),
            test_split=node.get("test_split"),
            prepare_items=tuple(node.get("prepare_items") or ()),
        )
    return out


DATASETS: dict[str, Dataset] = read_datasets()
