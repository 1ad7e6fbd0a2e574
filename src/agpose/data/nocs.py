"""Readers of the NOCS data (CAMERA25 / REAL275) in the layout of ``docs/nocs-data-format.md``.

* :class:`NOCSTrainDataset`: one random instance of one training frame per item (``camera`` frames with the
  composed depth, or ``real`` frames), preprocessed as the official AG-Pose training reader.
* :class:`NOCSTestDataset`: one item per ``segmentation_results/<SPLIT>/results_*.pkl`` with all kept
  detections of the frame stacked, plus the frame's ground truth for the metric.

Randomness: an item is a pure function of its key. ``dataset[i]`` uses the generator
``numpy.random.default_rng([seed, i])``; ``dataset[(i, sample_seed)]`` (what
:class:`agpose.data.datamodule.EpochBatchSampler` yields) uses ``default_rng(sample_seed)``. So the same seed
gives the same samples whatever the number of workers or their scheduling.

Bad inputs are never silently replaced: with ``on_bad_frame="raise"`` a frame that cannot be used raises
:class:`BadFrameError` naming the file and the fix; with ``"skip"`` the training reader draws another frame
(from the item's own generator; each sample carries ``bad_draws``, the frames skipped to draw it, which the
training loop counts as ``train/bad_frames`` and stops on when too many of an epoch's draws are bad) and the
test reader yields the frame's ground truth with no kept instance (so its objects count as misses). Either
way each bad file is logged once with its reason, and ``dataset.skipped`` counts them.
"""

from __future__ import annotations

import logging
import os
import pickle
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal, Protocol

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from agpose.data import augment
from agpose.data import depth as dp
from agpose.data import preprocess as pp
from agpose.data.constants import CAMERA_INTRINSICS, IMAGE_HEIGHT, IMAGE_WIDTH, REAL_INTRINSICS
from agpose.errors import InputError
from agpose.geometry import CATEGORIES, SYMMETRIC_IDS, canonicalize_symmetric

__all__ = [
    "DataError",
    "BadFrameError",
    "NOCSTrainDataset",
    "NOCSTestDataset",
    "collate_frames",
    "load_color",
    "load_depth",
    "load_mask",
    "load_pickle",
    "training_inputs",
    "PREPARE_HINT",
]

log = logging.getLogger(__name__)

PREPARE_HINT = (
    "check the data root with `python -m agpose.data.prepare ROOT` (README section 'Preparing CAMERA25 / REAL275')"
)

#: Keys of a training ``_label.pkl`` that the reader needs.
LABEL_KEYS = ("class_ids", "instance_ids", "bboxes", "scales", "sizes", "rotations", "translations", "model_list")
#: Keys of a ``results_*.pkl`` that the test reader needs.
RESULT_GT_KEYS = ("image_path", "gt_class_ids", "gt_bboxes", "gt_RTs", "gt_scales", "gt_handle_visibility")
RESULT_PRED_KEYS = ("pred_class_ids", "pred_bboxes", "pred_scores", "pred_masks")

OnBadFrame = Literal["raise", "skip"]
Source = Literal["camera", "real"]
TestSplit = Literal["CAMERA25", "REAL275"]

#: Training sources: list file, model pickle, intrinsics, domain id.
TRAIN_SOURCES: dict[str, tuple[str, str, tuple[float, float, float, float], int]] = {
    "camera": ("camera/train_list.txt", "obj_models/camera_train.pkl", CAMERA_INTRINSICS, 0),
    "real": ("real/train_list.txt", "obj_models/real_train.pkl", REAL_INTRINSICS, 1),
}
#: Test splits: folder under segmentation_results, intrinsics, domain id.
TEST_SPLITS: dict[str, tuple[str, tuple[float, float, float, float], int]] = {
    "CAMERA25": ("segmentation_results/CAMERA25", CAMERA_INTRINSICS, 0),
    "REAL275": ("segmentation_results/REAL275", REAL_INTRINSICS, 1),
}
#: Domain ids carried by every sample (``domain`` field).
DOMAINS = ("camera", "real")


