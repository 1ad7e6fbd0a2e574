"""Readers of HouseCat6D in its distributed layout, as the released AG-Pose code reads it.

Layout under the data root (``docs/nocs-data-format.md`` section 7)::

    scene01/ scene02/ ...             training scenes (glob ``scene*``)
    val_scene1/ ...                   validation scenes (not read by AG-Pose; here data.val_split=val)
    test_scene1/ ... test_scene5/     test scenes (glob ``test_scene*``)
        rgb/NNNNNN.png                8-bit colour, 852 rows x 1096 columns
        depth/NNNNNN.png              uint16 millimetres (the 3-channel encoding of NOCS is accepted too)
        instance/NNNNNN.png           8-bit instance ids (red channel of a colour PNG)
        labels/NNNNNN_label.pkl       instance_ids, class_ids (1..10), bboxes [y1, x1, y2, x2], gt_scales (n, 3)
                                      metric box extents, rotations (n, 3, 3) object -> camera, translations (n, 3) m
        intrinsics.txt                the scene's 3x3 camera matrix
        meta.txt                      ``inst_id class_id <class>-<name>`` per object of the scene
    obj_models_small_size_final/<class>/<class>-<name>.obj      metric meshes in the object frame

What follows the released reader (AG-Pose ``provider/housecat6d_dataset.py``, ``HouseCat6DTrainingDataset`` and
``HouseCat6DTestDataset``; helpers in ``utils/housecat6d_utils.py``):

* :class:`HouseCat6DTrainDataset`: the frames are every ``scene*/rgb/*.png`` (scenes and frames sorted; the
  released ``seq_length`` / ``img_length`` are ``max_scenes`` / ``max_frames_per_scene``). One item = one
  instance drawn uniformly from the frame's label; the square crop window of its label box by the ``get_bbox``
  rule on the 852 x 1096 image (at most 440 pixels); ``num_points`` pixels of instance map == id with hole-filled
  depth > 0 in the crop (with replacement when there are no more); back-projected with the scene's intrinsics;
  the training point noise, colour jitter and image noise of the NOCS reader (the released helpers are the same
  functions); the rotation canonicalised about y for bottle, can and glass (``sym_ids = [1, 2, 7]``); the size
  label is ``gt_scales`` as it is (metric extents). Shared with the NOCS reader: the reader bases of
  :mod:`agpose.data.reader`.
* :class:`HouseCat6DTestDataset`: one item per ``test_scene*/rgb/*.png``. The labels are the detections
  (score 1, class and box of the label): an instance is kept when its instance-map pixels with hole-filled
  depth > 0 are more than ``min_pixels`` (16) **in the whole frame** (the NOCS test reader counts inside the
  crop), and its points are drawn inside the crop of its label box. Ground truth for the metric:
  ``gt_RTs = [||gt_scales|| R | t]``, ``gt_scales / ||gt_scales||``, handle visibility 1.

Differences from the released reader, all on inputs it would crash on or never read: a kept test instance
whose crop holds no valid pixel (possible only for boxes over 440 pixels) is dropped (the released code fails);
a test frame with no kept instance yields its ground truth only (its objects count as misses; the released test
loop fails); paths are built from the folder structure, not by replacing the substring ``rgb``; frames are read
in sorted order. The training samples carry the same keys as the NOCS reader's: ``model_points`` come from the
instance's mesh (``meta.txt`` names it; the released reader reads no mesh), ``pc_mask`` is all true unless
``object_aware=True`` (the released HouseCat6D training has ``obj_aware: False``: no object-aware mask), and
``domain`` is 1 (real).

Randomness and bad inputs as in every reader (:mod:`agpose.data.reader`): an item is a pure function of its key,
and a bad file raises :class:`~agpose.data.reader.BadFrameError` naming it and the fix (``on_bad_frame="skip"`` draws another
training frame, or yields the test frame's ground truth alone).
"""

from __future__ import annotations

