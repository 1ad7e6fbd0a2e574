"""The HouseCat6D layout (``layout: housecat6d``): its :class:`HouseCat6DLayout` for the data module, and its
data-root check for ``python -m agpose.data.prepare --dataset housecat6d``.

Training reads every ``scene*/`` frame (:class:`~agpose.data.housecat6d.HouseCat6DTrainDataset`, drawn as
permutations, as the released reader shuffles); testing ``test_scene*/`` and validation ``val_scene*/``
(:class:`~agpose.data.housecat6d.HouseCat6DTestDataset`, the labels as detections). The check (section 7 of
``docs/nocs-data-format.md``) opens the training and test scenes with their intrinsics and meta files, the object
meshes, and a sample of frames (label keys, image sizes, instance ids, the meshes the labels need).
"""

from __future__ import annotations

from pathlib import Path

from agpose.data import housecat6d as hc
from agpose.data.constants import HOUSECAT6D_MODEL_DIR
from agpose.data.datasets import DataConfig
from agpose.data.layout import Check, Layout, Report, problems_line, spread
from agpose.data.reader import (
    BadFrameError,
    DataError,
    TestReader,
    TrainReader,
    load_color,
    load_depth,
    load_mask,
    load_pickle,
)

__all__ = ["HouseCat6DLayout", "check_housecat6d_root"]

_HC_FIX = (
    "download HouseCat6D (its scene folders and obj_models_small_size_final/) into ROOT; or, for a synthetic "
    "stand-in, run `python -m agpose.data.prepare ROOT --dataset housecat6d --generate`"
)
_HC_SCENE_FIX = "restore the scene's files from the HouseCat6D download (or regenerate the synthetic tree)"


def _hc_scenes(root: Path, pattern: str, what: str, meta: bool, needed: bool) -> tuple[list[Check], list[Path]]:
    """A split's scenes, and their intrinsics (and meta) files."""
    scenes = hc.scene_dirs(root, pattern)
    n_frames = sum(len(hc.list_frames(sc)) for sc in scenes)
    found = Check(
        pattern, what, str(root / f"{pattern}/rgb"), bool(scenes) and n_frames > 0,
        f"{len(scenes)} scenes, {n_frames} frames", _HC_FIX, needed,
    )  # fmt: skip
    if not scenes:
        return [found], []
    problems = []
    for sc in scenes:
        try:
            hc.load_intrinsics(sc / "intrinsics.txt")
            if meta:
                hc.load_meta(sc / "meta.txt")
        except DataError as e:
            problems.append(str(e).split(". Every")[0])
    files = "intrinsics.txt" + (", meta.txt" if meta else "")
    scene_files = Check(
        f"{pattern}_files", what.replace("scenes", "scene files"), f"{len(scenes)} scenes: {files}", not problems,
        problems_line(problems),
        _HC_SCENE_FIX, needed,
    )  # fmt: skip
    return [found, scene_files], scenes


def _hc_frame(root: Path, scene: Path, stem: str, meta: dict[int, tuple[int, str]] | None) -> list[str]:
    """What is wrong with one frame, as the readers open it (``meta``: check the meshes of a training frame)."""
    files = hc.frame_files(scene, stem)
    try:
        label = load_pickle(files["label"], "label", hc.LABEL_KEYS)
        inst = load_mask(files["instance"], size=hc.SIZE)
        load_color(files["rgb"], size=hc.SIZE)
        load_depth(files["depth"], size=hc.SIZE)
    except BadFrameError as e:
        return [str(e).split(". Fix:")[0]]
    problems = []
    absent = [int(i) for i in label["instance_ids"] if not (inst == int(i)).any()]
    if absent:
        problems.append(f"{files['instance']}: instance ids {absent} of the label have no pixel")
    for iid, cid in zip(label["instance_ids"], label["class_ids"]):
        if meta is None:
            break
        if int(iid) not in meta:
            problems.append(f"{scene / 'meta.txt'}: no line for instance {int(iid)} of {files['label'].name}")
        elif not hc.mesh_path(root, int(cid), meta[int(iid)][1]).is_file():
            problems.append(f"missing object mesh {hc.mesh_path(root, int(cid), meta[int(iid)][1])}")
    return problems