class DataError(InputError):
    """A data root, list or model file that is missing or unusable (the message names it and the fix)."""


class BadFrameError(DataError):
    """One frame that cannot be used; ``path`` is the offending file, ``reason`` a short label."""

    def __init__(self, path: str | os.PathLike, reason: str | None = None, fix: str | None = None):
        if reason is None:  # rebuilt from its message (a DataLoader worker re-raises it in the main process)
            self.path, self.reason, self.fix = "", str(path), ""
            super().__init__(str(path))
            return
        self.path, self.reason, self.fix = str(path), reason, fix or ""
        super().__init__(f"{reason}: {self.path}. Fix: {fix}")


# ------------------------------------------------------------------------------------------- file IO
_FRAME_FIX = (
    "re-create the frame (re-run the preprocessing or the synthetic generator), or remove it from the "
    "list file; or pass on_bad_frame='skip'"
)


#: ``(width, height)`` of every NOCS frame, the default of the loaders below.
NOCS_SIZE = (IMAGE_WIDTH, IMAGE_HEIGHT)
_KEYS_FIX = (
    "write it with the keys that the DPDN/AG-Pose preprocessing writes (an SPD-style label lacks 'sizes': use the "
    "DPDN preprocessing); or pass on_bad_frame='skip'"
)


def _read_image(path: Path, what: str, flags: int, size: tuple[int, int], fix: str) -> np.ndarray:
    """``cv2.imread(path, flags)``, the released readers' call, with a :class:`BadFrameError` for a missing or
    undecodable file (OpenCV returns None for both) and for a size other than ``size`` ``(width, height)``."""
    if not path.is_file():
        raise BadFrameError(path, f"missing {what}", fix)
    img = cv2.imread(str(path), flags)
    if img is None:
        raise BadFrameError(path, f"unreadable {what} (OpenCV cannot decode it: truncated, corrupt or no image)", fix)
    if img.shape[1::-1] != tuple(size):
        raise BadFrameError(path, f"{what} is {img.shape[1]}x{img.shape[0]}, expected {size[0]}x{size[1]}", fix)
    return img


def load_color(path: str | os.PathLike, *, size: tuple[int, int] = NOCS_SIZE, fix: str = _FRAME_FIX) -> np.ndarray:
    """``_color.png`` -> ``(480, 640, 3)`` uint8 RGB: the released ``cv2.imread(path)[:, :, ::-1]`` (OpenCV's
    colour decoding: an alpha channel is dropped, grey is replicated, 16-bit is scaled to 8), made contiguous.

    ``size`` is the expected ``(width, height)`` (HouseCat6D: 1096 x 852); ``fix`` the advice of the errors."""
    bgr = _read_image(Path(path), "colour image", cv2.IMREAD_COLOR, size, fix)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def load_depth(path: str | os.PathLike, *, size: tuple[int, int] = NOCS_SIZE, fix: str = _FRAME_FIX) -> np.ndarray:
    """``_depth.png`` / ``_composed.png`` -> ``(480, 640)`` uint16 millimetres (both encodings), read as the
    released ``cv2.imread(path, -1)``."""
    path = Path(path)
    arr = _read_image(path, "depth image", cv2.IMREAD_UNCHANGED, size, fix)
    try:
        return dp.decode_depth(arr)
    except ValueError as e:
        raise BadFrameError(path, f"bad depth image ({e})", fix) from e


def load_mask(path: str | os.PathLike, *, size: tuple[int, int] = NOCS_SIZE, fix: str = _FRAME_FIX) -> np.ndarray:
    """``_mask.png`` -> ``(480, 640)`` uint8 instance ids; background is 255. The released
    ``cv2.imread(path)[:, :, 2]``: the red channel of a colour PNG, a grey PNG as it is. A 16-bit PNG is an
    error (OpenCV's colour decoding would scale its ids down to 8 bits)."""
    path = Path(path)
    img = _read_image(path, "instance mask", cv2.IMREAD_UNCHANGED, size, fix)
    if img.dtype != np.uint8:
        raise BadFrameError(path, f"instance mask has {img.dtype} pixels, expected an 8-bit PNG", fix)
    return img if img.ndim == 2 else np.ascontiguousarray(img[:, :, 2])