import os
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agpose.data import depth as dp
from agpose.data import preprocess as pp
from agpose.data.constants import HOUSECAT6D_IMAGE_HEIGHT, HOUSECAT6D_IMAGE_WIDTH, HOUSECAT6D_MODEL_DIR
from agpose.data.datasets import reader_options
from agpose.data.reader import (
    BadFrameError,
    DataError,
    Detections,
    ReaderOptions,
    TestFrame,
    TestReader,
    TrainReader,
    load_color,
    load_depth,
    load_mask,
    load_pickle,
    window_of,
)
from agpose.geometry import BUILT_IN_SETS, HOUSECAT6D_CATEGORIES

__all__ = [
    "HouseCat6DTrainDataset",
    "HouseCat6DTestDataset",
    "LABEL_KEYS",
    "PREPARE_HINT",
    "SIZE",
    "TEST_SCENES",
    "TRAIN_SCENES",
    "VAL_SCENES",
    "frame_files",
    "list_frames",
    "load_intrinsics",
    "load_meta",
    "load_model_points",
    "mesh_path",
    "scene_dirs",
]

#: the file of ``conf/data/`` whose settings a reader made without ``options`` takes (a Python caller)
OPTIONS_OF = "housecat6d"

PREPARE_HINT = "check the data root with `python -m agpose.data.prepare ROOT --dataset housecat6d`"
#: Keys of a ``labels/NNNNNN_label.pkl`` that the readers need.
LABEL_KEYS = ("instance_ids", "class_ids", "bboxes", "gt_scales", "rotations", "translations")
#: ``(width, height)`` of every HouseCat6D image.
SIZE = (HOUSECAT6D_IMAGE_WIDTH, HOUSECAT6D_IMAGE_HEIGHT)
TRAIN_SCENES, VAL_SCENES, TEST_SCENES = "scene*", "val_scene*", "test_scene*"
#: HouseCat6D is a real-sensor set: the ``domain`` id of the NOCS readers' ``real``.
DOMAIN = 1

_FIX = (
    "re-create the frame's files (from the HouseCat6D download, or regenerate the synthetic tree with "
    "`python -m agpose.data.synthetic ROOT --layout housecat6d`), or remove the frame; or pass on_bad_frame='skip'"
)
_KEYS_FIX = (
    f"write it with the HouseCat6D label keys {list(LABEL_KEYS)} (the HouseCat6D download has them); "
    "or pass on_bad_frame='skip'"
)
_MESH_FIX = (
    f"put the HouseCat6D object meshes under ROOT/{HOUSECAT6D_MODEL_DIR}/<class>/<class>-<name>.obj (part of the "
    "HouseCat6D download), or fix the name in the scene's meta.txt; or pass on_bad_frame='skip'"
)


# ------------------------------------------------------------------------------------------- layout
def scene_dirs(root: str | os.PathLike, pattern: str) -> list[Path]:
    """The scene folders ``root/<pattern>`` that hold an ``rgb/`` folder, sorted (``scene*`` does not match
    ``val_scene*`` or ``test_scene*``)."""
    return sorted(p.parent for p in Path(root).glob(f"{pattern}/rgb") if p.is_dir())


def list_frames(scene: Path) -> list[str]:
    """Frame stems (``000000``, ...) of a scene: its ``rgb/*.png``, sorted."""
    return sorted(p.stem for p in (scene / "rgb").glob("*.png"))


def frame_files(scene: Path, stem: str) -> dict[str, Path]:
    """The files of one frame: ``rgb``, ``depth``, ``instance`` PNGs and the ``label`` pickle."""
    return {
        "rgb": scene / "rgb" / f"{stem}.png",
        "depth": scene / "depth" / f"{stem}.png",
        "instance": scene / "instance" / f"{stem}.png",
        "label": scene / "labels" / f"{stem}_label.pkl",
    }


