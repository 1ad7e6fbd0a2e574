"""The NOCS layout (``layout: nocs``, ``docs/nocs-data-format.md``): its :class:`NOCSLayout` for the data module,
and its data-root check for ``python -m agpose.data.prepare``.

Training reads one :class:`~agpose.data.nocs.NOCSTrainDataset` per source of the dataset (``camera``, ``real``:
two are mixed in every batch by ``mix_ratio``); testing and validation read
:class:`~agpose.data.nocs.NOCSTestDataset` of a split (``CAMERA25``, ``REAL275``). The check opens the tree of
the dataset's ``prepare_items`` (:data:`ITEMS`) and a sample of frames as the readers would: label keys, PNG
decoding, the instance mask and the results-pickle keys.
"""

from __future__ import annotations

from pathlib import Path
from typing import cast

from agpose.data.datasets import DataConfig
from agpose.data.layout import Check, Layout, Report, problems_line, spread
from agpose.data.nocs import (
    LABEL_KEYS,
    RESULT_GT_KEYS,
    RESULT_PRED_KEYS,
    TEST_SPLITS,
    TRAIN_SOURCES,
    NOCSTestDataset,
    NOCSTrainDataset,
    Source,
    TestSplit,
    depth_file,
    frame_of,
)
from agpose.data.reader import BadFrameError, TestReader, TrainReader, load_color, load_depth, load_mask, load_pickle

__all__ = ["ITEMS", "NOCSLayout", "check_nocs_root"]

_NOCS_FIX = (
    "download the NOCS data (camera_train.zip, camera_val25K.zip, camera_composed_depth.zip, real_train.zip, "
    "real_test.zip, obj_models.zip) and AG-Pose's segmentation_results.zip, unzip them here and run "
    "`python -m agpose.data.prepare ROOT --build` (README, 'Data')"
)
_BUILD_FIX = "run `python -m agpose.data.prepare ROOT --build`"
_SYN_FIX = "or, for a synthetic stand-in, run `python -m agpose.data.prepare ROOT --generate`"

#: item -> (relative path, what it is, fix)
ITEMS: dict[str, tuple[str, str, str]] = {
    "camera_train_list": (
        "camera/train_list.txt",
        "CAMERA training list",
        f"{_BUILD_FIX} (writes camera/train_list.txt and the labels)",
    ),
    "camera_frames": ("camera/train", "CAMERA training frames", "unzip NOCS camera_train.zip into camera/train"),
    "camera_composed": (
        "camera_full_depths",
        "CAMERA composed depth",
        "unzip NOCS camera_composed_depth.zip into camera_full_depths/",
    ),
    "camera_models": (
        "obj_models/camera_train.pkl",
        "CAMERA model points",
        f"unzip NOCS obj_models.zip into obj_models/, then {_BUILD_FIX} (writes obj_models/camera_train.pkl)",
    ),
    "real_train_list": (
        "real/train_list.txt",
        "REAL training list",
        f"{_BUILD_FIX} (writes real/train_list.txt and the labels)",
    ),
    "real_frames": ("real/train", "REAL training frames", "unzip NOCS real_train.zip into real/train"),
    "real_models": (
        "obj_models/real_train.pkl",
        "REAL model points",
        f"unzip NOCS obj_models.zip into obj_models/, then {_BUILD_FIX} (writes obj_models/real_train.pkl)",
    ),
    "camera25_results": (
        "segmentation_results/CAMERA25",
        "CAMERA25 test detections",
        "unzip AG-Pose's segmentation_results.zip into segmentation_results/ (CAMERA25/)",
    ),
    "real275_results": (
        "segmentation_results/REAL275",
        "REAL275 test detections",
        "unzip AG-Pose's segmentation_results.zip into segmentation_results/ (REAL275/)",
    ),
}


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
            frame = frame_of(data["image_path"])
            load_color(root / f"{frame}_color.png")
            load_depth(depth_file(root, frame))
        except BadFrameError as e:
            problems.append(str(e).split(". Fix:")[0])
    return problems