def load_pickle(
    path: str | os.PathLike, what: str, keys: Sequence[str] = (), *, fix: str = _FRAME_FIX, keys_fix: str = _KEYS_FIX
) -> dict:
    """A pickled dict; ``keys`` it must hold (else the error advises ``keys_fix``)."""
    path = Path(path)
    if not path.is_file():
        raise BadFrameError(path, f"missing {what}", fix)
    try:
        with open(path, "rb") as f:
            data = pickle.load(f)
    except Exception as e:
        raise BadFrameError(path, f"unreadable {what} ({type(e).__name__}: {e})", fix) from e
    if not isinstance(data, dict):
        raise BadFrameError(path, f"{what} is a {type(data).__name__}, expected a dict", fix)
    missing = [k for k in keys if k not in data]
    if missing:
        raise BadFrameError(path, f"{what} lacks key(s) {missing}", keys_fix)
    return data


def _require(path: Path, what: str) -> Path:
    if not path.exists():
        raise DataError(
            f"missing {what}: {path}. The reader expects the NOCS layout (camera/, real/, "
            f"camera_full_depths/, obj_models/, segmentation_results/); {PREPARE_HINT}."
        )
    return path


def _check_root(root: str | os.PathLike) -> Path:
    root = Path(root)
    if not root.is_dir():
        raise DataError(
            f"data root {str(root)!r} does not exist. Download and preprocess NOCS (README section 'Preparing CAMERA25 / REAL275') or "
            "generate the synthetic set with `python -m agpose.data.prepare ROOT --generate`; "
            f"{PREPARE_HINT}."
        )
    return root


def _load_models(path: Path) -> dict[str, np.ndarray]:
    with open(path, "rb") as f:
        models = pickle.load(f)
    out = {str(k): np.ascontiguousarray(v, dtype=np.float32) for k, v in models.items()}
    counts = {v.shape for v in out.values()}
    if len(counts) > 1:
        raise DataError(f"{path}: models have different point counts {sorted(counts)}; all must be equal (M, 3)")
    return out


class SkipCounter:
    """Per-process count of skipped frames; each bad file is logged once, with its reason."""

    def __init__(self, name: str):
        self.name = name
        self.count = 0
        self.reasons: Counter[str] = Counter()
        self._logged: set[str] = set()

    def draw(
        self,
        load: Callable[[int, np.random.Generator], dict[str, Any]],
        index: int,
        rng: np.random.Generator,
        n_frames: int,
        on_bad_frame: OnBadFrame,
        max_skips: int,
        hint: str = PREPARE_HINT,
    ) -> dict[str, Any]:
        """``load(index, rng)``; with ``on_bad_frame="skip"`` a bad frame is noted and another one drawn from
        ``rng``. The sample carries ``bad_draws``, the frames skipped to draw it (``train/bad_frames``)."""
        for bad in range(max_skips + 1):
            try:
                sample = load(index, rng)
                sample["bad_draws"] = torch.tensor(bad)
                return sample
            except BadFrameError as e:
                if on_bad_frame == "raise":
                    raise
                self.note(e)
                index = int(rng.integers(n_frames))
        raise DataError(f"{max_skips} bad frames in a row in {self.name}; {hint}.")

    def note(self, err: BadFrameError) -> None:
        self.count += 1
        self.reasons[err.reason.split(" (")[0]] += 1
        key = err.path or str(err)
        if key not in self._logged:
            self._logged.add(key)
            log.warning("%s: skipped bad frame (%d so far in this process): %s", self.name, self.count, err)