def load_intrinsics(path: str | os.PathLike) -> tuple[float, float, float, float]:
    """``intrinsics.txt`` (a 3x3 matrix as text) -> ``(fx, fy, cx, cy)``; :class:`DataError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise DataError(
            f"missing camera intrinsics: {path}. Every HouseCat6D scene folder holds intrinsics.txt (its 3x3 camera "
            f"matrix, from the download); {PREPARE_HINT}."
        )
    try:
        k = np.loadtxt(path, dtype=np.float64).reshape(-1)
    except ValueError as e:
        raise DataError(f"unreadable camera intrinsics {path} ({e}): expected 9 numbers, a 3x3 matrix") from None
    if k.size != 9 or not np.all(np.isfinite(k)) or k[0] <= 0 or k[4] <= 0:
        raise DataError(
            f"bad camera intrinsics {path}: expected a 3x3 matrix [[fx 0 cx] [0 fy cy] [0 0 1]] with fx, fy > 0, "
            f"got {k.size} numbers {k.tolist()[:9]}; restore the file from the HouseCat6D download"
        )
    return float(k[0]), float(k[4]), float(k[2]), float(k[5])


def load_meta(path: str | os.PathLike) -> dict[int, tuple[int, str]]:
    """``meta.txt`` -> ``{inst_id: (class_id, name)}`` (lines ``inst_id class_id <class>-<name>``; 1-based ids)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(
            f"missing scene meta file: {path}. Every HouseCat6D training scene holds meta.txt (lines "
            f"'inst_id class_id <class>-<name>', from the download); {PREPARE_HINT}."
        )
    meta: dict[int, tuple[int, str]] = {}
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) < 3 or not (fields[0].isdigit() and fields[1].isdigit()):
            raise DataError(f"{path} line {n}: {line.strip()!r} is not 'inst_id class_id <class>-<name>'")
        meta[int(fields[0])] = (int(fields[1]), fields[2])
    return meta