def _hcspread(root: Path, scenes: list[Path], frames: int, train: bool, needed: bool) -> Check:
    pairs = spread([(sc, stem) for sc in scenes for stem in hc.list_frames(sc)], frames)
    problems = []
    for sc, stem in pairs:
        meta = None
        if train:
            try:
                meta = hc.load_meta(sc / "meta.txt")
            except DataError:
                meta = None  # reported by the scene-files check
        problems += _hc_frame(root, sc, stem, meta)
    what = "training" if train else "test"
    return Check(
        f"{what}_sample", f"{what} sample frames", f"{len(pairs)} opened", not problems, problems_line(problems),
        "re-create the listed files (HouseCat6D download, or regenerate the synthetic tree)", needed,
    )  # fmt: skip


def check_housecat6d_root(root: Path, dataset: str = "housecat6d", frames: int = 8) -> Report:
    """Check a HouseCat6D root: training and test scenes, their files, the meshes, ``frames`` sample frames each."""
    rep = Report(root, dataset, title="HouseCat6D data root")
    if not root.is_dir():
        rep.checks.append(Check("root", "data root", str(root), False, "does not exist", _HC_FIX))
        return rep
    train_checks, train_scenes = _hc_scenes(root, hc.TRAIN_SCENES, "training scenes", meta=True, needed=True)
    test_checks, test_scenes = _hc_scenes(root, hc.TEST_SCENES, "test scenes", meta=False, needed=True)
    val_checks, _ = _hc_scenes(root, "val_scene*", "validation scenes (unused)", meta=False, needed=False)
    models = root / HOUSECAT6D_MODEL_DIR
    n_obj = len(list(models.glob("*/*.obj"))) if models.is_dir() else 0
    mesh_check = Check("meshes", "object meshes", str(models), n_obj > 0, f"{n_obj} .obj files", _HC_FIX, True)
    rep.checks += train_checks + test_checks + val_checks[:1] + [mesh_check]
    if frames > 0 and train_scenes:
        rep.checks.append(_hcspread(root, train_scenes, frames, train=True, needed=True))
    if frames > 0 and test_scenes:
        rep.checks.append(_hcspread(root, test_scenes, frames, train=False, needed=True))
    return rep


class HouseCat6DLayout(Layout):
    """HouseCat6D's scene folders: one training source (``scene*``), the test split ``test`` (``test_scene*``),
    validation on ``val`` (``val_scene*``) or the test split itself."""

    val_splits = ("test", "val")
    permute = True  # the released HouseCat6D reader shuffles every frame each epoch
    root_fix = (
        "point data.root at your HouseCat6D root (check it with `python -m agpose.data.prepare ROOT --dataset "
        "housecat6d`; a synthetic stand-in: `python -m agpose.data.synthetic ROOT --layout housecat6d`)"
    )
    synthetic = "housecat6d"

    def check(self, config: DataConfig) -> None:
        super().check(config)
        if config.test_split is not None:
            raise ValueError(
                f"test_split={config.test_split!r}: housecat6d tests on its test_scene* folders; leave it null"
            )
        if config.train_categories is not None:
            raise ValueError("train_categories is an option of the NOCS datasets; leave it null for housecat6d")

    def train_sets(self, config: DataConfig) -> list[TrainReader]:
        return [hc.HouseCat6DTrainDataset(config.root, config.reader_options())]

    def test_set(self, config: DataConfig, split: str, max_frames: int | None) -> TestReader:
        scenes = hc.VAL_SCENES if split == "val" else hc.TEST_SCENES
        return hc.HouseCat6DTestDataset(
            config.root, config.reader_options(test=True), max_frames=max_frames, scenes=scenes
        )

    def check_root(self, root: Path, dataset: str, items: tuple[str, ...], frames: int) -> Report:
        return check_housecat6d_root(root, dataset, frames)