def _tree_checks(root: Path, needed: set[str]) -> list[Check]:
    """One check per item of :data:`ITEMS`: present, and a list or results folder that is not empty."""
    checks = []
    for name, (rel, what, fix) in ITEMS.items():
        path = root / rel
        ok, detail = path.exists(), ""
        if ok and rel.endswith("_list.txt"):
            n = len(_read_list(path, rel.split("/")[0]))
            ok, detail = n > 0, f"{n} frames"
        elif ok and rel.startswith("segmentation_results"):
            n = len(list(path.glob("results_*.pkl")))
            ok, detail = n > 0, f"{n} results_*.pkl"
        checks.append(Check(name, what, str(path), ok, detail, fix, name in needed))
    return checks


def _sample_checks(root: Path, by_name: dict[str, Check], frames: int) -> list[Check]:
    """``frames`` training frames of each present list, and results of each present split, opened."""
    checks = []
    for src, list_name in (("camera", "camera_train_list"), ("real", "real_train_list")):
        c = by_name[list_name]
        if c.ok and frames > 0:
            sample = spread(_read_list(Path(c.path), src), frames)
            problems = _check_train_frames(root, sample)
            checks.append(
                Check(
                    f"{src}_sample", f"{src} sample frames", f"{len(sample)} opened", not problems,
                    problems_line(problems), "re-create the listed files (or drop those frames from the list file)",
                    c.needed,
                )
            )  # fmt: skip
    for name in ("camera25_results", "real275_results"):
        c = by_name[name]
        if c.ok and frames > 0:
            sample = spread(sorted(Path(c.path).glob("results_*.pkl")), frames)
            problems = _check_results(root, sample)
            checks.append(
                Check(
                    f"{name}_sample", f"{name.split('_')[0].upper()} sample results", f"{len(sample)} opened",
                    not problems, problems_line(problems),
                    "re-create the listed files from the DPDN/AG-Pose segmentation results (they carry every key)",
                    c.needed,
                )
            )  # fmt: skip
    return checks


def check_nocs_root(root: Path, dataset: str, items: tuple[str, ...], frames: int = 8) -> Report:
    """Check ``root`` for the ``items`` (of :data:`ITEMS`) that ``dataset`` needs; open ``frames`` sample
    frames per split."""
    rep = Report(root, dataset)
    if not root.is_dir():
        rep.checks.append(Check("root", "data root", str(root), False, "does not exist", f"{_NOCS_FIX}; {_SYN_FIX}"))
        return rep
    rep.checks += _tree_checks(root, set(items))
    rep.checks += _sample_checks(root, {c.name: c for c in rep.checks}, frames)
    return rep


class NOCSLayout(Layout):
    """The NOCS tree: training ``sources`` (``camera``, ``real``), test splits ``CAMERA25`` / ``REAL275``; a
    split disjoint from the test validates (``val_split``: the other one), or the test split itself."""

    val_splits = ("test", *TEST_SPLITS)
    root_fix = (
        "point data.root at your NOCS data root (README, 'Preparing CAMERA25 / REAL275'; check it with "
        "`python -m agpose.data.prepare ROOT`)"
    )
    synthetic = "nocs"

    def check(self, config: DataConfig) -> None:
        super().check(config)
        unknown = [s for s in config.sources if s not in TRAIN_SOURCES]
        if unknown or not config.sources:
            raise ValueError(
                f"sources={list(config.sources)} (dataset {config.dataset}): one or two of {', '.join(TRAIN_SOURCES)}"
            )
        if config.test_split not in TEST_SPLITS:
            raise ValueError(
                f"test_split={config.test_split!r} (dataset {config.dataset}): one of {', '.join(TEST_SPLITS)}"
            )
        if not config.object_aware:
            raise ValueError("object_aware=False is a HouseCat6D option: the NOCS readers always make pc_mask")

    def test_split_name(self, config: DataConfig) -> str:
        return str(config.test_split)

    def train_sets(self, config: DataConfig) -> list[TrainReader]:
        options, categories = config.reader_options(), config.train_categories
        return [NOCSTrainDataset(config.root, cast(Source, s), options, categories=categories) for s in config.sources]

    def test_set(self, config: DataConfig, split: str, max_frames: int | None) -> TestReader:
        options = config.reader_options(test=True)
        return NOCSTestDataset(config.root, cast(TestSplit, split), options, max_frames=max_frames)

    def check_root(self, root: Path, dataset: str, items: tuple[str, ...], frames: int) -> Report:
        return check_nocs_root(root, dataset, items, frames)