def mesh_path(root: str | os.PathLike, class_id: int, name: str) -> Path:
    """The mesh of an object: ``<model dir>/<class>/<class>-<name>.obj`` (``name`` with or without the prefix)."""
    cls = HOUSECAT6D_CATEGORIES[class_id - 1]
    stem = name if name.startswith(f"{cls}-") else f"{cls}-{name}"
    return Path(root) / HOUSECAT6D_MODEL_DIR / cls / f"{stem}.obj"


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(V, 3)`` and triangles ``(F, 3)`` (0-based; polygons fanned) of a Wavefront OBJ file."""
    verts: list[list[float]] = []
    tris: list[tuple[int, int, int]] = []
    for line in path.read_text(errors="replace").splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            tris.extend((idx[0], idx[j], idx[j + 1]) for j in range(1, len(idx) - 1))
    v, f = np.asarray(verts, dtype=np.float64).reshape(-1, 3), np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0 or f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"{len(v)} vertices and {len(f)} faces with indices outside them")
    return v, f


def load_model_points(path: str | os.PathLike, n: int = 1024) -> np.ndarray:
    """``n`` area-weighted surface samples of an OBJ mesh, divided by the norm of its box extents
    ``2 max|v|`` (the toolbox's box of the mesh; the NOCS models' unit-diagonal normalisation). The samples
    depend only on the file name and content. Returns ``(n, 3)`` float32; ``ValueError`` for a bad mesh."""
    path = Path(path)
    v, f = _read_obj(path)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    extent = float(np.linalg.norm(2 * np.abs(v).max(0)))
    if not area.sum() > 0 or not extent > 0:
        raise ValueError("the mesh has no area")
    rng = np.random.default_rng(zlib.crc32(path.name.encode()))
    pick = rng.choice(len(f), n, p=area / area.sum())
    a, b = rng.random((2, n, 1))
    flip = a + b > 1
    a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
    t = tri[pick]
    pts = t[:, 0] + a * (t[:, 1] - t[:, 0]) + b * (t[:, 2] - t[:, 0])
    return (pts / extent).astype(np.float32)


def _check_root(root: str | os.PathLike) -> Path:
    root = Path(root)
    if not root.is_dir():
        raise DataError(
            f"data root {str(root)!r} does not exist. Download HouseCat6D (README) or generate the synthetic "
            f"HouseCat6D tree with `python -m agpose.data.synthetic ROOT --layout housecat6d`; {PREPARE_HINT}."
        )
    return root


@dataclass(frozen=True)
class _Scene:
    path: Path
    intrinsics: tuple[float, float, float, float]
    meta: dict[int, tuple[int, str]]


def _scenes(root: Path, pattern: str, with_meta: bool, max_scenes: int | None = None) -> list[_Scene]:
    found = scene_dirs(root, pattern)[:max_scenes]
    if not found:
        raise DataError(
            f"no {pattern}/rgb/ folder in {root}: the reader expects the HouseCat6D layout (scene01/, ..., "
            f"test_scene1/, ..., each with rgb/, depth/, instance/, labels/, intrinsics.txt); {PREPARE_HINT}."
        )
    return [
        _Scene(p, load_intrinsics(p / "intrinsics.txt"), load_meta(p / "meta.txt") if with_meta else {}) for p in found
    ]


def _label(path: Path, what: str) -> dict:
    """A label pickle with its keys, arrays of one length ``n``; 1-based class ids in 1..10."""
    label = load_pickle(path, what, LABEL_KEYS, fix=_FIX, keys_fix=_KEYS_FIX)
    n = len(label["instance_ids"])
    lengths = {k: len(label[k]) for k in LABEL_KEYS}
    if any(v != n for v in lengths.values()):
        raise BadFrameError(path, f"{what} arrays differ in length {lengths}", _FIX)
    cls = np.asarray(label["class_ids"], dtype=np.int64).reshape(n)
    if n and (cls.min() < 1 or cls.max() > len(HOUSECAT6D_CATEGORIES)):
        raise BadFrameError(path, f"class ids {cls.tolist()} outside 1..{len(HOUSECAT6D_CATEGORIES)}", _FIX)
    return label


# -------------------------------------------------------------------------------------------- train
class HouseCat6DTrainDataset(TrainReader):
    """HouseCat6D training frames (``scene*``), one random instance per item (module doc).

    Args:
        root: the HouseCat6D root.
        options, overrides: as :class:`agpose.data.nocs.NOCSTrainDataset`'s; None: the settings of
            ``conf/data/housecat6d.yaml`` (released: 224, 1024, and no ``object_aware``: the released HouseCat6D
            training computes no ``pc_mask`` (``obj_aware: False``), so every point is kept; on, ``pc_mask`` comes
            from the instance's mesh points).
        max_scenes, max_frames_per_scene: the released ``seq_length`` / ``img_length`` (None: all).
        model_points: points sampled from each mesh (``model_points`` of the sample).

    Item: the keys of :class:`~agpose.data.reader.TrainReader`, ``category`` 0-based (box 0 ... tube 9),
    ``domain`` 1, ``path`` ``<scene>/<frame>``.
    """

    symmetry = BUILT_IN_SETS["housecat6d"]
    domain = DOMAIN
    fix = _FIX
    hint = PREPARE_HINT

    def __init__(
        self,
        root: str | os.PathLike,
        options: ReaderOptions | None = None,
        *,
        max_scenes: int | None = None,
        max_frames_per_scene: int | None = None,
        model_points: int = 1024,
        **overrides: Any,
    ):
        if model_points < 1:
            raise ValueError(f"model_points must be positive, got {model_points}")
        super().__init__(reader_options(OPTIONS_OF, options, **overrides), f"HouseCat6DTrainDataset({root})")
        self.root = _check_root(root)
        self.scenes = _scenes(self.root, TRAIN_SCENES, with_meta=True, max_scenes=max_scenes)
        self.frames = [
            (i, stem) for i, sc in enumerate(self.scenes) for stem in list_frames(sc.path)[:max_frames_per_scene]
        ]
        if not self.frames:
            raise DataError(f"no frame (rgb/*.png) in the training scenes of {self.root}; {PREPARE_HINT}.")
        self.n_model_points = int(model_points)
        self._models: dict[Path, np.ndarray] = {}

    def frame_path(self, index: int) -> str:
        scene, stem = self.frames[index]
        return f"{self.scenes[scene].path.name}/{stem}"

    def model(self, scene: _Scene, instance_id: int, class_id: int) -> np.ndarray:
        """The mesh points ``(M, 3)`` of one object of a scene (cached); :class:`BadFrameError` if unusable."""
        meta_path = scene.path / "meta.txt"
        if instance_id not in scene.meta:
            raise BadFrameError(meta_path, f"instance {instance_id} of the label is not in meta.txt", _FIX)
        meta_class, name = scene.meta[instance_id]
        if meta_class != class_id:
            raise BadFrameError(meta_path, f"instance {instance_id} has class {meta_class}, the label {class_id}", _FIX)
        path = mesh_path(self.root, class_id, name)
        if path not in self._models:
            if not path.is_file():
                raise BadFrameError(path, "missing object mesh", _MESH_FIX)
            try:
                self._models[path] = load_model_points(path, self.n_model_points)
            except (OSError, ValueError) as e:
                raise BadFrameError(path, f"unreadable object mesh ({e})", _MESH_FIX) from e
        return self._models[path]

    def load(self, index: int, rng: np.random.Generator) -> dict[str, Any]:
        scene = self.scenes[self.frames[index][0]]
        files = frame_files(scene.path, self.frames[index][1])
        label = _label(files["label"], "training label")
        n_inst = len(label["instance_ids"])
        if n_inst == 0:
            raise BadFrameError(files["label"], "label has no instance", _FIX)
        k = int(rng.integers(n_inst))
        class_id, instance_id = int(label["class_ids"][k]), int(label["instance_ids"][k])
        window = window_of(label["bboxes"][k], files["label"], HOUSECAT6D_IMAGE_HEIGHT, HOUSECAT6D_IMAGE_WIDTH, _FIX)
        depth = load_depth(files["depth"], size=SIZE, fix=_FIX)
        mask = load_mask(files["instance"], size=SIZE, fix=_FIX) == instance_id
        color = lambda: load_color(files["rgb"], size=SIZE, fix=_FIX)
        inputs = self.instance_inputs(depth, mask, window, color, scene.intrinsics, rng, files["instance"], instance_id)
        model = self.model(scene, instance_id, class_id)
        return self.sample(
            inputs, class_id - 1, label["rotations"][k], label["translations"][k], label["gt_scales"][k], model,
            self.frame_path(index),
        )  # fmt: skip


# --------------------------------------------------------------------------------------------- test
def ground_truth(label: dict) -> dict[str, np.ndarray]:
    """A label's ground truth in the NOCS result form, as the released test reader builds it: 1-based class
    ids, boxes, ``gt_RTs = [||s|| R | t]`` (last row exactly 0 0 0 1), ``gt_scales = s / ||s||`` for the metric
    extents ``s = gt_scales``, handle visibility 1."""
    n = len(label["instance_ids"])
    scales = np.asarray(label["gt_scales"], dtype=np.float64).reshape(n, 3)
    norm = np.linalg.norm(scales, axis=1)
    rts = np.tile(np.eye(4), (n, 1, 1))
    rts[:, :3, :3] = np.asarray(label["rotations"], dtype=np.float64).reshape(n, 3, 3) * norm[:, None, None]
    rts[:, :3, 3] = np.asarray(label["translations"], dtype=np.float64).reshape(n, 3)
    return {
        "gt_class_ids": np.asarray(label["class_ids"], dtype=np.int64).reshape(n),
        "gt_bboxes": np.asarray(label["bboxes"], dtype=np.int64).reshape(n, 4),
        "gt_RTs": rts,
        "gt_scales": scales / np.maximum(norm, 1e-12)[:, None],
        "gt_handle_visibility": np.ones(n, dtype=np.int64),
    }


class HouseCat6DTestDataset(TestReader):
    """HouseCat6D test frames (``test_scene*``) with the labels as detections (module doc).

    Args: as :class:`agpose.data.nocs.NOCSTestDataset` (``min_pixels``: an instance is kept with more valid
    pixels than this in the whole frame, released 16); ``scenes``: the glob of the scene folders.

    Item: the keys of :class:`~agpose.data.reader.TestReader` (m = g, the label's instances): ``pred_class_ids``
    and ``pred_bboxes`` the label's, ``pred_scores`` 1, ``gt_handle_visibility`` 1, ``domain`` 1, ``path``
    ``<scene>/<frame>``, ``result_path`` the label pickle, ``category_set`` ``"housecat6d"``.
    """

    domain = DOMAIN
    category_set = "housecat6d"

    def __init__(
        self,
        root: str | os.PathLike,
        options: ReaderOptions | None = None,
        *,
        max_frames: int | None = None,
        scenes: str = TEST_SCENES,
        **overrides: Any,
    ):
        super().__init__(reader_options(OPTIONS_OF, options, **overrides), "HouseCat6DTestDataset")
        self.root = _check_root(root)
        self.scenes = _scenes(self.root, scenes, with_meta=False)
        self.frames = [(i, stem) for i, sc in enumerate(self.scenes) for stem in list_frames(sc.path)]
        if not self.frames:
            raise DataError(f"no frame (rgb/*.png) in the {scenes} scenes of {self.root}; {PREPARE_HINT}.")
        if max_frames is not None:
            self.frames = self.frames[: int(max_frames)]

    def frame(self, index: int) -> TestFrame:
        scene, stem = self.scenes[self.frames[index][0]], self.frames[index][1]
        files = frame_files(scene.path, stem)
        return TestFrame(
            result_path=files["label"], intrinsics=scene.intrinsics, path=f"{scene.path.name}/{stem}",
            color_path=str(files["rgb"]),
        )  # fmt: skip

    def read(self, index: int, frame: TestFrame, rng: np.random.Generator) -> Detections:
        """The detections of one frame: its label's instances with enough valid pixels in the whole frame."""
        scene = self.scenes[self.frames[index][0]]
        files = frame_files(scene.path, self.frames[index][1])
        label_path = files["label"]
        label = _label(label_path, "test label")
        gt = frame.gt = ground_truth(label)
        frame.candidates = len(gt["gt_class_ids"])
        h, w = HOUSECAT6D_IMAGE_HEIGHT, HOUSECAT6D_IMAGE_WIDTH
        windows = [window_of(b, label_path, h, w, _FIX) for b in label["bboxes"]]
        ids = [int(i) for i in label["instance_ids"]]
        inst = load_mask(files["instance"], size=SIZE, fix=_FIX)
        depth = load_depth(files["depth"], size=SIZE, fix=_FIX)
        color = load_color(files["rgb"], size=SIZE, fix=_FIX)
        masks = np.stack([inst == i for i in ids], axis=-1) if ids else np.zeros(inst.shape + (0,), bool)
        if self.fill_holes and ids:
            depth = dp.fill_missing(depth, window=_fill_region(windows, np.asarray(masks.any(-1))))
        valid = masks & (depth > 0)[:, :, None]
        candidates = np.flatnonzero(valid.sum(axis=(0, 1)) > self.min_pixels)  # over the whole frame
        kept_c, pts, rgbs, chooses = pp.prepare_detections(
            color, depth, masks[:, :, candidates], [windows[j] for j in candidates], scene.intrinsics,
            self.image_size, self.num_points, 0, rng,
        )  # fmt: skip
        kept = np.zeros(len(ids), dtype=bool)
        kept[candidates[kept_c]] = True
        return Detections(
            kept,
            pts,
            rgbs,
            chooses,
            gt["gt_class_ids"][kept],
            gt["gt_bboxes"][kept],
            np.ones(int(kept.sum()), np.float32),
        )


def _fill_region(windows: list[tuple[int, int, int, int]], any_mask: np.ndarray) -> tuple[int, int, int, int]:
    """The box that holds every crop window and every instance pixel: the hole filling is exact inside it."""
    boxes = list(windows)
    rows, cols = np.flatnonzero(any_mask.any(1)), np.flatnonzero(any_mask.any(0))
    if len(rows):
        boxes.append((int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1))
    b = np.asarray(boxes)
    return int(b[:, 0].min()), int(b[:, 1].max()), int(b[:, 2].min()), int(b[:, 3].max())
