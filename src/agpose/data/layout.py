"""On-disk layouts: what the data module and ``python -m agpose.data.prepare`` ask of the files a dataset is in.

A file of ``conf/data/`` names its layout (``layout:``) by a name of :data:`LAYOUTS` (``nocs``: the tree of
``docs/nocs-data-format.md``, :mod:`agpose.data.nocs_layout`; ``housecat6d``: :mod:`agpose.data.housecat6d_layout`)
or by the import path of a :class:`Layout` subclass of your own (``my_readers.MyLayout``: a module in the folder
you run from, or installed). :func:`layout_of` finds it; nothing else in agpose knows a layout by name, so a new
layout is one module (its readers, subclasses of :class:`~agpose.data.reader.TrainReader` and
:class:`~agpose.data.reader.TestReader`, and its :class:`Layout`) and one file of ``conf/data/``
(``docs/extending.md``).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from agpose.data.datasets import DataConfig
from agpose.data.reader import TestReader, TrainReader

__all__ = ["Check", "LAYOUTS", "Layout", "Report", "layout_of", "problems_line", "spread"]

#: the built-in layouts: name -> import path of their :class:`Layout`
LAYOUTS: dict[str, str] = {
    "nocs": "agpose.data.nocs_layout.NOCSLayout",
    "housecat6d": "agpose.data.housecat6d_layout.HouseCat6DLayout",
}


@dataclass
class Check:
    """One line of a data-root report: ``name``, ``what`` it is, its ``path``, whether it is ``ok`` (with a
    ``detail``), the ``fix`` when not, and whether the dataset ``needed`` it."""

    name: str
    what: str
    path: str
    ok: bool
    detail: str = ""
    fix: str = ""
    needed: bool = True


@dataclass
class Report:
    """What :meth:`Layout.check_root` found in a data root."""

    root: Path
    dataset: str
    checks: list[Check] = field(default_factory=list)
    title: str = "NOCS data root"

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks if c.needed)

    def format(self) -> str:
        lines = [f"{self.title}: {self.root}  (dataset: {self.dataset})"]
        for c in self.checks:
            mark = "ok     " if c.ok else ("MISSING" if c.needed else "absent ")
            lines.append(f"  [{mark}] {c.what:<28} {c.path}" + (f"  ({c.detail})" if c.detail else ""))
            if not c.ok:
                lines.append(f"            fix: {c.fix}")
        lines.append("ready" if self.ok else "NOT ready: fix the MISSING items above")
        return "\n".join(lines)


def spread(items: list, k: int) -> list:
    """``k`` of ``items`` spread evenly from the first to the last (all of them when there are no more)."""
    if k <= 0 or not items:
        return []
    idx = np.unique(np.linspace(0, len(items) - 1, min(k, len(items))).round().astype(int))
    return [items[i] for i in idx]


def problems_line(problems: list[str]) -> str:
    """The first three distinct problems of a check, and how many more."""
    problems = list(dict.fromkeys(problems))
    return "; ".join(problems[:3]) + (f" (+{len(problems) - 3} more)" if len(problems) > 3 else "")


class Layout:
    """The readers of one on-disk layout, and what the data module and ``prepare`` ask of them.

    Class attributes: ``val_splits`` (the values of ``data.val_split``: ``test``, the test split's own frames,
    and the layout's splits disjoint from it), ``permute`` (training frames drawn as permutations, every frame
    once before any repeats, instead of the NOCS readers' rule: :class:`~agpose.data.datamodule.EpochBatchSampler`),
    ``root_fix`` (what to do when ``data.root`` does not exist), ``synthetic`` (the ``--layout`` of
    ``python -m agpose.data.synthetic`` that writes a stand-in of this layout, or None).
    """

    val_splits: ClassVar[tuple[str, ...]] = ("test",)
    permute: ClassVar[bool] = False
    root_fix: ClassVar[str] = "point data.root at the dataset's root folder"
    synthetic: ClassVar[str | None] = None

    def check(self, config: DataConfig) -> None:
        """Raise ValueError, naming the key, for a setting this layout cannot serve (here: ``val_split``)."""
        if config.val_split not in self.val_splits:
            choices = ", ".join(self.val_splits)
            raise ValueError(f"val_split={config.val_split!r}: dataset {config.dataset} validates on one of {choices}")

    def test_split_name(self, config: DataConfig) -> str:
        """The name of the split the test frames come from (``CAMERA25``, ``REAL275``, ``test``)."""
        return "test"

    def train_sets(self, config: DataConfig) -> list[TrainReader]:
        """The training readers, one per source: a batch holds ``per_batch[i]`` samples of ``train_sets[i]``
        (two sources are mixed by ``mix_ratio``)."""
        raise NotImplementedError

    def test_set(self, config: DataConfig, split: str, max_frames: int | None) -> TestReader:
        """The reader of ``split`` (the test split's name, or a value of ``val_splits`` but ``test``), its first
        ``max_frames`` frames (None: all)."""
        raise NotImplementedError

    def check_root(self, root: Path, dataset: str, items: tuple[str, ...], frames: int) -> Report:
        """What ``python -m agpose.data.prepare ROOT --dataset NAME`` reports: the files ``dataset`` needs
        (``items``: its ``prepare_items``), opening ``frames`` sample frames per split."""
        report = Report(root, dataset, title="data root")
        report.checks.append(Check("root", "data root", str(root), root.is_dir(), "", self.root_fix))
        return report


def layout_of(name: str) -> Layout:
    """The :class:`Layout` that ``layout: NAME`` of a data config names (a key of :data:`LAYOUTS`, or the
    import path ``module.Class`` of a subclass); ValueError with the fix otherwise."""
    path = LAYOUTS.get(name, name)
    module_name, _, class_name = path.rpartition(".")
    if not module_name:
        raise ValueError(
            f"layout={name!r}: expected one of {', '.join(LAYOUTS)} or the import path of a Layout class of your "
            "own (module.Class, e.g. my_readers.MyLayout; docs/extending.md)"
        )
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ValueError(
            f"layout={name!r}: cannot import {module_name} ({err}); put {module_name.replace('.', '/')}.py in the "
            "folder you run from, or install the package that holds it"
        ) from None
    cls = getattr(module, class_name, None)
    if not (isinstance(cls, type) and issubclass(cls, Layout)):
        raise ValueError(f"layout={name!r}: {module_name} has no Layout subclass {class_name}")
    return cls()
