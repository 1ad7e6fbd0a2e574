"""The datasets agpose trains and tests on, as ``conf/data/`` defines them, and the one object of their settings.

A dataset is one file of ``conf/data/`` (a delta on ``base.yaml``), and nothing in Python: its ``dataset``
(name), ``layout`` (its readers: :func:`agpose.data.layout.layout_of`), ``category_set``
(:data:`agpose.geometry.CATEGORY_SETS`), ``benchmark`` (what ``agpose.tables`` reports its test split as),
``root`` (its default place), and for the NOCS layout its training ``sources``, ``test_split`` and the
``prepare_items`` that ``python -m agpose.data.prepare`` checks; every other key is a setting of the data module
or of the readers, all defined (with their defaults) in ``base.yaml``.

* :class:`DataConfig`: the whole data node of a run as one frozen object, every field a key of ``base.yaml``
  and none with a Python default; :meth:`DataConfig.reader_options` the readers' share of it.
* :func:`data_config` / :func:`reader_options`: the same for a Python caller, from the file of
  ``conf/data/`` of a name (composed as ``python -m agpose.train data=NAME`` would), with overrides.
* :data:`DATASETS`: the identity of each file (:class:`Dataset`), read without composing Hydra, for the commands
  that take a dataset by name (``prepare --dataset``) and for older runs' ``metrics.json`` (``agpose.tables``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import yaml
from omegaconf import OmegaConf

from agpose.config import CONFIG_DIR, compose
from agpose.data.reader import OnBadFrame, ReaderOptions

__all__ = ["DataConfig", "Dataset", "DATASETS", "data_config", "read_datasets", "reader_options"]


@dataclass(frozen=True)
class DataConfig:
    """A run's data node (the keys of ``conf/data/base.yaml``, each documented there), as the data module and
    the layouts read it. Built by :meth:`of`; checked here where a check needs no layout."""

    dataset: str
    layout: str
    benchmark: str
    sources: tuple[str, ...]
    prepare_items: tuple[str, ...]
    num_categories: int
    category_set: str
    root: Path
    test_split: str | None
    image_size: int
    num_points: int
    batch_size: int
    mix_ratio: tuple[float, float]
    test_batch_size: int
    num_mini_batch_per_epoch: int | None
    val_split: str
    val_max_frames: int | None
    num_workers: int
    pin_memory: bool
    persistent_workers: bool
    seed: int
    on_bad_frame: OnBadFrame
    on_bad_test_frame: OnBadFrame
    max_bad_fraction: float
    max_skips: int
    train_categories: tuple[str, ...] | None
    object_aware: bool
    outlier_threshold: float
    fill_holes: bool
    min_pixels: int
    point_noise: bool
    color_jitter: bool
    image_noise: bool | int
    synthetic: dict[str, Any] | None
    layout_options: dict[str, Any]

    @classmethod
    def of(cls, dataset: str, **settings: Any) -> DataConfig:
        """The config of ``dataset`` with ``settings`` (keys of ``base.yaml``) over it: a run's config passes
        every key; a key left out is read from the file of ``conf/data/`` called ``dataset``."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(settings) - names)
        if unknown:
            raise TypeError(
                f"unknown data setting(s) {', '.join(unknown)}: a data setting is a key of conf/data/base.yaml "
                f"({', '.join(sorted(names))})"
            )
        given = {k: v for k, v in settings.items() if not (k == "root" and v is None)}
        values = {"dataset": dataset, **given}
        if names - set(values):  # a Python caller: the dataset's own file gives the rest, and its identity
            known = data_config_node(dataset)
            for key in ("layout", "category_set"):
                if key in given and given[key] != known[key]:
                    raise ValueError(f"{key}={given[key]!r}, but dataset {dataset} has {known[key]!r}")
            values = {**known, **values}
        values["root"] = Path(values["root"])
        for key in ("sources", "prepare_items", "mix_ratio"):
            values[key] = tuple(values[key] or ())
        if values["train_categories"] is not None:
            values["train_categories"] = tuple(str(c) for c in values["train_categories"])
        values["synthetic"] = None if values["synthetic"] is None else dict(values["synthetic"])
        values["layout_options"] = dict(values["layout_options"] or {})
        config = cls(**values)
        config.check()
        return config

    def check(self) -> None:
        """The checks that need no layout: batch, mix ratio, bad-frame budget."""
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        a, b = (float(r) for r in self.mix_ratio)
        if a < 0 or b < 0 or a + b <= 0:
            raise ValueError(f"mix_ratio must be two non-negative numbers, got {list(self.mix_ratio)}")
        if not 0.0 <= self.max_bad_fraction <= 1.0:
            raise ValueError(f"max_bad_fraction must be in [0, 1], got {self.max_bad_fraction}")
        for key in ("on_bad_frame", "on_bad_test_frame"):
            if getattr(self, key) not in ("raise", "skip"):
                raise ValueError(f"{key} must be 'raise' or 'skip', got {getattr(self, key)!r}")

    def reader_options(self, test: bool = False) -> ReaderOptions:
        """What the readers take: the training readers' (``on_bad_frame``), or ``test``: the test readers'
        (``on_bad_test_frame``)."""
        shared = {f.name: getattr(self, f.name) for f in fields(ReaderOptions)}
        return ReaderOptions(**{**shared, "on_bad_frame": self.on_bad_test_frame if test else self.on_bad_frame})


@functools.cache
def _composed(dataset: str) -> dict[str, Any]:
    if not (Path(CONFIG_DIR) / "data" / f"{dataset}.yaml").is_file() or dataset == "base":
        raise ValueError(
            f"dataset must be one of {', '.join(DATASETS)} (the files of conf/data/), got {dataset!r}; a dataset "
            "of your own passes every key of conf/data/base.yaml (a file of conf/data/ does)"
        )
    node = OmegaConf.to_container(compose("train", [f"data={dataset}", "~recipe"]).data, resolve=True)
    assert isinstance(node, dict)
    node.pop("_target_", None)
    return {str(k): v for k, v in node.items()}


def data_config_node(dataset: str) -> dict[str, Any]:
    """The data node of ``python -m agpose.train data=<dataset>`` (resolved, without ``_target_``): a copy."""
    return dict(_composed(dataset))


def data_config(dataset: str, **overrides: Any) -> DataConfig:
    """:class:`DataConfig` of the file of ``conf/data/`` called ``dataset``, with ``overrides``."""
    return DataConfig.of(dataset, **overrides)


def reader_options(dataset: str, options: ReaderOptions | None = None, **overrides: Any) -> ReaderOptions:
    """The reader options a Python caller gets: ``options`` (or the file of ``conf/data/`` called ``dataset``)
    with ``overrides`` (fields of :class:`~agpose.data.reader.ReaderOptions`)."""
    base = options if options is not None else data_config(dataset).reader_options()
    return replace(base, **overrides) if overrides else base


@dataclass(frozen=True)
class Dataset:
    """What one file of ``conf/data/`` is (see the module docstring), without its settings."""

    name: str
    layout: str
    category_set: str
    benchmark: str
    default_root: str
    sources: tuple[str, ...] = ()
    test_split: str | None = None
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