def rng_for(seed: int, key: Any) -> tuple[int, np.random.Generator]:
    if isinstance(key, (tuple, list)):
        index, sample_seed = int(key[0]), int(key[1])
        return index, np.random.default_rng(sample_seed)
    index = int(key)
    return index, np.random.default_rng([int(seed), index])


def depth_file(root: Path, frame: str) -> Path:
    """The depth PNG a frame is read with: CAMERA frames use the composed depth under
    ``camera_full_depths/`` (as AG-Pose), REAL frames their ``_depth.png``."""
    if frame.startswith("camera/"):
        return root / ("camera_full_depths" + frame[len("camera") :] + "_composed.png")
    return root / (frame + "_depth.png")


def _window_of(bbox: Any, path: Path) -> tuple[int, int, int, int]:
    b = np.asarray(bbox)
    if b.shape != (4,):
        raise BadFrameError(path, f"bbox {b.tolist()} is not [y1, x1, y2, x2]", _FRAME_FIX)
    return pp.crop_window(b.astype(np.int64))


class TrainingOptions(Protocol):
    """The preprocessing settings of a training reader that :func:`training_inputs` reads."""

    image_size: int
    num_points: int
    point_noise: bool
    color_jitter: bool
    image_noise: bool


def training_inputs(
    depth: np.ndarray,
    mask: np.ndarray,
    window: tuple[int, int, int, int],
    color: Callable[[], np.ndarray],
    intrinsics: Sequence[float],
    opts: TrainingOptions,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Network inputs of one training instance, the official training preprocessing (every training reader's).

    ``num_points`` pixels of ``mask`` with ``depth > 0`` in the crop ``window`` (with replacement when there are
    no more), back-projected with ``intrinsics`` (fx, fy, cx, cy), optional point noise; the colour crop
    (``color()`` is called only when there are pixels) resized to ``image_size``, optional colour jitter and
    image noise, ImageNet-normalised; ``choose`` remapped to the resized crop. Randomness in that order from
    ``rng``. Returns ``(pts (N,3), rgb (3,S,S), choose (N,))``, or None when the crop holds no such pixel.
    """
    candidates = pp.select_pixels(mask, depth, window)
    if len(candidates) == 0:
        return None
    choose = pp.sample_choose(candidates, opts.num_points, rng)
    pts = pp.backproject(depth, choose, window, intrinsics)
    if opts.point_noise:
        pts = augment.point_noise(pts, rng)
    rmin, rmax, cmin, cmax = window
    rgb = cv2.resize(color()[rmin:rmax, cmin:cmax], (opts.image_size,) * 2, interpolation=cv2.INTER_LINEAR)
    if opts.color_jitter:
        rgb = augment.color_jitter(rgb, rng)
    if opts.image_noise:
        rgb = augment.official_image_noise(rgb, rng)
    return pts, pp.normalize_rgb(rgb), pp.remap_choose(choose, rmax - rmin, opts.image_size)


# -------------------------------------------------------------------------------------------- train
class NOCSTrainDataset(Dataset):
    """Training frames of ``camera`` (CAMERA, composed depth) or ``real`` (REAL train).

    One item = one instance drawn at random from one frame (``camera/train_list.txt`` or
    ``real/train_list.txt``): crop window from the GT box (:func:`~agpose.data.preprocess.crop_window`),
    ``num_points`` pixels of mask and valid (hole-filled) depth, back-projected, optional point noise;
    the crop resized to ``image_size`` with optional colour jitter and the official image noise; the
    ``choose`` indices remapped to the resized crop; the GT pose and metric size (``scales * sizes``),
    the rotation canonicalised for symmetric classes, the instance's model points and ``pc_mask``.

    Args:
        root: data root (holds ``camera/``, ``real/``, ``camera_full_depths/``, ``obj_models/``).
        source: ``"camera"`` or ``"real"``.
        image_size: crop size S (224 official, 192 paper).
        num_points: N.
        outlier_threshold: ``pc_mask`` distance threshold in NOCS units (official 0.1).
        fill_holes: IP-Basic hole filling of the depth (released: on; a few ms for the crop of one sample).
        point_noise, color_jitter, image_noise: the official training augmentations.
        on_bad_frame: ``"raise"`` or ``"skip"`` (see module doc).
        seed: base seed for integer keys.
        max_skips: give up (raise) after this many bad frames in a row for one item.

    Item (key ``i`` or ``(i, sample_seed)``), tensors: ``pts (N,3)`` float32 metres, ``rgb (3,S,S)``
    float32 ImageNet-normalised, ``choose (N,)`` int64 in ``[0, S*S)``, ``category ()`` int64 0-based,
    ``rotation (3,3)``, ``translation (3,)``, ``size (3,)`` float32 metres, ``model_points (M,3)``
    float32 NOCS, ``pc_mask (N,)`` bool, ``domain ()`` int64 (0 camera, 1 real); ``path`` str (the frame).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        source: Source = "real",
        image_size: int = 224,
        num_points: int = 1024,
        outlier_threshold: float = 0.1,
        fill_holes: bool = True,
        point_noise: bool = True,
        color_jitter: bool = True,
        image_noise: bool = True,
        on_bad_frame: OnBadFrame = "raise",
        seed: int = 0,
        max_skips: int = 100,
    ):
        if source not in TRAIN_SOURCES:
            raise ValueError(f"source must be one of {sorted(TRAIN_SOURCES)}, got {source!r}")
        if on_bad_frame not in ("raise", "skip"):
            raise ValueError(f"on_bad_frame must be 'raise' or 'skip', got {on_bad_frame!r}")
        if image_size < 1 or num_points < 1:
            raise ValueError(f"image_size and num_points must be positive, got {image_size}, {num_points}")
        self.root = _check_root(root)
        list_rel, model_rel, self.intrinsics, self.domain = TRAIN_SOURCES[source]
        self.source = source
        list_path = _require(self.root / list_rel, f"{source} training list")
        prefix = list_rel.split("/")[0]
        with open(list_path) as f:
            self.frames = [f"{prefix}/{line.strip()}" for line in f if line.strip()]
        if not self.frames:
            raise DataError(f"{list_path} lists no frame; {PREPARE_HINT}.")
        self.models = _load_models(_require(self.root / model_rel, f"{source} model points"))
        self.image_size, self.num_points = int(image_size), int(num_points)
        self.outlier_threshold = float(outlier_threshold)
        self.fill_holes, self.point_noise = bool(fill_holes), bool(point_noise)
        self.color_jitter, self.image_noise = bool(color_jitter), bool(image_noise)
        self.on_bad_frame: OnBadFrame = on_bad_frame
        self.seed, self.max_skips = int(seed), int(max_skips)
        self._skips = SkipCounter(f"NOCSTrainDataset({root}/{source})")
        self._trees: dict[str, Any] = {}

    @property
    def skipped(self) -> int:
        """Frames skipped so far in this process."""
        return self._skips.count

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Any]:
        index, rng = rng_for(self.seed, key)
        return self._skips.draw(self.load, index, rng, len(self.frames), self.on_bad_frame, self.max_skips)

    def _tree(self, name: str):
        tree = self._trees.get(name)
        if tree is None:
            from scipy.spatial import cKDTree

            tree = self._trees[name] = cKDTree(self.models[name])
        return tree

    def load(self, index: int, rng: np.random.Generator) -> dict[str, Any]:
        """The sample of frame ``index`` with generator ``rng``; raises :class:`BadFrameError`."""
        frame = self.frames[index]
        base = self.root / frame
        label_path = Path(f"{base}_label.pkl")
        label = load_pickle(label_path, "training label", LABEL_KEYS)
        n_inst = len(label["instance_ids"])
        if n_inst == 0:
            raise BadFrameError(label_path, "label has no instance", _FRAME_FIX)
        k = int(rng.integers(n_inst))
        cat = int(label["class_ids"][k]) - 1
        if not 0 <= cat < len(CATEGORIES):
            raise BadFrameError(label_path, f"class id {cat + 1} outside 1..{len(CATEGORIES)}", _FRAME_FIX)
        model_name = str(label["model_list"][k])
        if model_name not in self.models:
            raise BadFrameError(label_path, f"model {model_name!r} not in the {self.source} model pickle", _FRAME_FIX)

        window = _window_of(label["bboxes"][k], label_path)
        depth = load_depth(depth_file(self.root, frame))
        if self.fill_holes:
            depth = dp.fill_missing(depth, window=window)  # exact inside the window, a fraction of the cost
        mask_path = Path(f"{base}_mask.png")
        mask = load_mask(mask_path) == int(label["instance_ids"][k])
        inputs = training_inputs(
            depth, mask, window, lambda: load_color(f"{base}_color.png"), self.intrinsics, self, rng
        )
        if inputs is None:
            raise BadFrameError(
                mask_path, f"instance {int(label['instance_ids'][k])} has no pixel with valid depth", _FRAME_FIX
            )
        pts, rgb, choose = inputs

        rotation = torch.as_tensor(np.asarray(label["rotations"][k], dtype=np.float32))
        if cat in SYMMETRIC_IDS:
            rotation = canonicalize_symmetric(rotation[None], torch.tensor([cat]))[0]
        translation = np.asarray(label["translations"][k], dtype=np.float32)
        size = (float(label["scales"][k]) * np.asarray(label["sizes"][k], dtype=np.float32)).astype(np.float32)
        pc_mask = pp.outlier_mask(
            pts.astype(np.float64),
            rotation.numpy().astype(np.float64),
            translation.astype(np.float64),
            size,
            self.models[model_name],
            self.outlier_threshold,
            tree=self._tree(model_name),
        )
        return {
            "pts": torch.from_numpy(pts),
            "rgb": torch.from_numpy(rgb),
            "choose": torch.from_numpy(choose),
            "category": torch.tensor(cat, dtype=torch.long),
            "rotation": rotation,
            "translation": torch.from_numpy(translation),
            "size": torch.from_numpy(size),
            "model_points": torch.from_numpy(self.models[model_name]),
            "pc_mask": torch.from_numpy(pc_mask),
            "domain": torch.tensor(self.domain, dtype=torch.long),
            "path": frame,
        }


# --------------------------------------------------------------------------------------------- test
def frame_of(image_path: str) -> str:
    p = str(image_path).replace("\\", "/")
    return p[5:] if p.startswith("data/") else p.lstrip("./")


class NOCSTestDataset(Dataset):
    """Test frames of ``CAMERA25`` or ``REAL275`` from ``segmentation_results/<split>/results_*.pkl``.

    Each detection whose mask ∩ valid (hole-filled) depth ∩ square crop has more than ``min_pixels``
    pixels is kept and preprocessed like a training instance without augmentation. Every frame yields
    its ground truth, also when no detection is kept (its objects then count as misses).

    Item (one frame; K kept detections, g GT objects, m detections in the file): ``pts (K,N,3)``,
    ``rgb (K,3,S,S)``, ``choose (K,N)``, ``category (K,)`` 0-based; ``pred_class_ids (K,)`` 0-based,
    ``pred_bboxes (K,4)`` int64, ``pred_scores (K,)`` of the kept detections; ``kept (m,)`` bool;
    ``gt_class_ids (g,)`` 0-based, ``gt_bboxes (g,4)``, ``gt_RTs (g,4,4)``, ``gt_scales (g,3)``
    (NOCS-normalised extents), ``gt_handle_visibility (g,)`` int64; ``domain ()``; ``index ()``;
    ``path`` (frame) and ``result_path`` (the pkl) str; ``skipped`` bool and ``reason`` str (set when
    the frame's inputs were bad and ``on_bad_frame="skip"``); what drawing the frame needs, so that no
    consumer knows the file layout: ``color_path`` str (the full colour image), ``intrinsics`` (fx, fy,
    cx, cy), ``category_set`` (``"nocs"``). Class ids are 0-based here, as in every tensor of agpose (the
    files hold 1-based ids). The HouseCat6D test reader gives the same keys.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split: TestSplit = "REAL275",
        image_size: int = 224,
        num_points: int = 1024,
        fill_holes: bool = True,
        min_pixels: int = 16,
        on_bad_frame: OnBadFrame = "raise",
        seed: int = 0,
        max_frames: int | None = None,
    ):
        if split not in TEST_SPLITS:
            raise ValueError(f"split must be one of {sorted(TEST_SPLITS)}, got {split!r}")
        if on_bad_frame not in ("raise", "skip"):
            raise ValueError(f"on_bad_frame must be 'raise' or 'skip', got {on_bad_frame!r}")
        self.root = _check_root(root)
        folder, self.intrinsics, self.domain = TEST_SPLITS[split]
        self.split = split
        d = _require(self.root / folder, f"{split} segmentation results")
        self.results = sorted(d.glob("results_*.pkl"))
        if not self.results:
            raise DataError(f"no results_*.pkl in {d}; {PREPARE_HINT}.")
        if max_frames is not None:
            self.results = self.results[: int(max_frames)]
        self.image_size, self.num_points = int(image_size), int(num_points)
        self.fill_holes, self.min_pixels = bool(fill_holes), int(min_pixels)
        self.on_bad_frame: OnBadFrame = on_bad_frame
        self.seed = int(seed)
        self._skips = SkipCounter(f"NOCSTestDataset({split})")

    @property
    def skipped(self) -> int:
        return self._skips.count

    def __len__(self) -> int:
        return len(self.results)

    def _empty(self, index: int, path: Path, gt: dict | None, reason: str = "") -> dict[str, Any]:
        s, n = self.image_size, self.num_points
        g = gt or {}
        frame = frame_of(g["image_path"]) if "image_path" in g else ""
        m = len(g.get("pred_class_ids", ()))
        item: dict[str, Any] = {
            "pts": torch.zeros(0, n, 3),
            "rgb": torch.zeros(0, 3, s, s),
            "choose": torch.zeros(0, n, dtype=torch.long),
            "category": torch.zeros(0, dtype=torch.long),
            "pred_class_ids": torch.zeros(0, dtype=torch.long),
            "pred_bboxes": torch.zeros(0, 4, dtype=torch.long),
            "pred_scores": torch.zeros(0),
            "kept": torch.zeros(m, dtype=torch.bool),
        }
        item.update(self._gt_fields(g) if gt is not None else self._gt_fields(None))
        item.update(
            domain=torch.tensor(self.domain),
            index=torch.tensor(index),
            path=frame,
            result_path=str(path),
            skipped=bool(reason),
            reason=reason,
            color_path=f"{self.root / frame}_color.png" if frame else "",
            intrinsics=tuple(float(v) for v in self.intrinsics),
            category_set="nocs",
        )
        return item

    @staticmethod
    def _gt_fields(data: dict | None) -> dict[str, torch.Tensor]:
        if data is None:
            return {
                "gt_class_ids": torch.zeros(0, dtype=torch.long),
                "gt_bboxes": torch.zeros(0, 4, dtype=torch.long),
                "gt_RTs": torch.zeros(0, 4, 4),
                "gt_scales": torch.zeros(0, 3),
                "gt_handle_visibility": torch.zeros(0, dtype=torch.long),
            }
        g = len(data["gt_class_ids"])
        return {
            "gt_class_ids": torch.as_tensor(np.asarray(data["gt_class_ids"], dtype=np.int64).reshape(g) - 1),
            "gt_bboxes": torch.as_tensor(np.asarray(data["gt_bboxes"], dtype=np.int64).reshape(g, 4)),
            "gt_RTs": torch.as_tensor(np.asarray(data["gt_RTs"], dtype=np.float32).reshape(g, 4, 4)),
            "gt_scales": torch.as_tensor(np.asarray(data["gt_scales"], dtype=np.float32).reshape(g, 3)),
            "gt_handle_visibility": torch.as_tensor(
                np.asarray(data["gt_handle_visibility"], dtype=np.int64).reshape(g)
            ),
        }

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Any]:
        index, rng = rng_for(self.seed, key)
        path = self.results[index]
        gt = None
        try:
            gt = load_pickle(path, "segmentation result", RESULT_GT_KEYS)
            missing = [k for k in RESULT_PRED_KEYS if k not in gt]
            if missing:
                raise BadFrameError(
                    path,
                    f"segmentation result lacks key(s) {missing}",
                    "re-create it with the DPDN/AG-Pose segmentation results (they carry these keys); or pass on_bad_frame='skip'",
                )
            return self.load(index, path, gt, rng)
        except BadFrameError as e:
            if self.on_bad_frame == "raise":
                raise
            self._skips.note(e)
            return self._empty(index, path, gt, reason=str(e))

    def load(self, index: int, path: Path, data: dict, rng: np.random.Generator) -> dict[str, Any]:
        frame = frame_of(data["image_path"])
        base = self.root / frame
        masks = np.asarray(data["pred_masks"])
        cls = np.asarray(data["pred_class_ids"], dtype=np.int64).reshape(-1)
        boxes = np.asarray(data["pred_bboxes"]).reshape(-1, 4)
        scores = np.asarray(data["pred_scores"], dtype=np.float32).reshape(-1)
        m = len(cls)
        if len(boxes) != m or len(scores) != m:
            raise BadFrameError(
                path, f"{m} pred_class_ids but {len(boxes)} pred_bboxes, {len(scores)} scores", _FRAME_FIX
            )
        if m and (masks.ndim != 3 or masks.shape[:2] != (IMAGE_HEIGHT, IMAGE_WIDTH) or masks.shape[2] != m):
            raise BadFrameError(path, f"pred_masks has shape {masks.shape}, expected (480, 640, {m})", _FRAME_FIX)
        windows = [_window_of(b, path) for b in boxes]
        depth = load_depth(depth_file(self.root, frame))
        if self.fill_holes and windows:
            w = np.asarray(windows)  # one fill, exact inside the union box of all crop windows
            depth = dp.fill_missing(depth, window=(w[:, 0].min(), w[:, 1].max(), w[:, 2].min(), w[:, 3].max()))
        color = load_color(f"{base}_color.png")
        kept, pts, rgbs, chooses = pp.prepare_detections(
            color, depth, masks, windows, self.intrinsics, self.image_size, self.num_points, self.min_pixels, rng
        )
        if not kept.any():
            item = self._empty(index, path, data)
            item["kept"] = torch.from_numpy(kept)
            return item
        item = {
            "pts": torch.from_numpy(np.stack(pts)),
            "rgb": torch.from_numpy(np.stack(rgbs)),
            "choose": torch.from_numpy(np.stack(chooses)),
            "category": torch.from_numpy(cls[kept] - 1),
            "pred_class_ids": torch.from_numpy(cls[kept] - 1),
            "pred_bboxes": torch.from_numpy(boxes[kept].astype(np.int64)),
            "pred_scores": torch.from_numpy(scores[kept]),
            "kept": torch.from_numpy(kept),
        }
        item.update(self._gt_fields(data))
        item.update(
            domain=torch.tensor(self.domain),
            index=torch.tensor(index),
            path=frame,
            result_path=str(path),
            skipped=False,
            reason="",
            color_path=f"{base}_color.png",
            intrinsics=tuple(float(v) for v in self.intrinsics),
            category_set="nocs",
        )
        return item


def collate_frames(batch: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Collate for test/val loaders: frames stay separate (a list of per-frame dicts)."""
    return list(batch)
