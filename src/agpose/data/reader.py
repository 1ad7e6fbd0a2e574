"""What every reader shares: the file loaders, the bad-frame policy and the two reader bases.

A dataset's readers (:mod:`agpose.data.nocs`, :mod:`agpose.data.housecat6d`) subclass :class:`TrainReader`
and :class:`TestReader` and write only what is theirs: where a frame's files are, how its label reads and
which instances it holds. Written once here:

* the argument checks and the key rule: ``dataset[i]`` uses ``numpy.random.default_rng([seed, i])``,
  ``dataset[(i, sample_seed)]`` (what :class:`agpose.data.datamodule.EpochBatchSampler` yields)
  ``default_rng(sample_seed)``, so an item is a pure function of its key whatever the workers do;
* the bad-frame policy: ``on_bad_frame="raise"`` raises :class:`BadFrameError` naming the file and the fix;
  ``"skip"`` draws another training frame from the item's own generator (the sample's ``bad_draws`` counts the
  frames skipped to draw it) or yields a test frame's ground truth with no kept instance; each bad file is
  logged once with its reason and ``dataset.skipped`` counts them;
* the training instance's inputs (hole filling, then :func:`training_inputs`) and the sample's keys, and the
  test frame's item (:meth:`TestReader.item`).
"""

from __future__ import annotations

import logging
import os
import pickle
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from agpose.data import augment, png
from agpose.data import depth as dp
from agpose.data import preprocess as pp
from agpose.data.constants import IMAGE_HEIGHT, IMAGE_WIDTH
from agpose.errors import InputError, OnBad
from agpose.geometry import BUILT_IN_SETS, CategorySet, canonical_rotation

__all__ = [
    "BadFrameError",
    "DataError",
    "Detections",
    "OnBadFrame",
    "Reader",
    "ReaderOptions",
    "SkipCounter",
    "TestFrame",
    "TestReader",
    "TrainReader",
    "collate_frames",
    "gt_fields",
    "load_color",
    "load_depth",
    "load_mask",
    "load_pickle",
    "rng_for",
    "training_inputs",
]

log = logging.getLogger(__name__)

OnBadFrame = OnBad  # the bad-frame policy (agpose.errors.OnBad)

#: ``(width, height)`` of a NOCS frame, the default size of the loaders below.
NOCS_SIZE = (IMAGE_WIDTH, IMAGE_HEIGHT)
#: The advice of a bad frame's error unless a reader gives its own.
FRAME_FIX = (
    "re-create the frame (re-run the preprocessing or the synthetic generator), or remove it from the "
    "list file; or pass on_bad_frame='skip'"
)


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
_BUFFERS_KEPT_IN: int | None = None  # the process that has called png.reuse_freed_buffers


def _keep_buffers_in_loader_workers() -> None:
    """Once per DataLoader worker process (one that only reads frames), keep its freed frame buffers for reuse
    (:func:`agpose.data.png.reuse_freed_buffers`): about 12% off a training item with two loader workers on the
    project's 2-core machine (a quarter in one process). The main process keeps glibc's defaults."""
    global _BUFFERS_KEPT_IN
    if _BUFFERS_KEPT_IN != os.getpid() and torch.utils.data.get_worker_info() is not None:
        png.reuse_freed_buffers()
        _BUFFERS_KEPT_IN = os.getpid()


def _read_image(
    path: Path, what: str, flags: int, size: tuple[int, int] | None, fix: str, rgb: bool = False
) -> np.ndarray:
    """``cv2.imread(path, flags)``, the released readers' call (``rgb``: its colours in RGB order), with a
    :class:`BadFrameError` for a missing or undecodable file (OpenCV returns None for both) and for a size
    other than ``size`` ``(width, height)`` (None: any size)."""
    _keep_buffers_in_loader_workers()
    img = png.imread(path, flags, rgb=rgb)  # cv2.imread's array (libspng for the plain PNGs: agpose.data.png)
    if img is None and not path.is_file():
        raise BadFrameError(path, f"missing {what}", fix)
    if img is None:
        raise BadFrameError(path, f"unreadable {what} (OpenCV cannot decode it: truncated, corrupt or no image)", fix)
    if size is not None and img.shape[1::-1] != tuple(size):
        raise BadFrameError(path, f"{what} is {img.shape[1]}x{img.shape[0]}, expected {size[0]}x{size[1]}", fix)
    return img


def load_color(
    path: str | os.PathLike, *, size: tuple[int, int] | None = NOCS_SIZE, fix: str = FRAME_FIX
) -> np.ndarray:
    """``_color.png`` -> ``(480, 640, 3)`` uint8 RGB: the released ``cv2.imread(path)[:, :, ::-1]`` (OpenCV's
    colour decoding: an alpha channel is dropped, grey is replicated, 16-bit is scaled to 8), made contiguous.

    ``size`` is the expected ``(width, height)`` (HouseCat6D: 1096 x 852); ``fix`` the advice of the errors."""
    return _read_image(Path(path), "colour image", cv2.IMREAD_COLOR, size, fix, rgb=True)


def load_depth(
    path: str | os.PathLike, *, size: tuple[int, int] | None = NOCS_SIZE, fix: str = FRAME_FIX
) -> np.ndarray:
    """``_depth.png`` / ``_composed.png`` -> ``(480, 640)`` uint16 millimetres (both encodings), read as the
    released ``cv2.imread(path, -1)``."""
    path = Path(path)
    arr = _read_image(path, "depth image", cv2.IMREAD_UNCHANGED, size, fix, rgb=True)  # no channel reordering
    try:
        return dp.decode_depth(arr, rgb=True)
    except ValueError as e:
        raise BadFrameError(path, f"bad depth image ({e})", fix) from e


def load_mask(path: str | os.PathLike, *, size: tuple[int, int] = NOCS_SIZE, fix: str = FRAME_FIX) -> np.ndarray:
    """``_mask.png`` -> ``(480, 640)`` uint8 instance ids; background is 255. The released
    ``cv2.imread(path)[:, :, 2]``: the red channel of a colour PNG, a grey PNG as it is. A 16-bit PNG is an
    error (OpenCV's colour decoding would scale its ids down to 8 bits)."""
    path = Path(path)
    img = _read_image(path, "instance mask", cv2.IMREAD_UNCHANGED, size, fix)
    if img.dtype != np.uint8:
        raise BadFrameError(path, f"instance mask has {img.dtype} pixels, expected an 8-bit PNG", fix)
    return img if img.ndim == 2 else np.ascontiguousarray(img[:, :, 2])


def load_pickle(
    path: str | os.PathLike, what: str, keys: Sequence[str] = (), *, fix: str = FRAME_FIX, keys_fix: str | None = None
) -> dict:
    """A pickled dict; ``keys`` it must hold (else the error advises ``keys_fix``, by default ``fix``)."""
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
        raise BadFrameError(path, f"{what} lacks key(s) {missing}", keys_fix or fix)
    return data


def window_of(bbox: Any, path: Path, height: int, width: int, fix: str) -> tuple[int, int, int, int]:
    """The square crop window (:func:`~agpose.data.preprocess.crop_window`) of a label box ``[y1, x1, y2, x2]``
    on a ``height x width`` image; :class:`BadFrameError` naming ``path`` for a box of another form."""
    b = np.asarray(bbox)
    if b.shape != (4,) or not np.issubdtype(b.dtype, np.number):
        raise BadFrameError(path, f"bbox {b.tolist()} is not [y1, x1, y2, x2]", fix)
    return pp.crop_window(b.astype(np.int64), height, width)


# ------------------------------------------------------------------------------------- bad frames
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
        hint: str,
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
    """The frame index and the generator of a key: ``i`` -> ``default_rng([seed, i])``, ``(i, s)`` ->
    ``default_rng(s)``."""
    if isinstance(key, (tuple, list)):
        index, sample_seed = int(key[0]), int(key[1])
        return index, np.random.default_rng(sample_seed)
    index = int(key)
    return index, np.random.default_rng([int(seed), index])


@dataclass(frozen=True)
class ReaderOptions:
    """The settings every reader takes, one object for all of them: the keys of a file of ``conf/data/`` that
    reach the readers (``base.yaml`` defines each; :meth:`agpose.data.datasets.DataConfig.reader_options` builds
    this from a run's config, :func:`agpose.data.datasets.reader_options` from a file of ``conf/data/`` for a
    Python caller). No field has a default here: the YAML is the one definition.

    ``image_size`` S, ``num_points`` N, ``outlier_threshold`` (``pc_mask`` distance in NOCS units, official
    0.1), ``object_aware`` (compute ``pc_mask``; else every point is kept), ``fill_holes`` (IP-Basic hole
    filling of the depth inside the crop), ``point_noise``, ``color_jitter``, ``image_noise`` (the official
    training augmentations; an integer ``C`` for ``image_noise``: the noise sized for ``C``-pixel crops,
    :func:`agpose.data.augment.noise_scale`), ``min_pixels`` (a test detection is kept with more valid pixels
    than this, official 16), ``on_bad_frame`` (``raise`` or ``skip``), ``seed`` (of integer keys),
    ``max_skips`` (bad training frames in a row before an item gives up).
    """

    image_size: int
    num_points: int
    outlier_threshold: float
    object_aware: bool
    fill_holes: bool
    point_noise: bool
    color_jitter: bool
    image_noise: bool | int
    min_pixels: int
    on_bad_frame: OnBadFrame
    seed: int
    max_skips: int

    def __post_init__(self) -> None:
        if self.on_bad_frame not in ("raise", "skip"):
            raise ValueError(f"on_bad_frame must be 'raise' or 'skip', got {self.on_bad_frame!r}")
        if self.image_size < 1 or self.num_points < 1:
            raise ValueError(f"image_size and num_points must be positive, got {self.image_size}, {self.num_points}")


class Reader(Dataset):
    """What both reader bases hold: the options, the bad-frame policy, the seed of integer keys and the skip
    counter; ``frames`` (set by the subclass, one entry per frame) gives the length."""

    frames: Sequence[Any]

    def __init__(self, options: ReaderOptions, name: str):
        self.options = options
        self.image_size, self.num_points = int(options.image_size), int(options.num_points)
        self.on_bad_frame: OnBadFrame = options.on_bad_frame
        self.seed = int(options.seed)
        self._skips = SkipCounter(name)

    @property
    def skipped(self) -> int:
        """Frames skipped so far in this process."""
        return self._skips.count

    def __len__(self) -> int:
        return len(self.frames)


# -------------------------------------------------------------------------------------------- train
class TrainingOptions(Protocol):
    """The preprocessing settings of a training reader that :func:`training_inputs` reads."""

    image_size: int
    num_points: int
    point_noise: bool
    color_jitter: bool
    image_noise_scale: float | None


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
    if opts.image_noise_scale is not None:
        rgb = augment.official_image_noise(rgb, rng, opts.image_noise_scale)
    return pts, pp.normalize_rgb(rgb), pp.remap_choose(choose, rmax - rmin, opts.image_size)


class TrainReader(Reader):
    """Base of the training readers: one instance drawn at random from one frame per item.

    A subclass sets, before it is read, ``frames`` (one entry per frame; ``len`` is the dataset's length),
    and the class attributes ``symmetry`` (the category set whose symmetries canonicalise the label rotations),
    ``domain`` (0 synthetic camera, 1 real sensor), ``fix`` (the advice of its bad-frame errors) and ``hint``
    (the check command of a run of bad frames); it implements :meth:`load`, which reads frame ``index`` and
    returns :meth:`sample` or raises :class:`BadFrameError`.

    Args: ``options`` (:class:`ReaderOptions`: training reads all but ``min_pixels``), ``name`` (in the log's skip
    lines).

    Item: ``pts (N,3)`` float32 metres, ``rgb (3,S,S)`` float32 ImageNet-normalised, ``choose (N,)`` int64 in
    ``[0, S*S)``, ``category ()`` int64 0-based, ``rotation (3,3)`` (canonicalised for symmetric categories),
    ``translation (3,)``, ``size (3,)`` float32 metres, ``model_points (M,3)`` float32 NOCS, ``pc_mask (N,)``
    bool, ``domain ()`` int64, ``bad_draws ()`` int64; ``path`` str (the frame).
    """

    symmetry: CategorySet = BUILT_IN_SETS["nocs"]
    domain: int = 0
    fix: str = FRAME_FIX
    hint: str = ""

    def __init__(self, options: ReaderOptions, name: str):
        super().__init__(options, name)
        self.outlier_threshold, self.object_aware = float(options.outlier_threshold), bool(options.object_aware)
        self.fill_holes, self.point_noise = bool(options.fill_holes), bool(options.point_noise)
        self.color_jitter = bool(options.color_jitter)
        self.image_noise_scale = augment.noise_scale(options.image_noise, self.image_size)
        self.max_skips = int(options.max_skips)
        self._trees: dict[Any, Any] = {}

    def model_tree(self, key: Any, points: np.ndarray) -> Any:
        """A KD-tree of one model's ``points`` (M, 3) for ``pc_mask``, built once per ``key`` and process."""
        tree = self._trees.get(key)
        if tree is None:
            from scipy.spatial import cKDTree

            tree = self._trees[key] = cKDTree(points)
        return tree

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Any]:
        index, rng = rng_for(self.seed, key)
        return self._skips.draw(self.load, index, rng, len(self.frames), self.on_bad_frame, self.max_skips, self.hint)

    def load(self, index: int, rng: np.random.Generator) -> dict[str, Any]:
        """The sample of frame ``index`` with generator ``rng``; raises :class:`BadFrameError`."""
        raise NotImplementedError

    def instance_inputs(
        self,
        depth: np.ndarray,
        mask: np.ndarray,
        window: tuple[int, int, int, int],
        color: Callable[[], np.ndarray],
        intrinsics: Sequence[float],
        rng: np.random.Generator,
        mask_path: Path,
        instance_id: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(pts, rgb, choose)`` of the instance ``mask`` (H, W) bool in the crop ``window``: the depth
        hole-filled (exact inside the window, a fraction of the cost) when ``fill_holes``, then
        :func:`training_inputs`; :class:`BadFrameError` naming ``mask_path`` when no pixel is usable."""
        if self.fill_holes:
            depth = dp.fill_missing(depth, window=window)
        inputs = training_inputs(depth, mask, window, color, intrinsics, self, rng)
        if inputs is None:
            raise BadFrameError(
                mask_path, f"instance {instance_id} has no pixel with valid depth in its crop", self.fix
            )
        return inputs

    def sample(
        self,
        inputs: tuple[np.ndarray, np.ndarray, np.ndarray],
        category: int,
        rotation: Any,
        translation: Any,
        size: Any,
        model_points: np.ndarray,
        path: str,
        tree: Any = None,
    ) -> dict[str, Any]:
        """The item of one instance: ``inputs`` from :meth:`instance_inputs`, its 0-based ``category``, label
        pose (``rotation`` 3x3 object -> camera, ``translation`` metres), metric ``size`` and ``model_points``
        (M, 3); ``tree`` an optional KD-tree of the model points for ``pc_mask``."""
        pts, rgb, choose = inputs
        rot = torch.as_tensor(np.asarray(rotation, dtype=np.float32).reshape(3, 3))
        if self.symmetry.is_symmetric(category):  # (the torch calls only where they change something)
            rot = canonical_rotation(rot[None], torch.tensor([category]), self.symmetry)[0]
        t = np.asarray(translation, dtype=np.float32).reshape(3)
        s = np.asarray(size, dtype=np.float32).reshape(3)
        if self.object_aware:
            pc_mask = pp.outlier_mask(
                pts.astype(np.float64), rot.numpy().astype(np.float64), t.astype(np.float64), s, model_points,
                self.outlier_threshold, tree=tree,
            )  # fmt: skip
        else:
            pc_mask = np.ones(len(pts), dtype=bool)
        return {
            "pts": torch.from_numpy(pts),
            "rgb": torch.from_numpy(rgb),
            "choose": torch.from_numpy(choose),
            "category": torch.tensor(category, dtype=torch.long),
            "rotation": rot,
            "translation": torch.from_numpy(t),
            "size": torch.from_numpy(s),
            "model_points": torch.from_numpy(model_points),
            "pc_mask": torch.from_numpy(pc_mask),
            "domain": torch.tensor(self.domain, dtype=torch.long),
            "path": path,
        }


# --------------------------------------------------------------------------------------------- test
@dataclass
class TestFrame:
    """What a test item says of its frame. :meth:`TestReader.frame` fills what is known before a file is
    read; :meth:`TestReader.read` the rest as it reads (so a bad frame's item keeps what was read)."""

    result_path: Path  # the file that lists the frame's objects (``result_path`` of the item)
    intrinsics: tuple[float, float, float, float]
    path: str = ""  # the frame, as the ``path`` field
    color_path: str = ""  # the full colour image, for drawing
    gt: dict | None = None  # ground truth in the NOCS result form (1-based ids), see :func:`gt_fields`
    candidates: int = 0  # the detections of the frame (the length of ``kept``)


@dataclass
class Detections:
    """The kept detections of a test frame: ``kept (m,)`` bool over the frame's candidates, and for the K kept
    ones ``pts``, ``rgb``, ``choose`` (lists of arrays), ``class_ids (K,)`` 1-based, ``boxes (K,4)``,
    ``scores (K,)``."""

    kept: np.ndarray
    pts: list[np.ndarray] = field(default_factory=list)
    rgb: list[np.ndarray] = field(default_factory=list)
    choose: list[np.ndarray] = field(default_factory=list)
    class_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.int64))
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))


def gt_fields(data: dict | None) -> dict[str, torch.Tensor]:
    """The ground-truth tensors of a test item from a NOCS-result-form dict (1-based ``gt_class_ids``,
    ``gt_bboxes``, ``gt_RTs``, ``gt_scales``, ``gt_handle_visibility``); empty ones for None."""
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
        "gt_handle_visibility": torch.as_tensor(np.asarray(data["gt_handle_visibility"], dtype=np.int64).reshape(g)),
    }


class TestReader(Reader):
    """Base of the test readers: one item per frame, all of its kept detections stacked, with its ground truth.

    A subclass sets ``frames`` (one entry per frame), the class attributes ``domain`` and ``category_set``
    (``"nocs"``, ``"housecat6d"``: what drawing needs), and implements :meth:`frame` (what is known of frame
    ``index`` without reading it) and :meth:`read` (reads its files into the :class:`TestFrame`, returns the
    :class:`Detections`; raises :class:`BadFrameError`).

    Args: ``options`` (:class:`ReaderOptions`: a test reader reads ``image_size``, ``num_points``, ``fill_holes``,
    ``min_pixels``, ``on_bad_frame`` and ``seed``), ``name`` (in the log's skip lines).

    Item (K kept detections, g GT objects, m candidates): ``pts (K,N,3)``, ``rgb (K,3,S,S)``, ``choose (K,N)``,
    ``category (K,)`` 0-based; ``pred_class_ids (K,)`` 0-based, ``pred_bboxes (K,4)`` int64, ``pred_scores
    (K,)``; ``kept (m,)`` bool; ``gt_class_ids (g,)`` 0-based, ``gt_bboxes (g,4)``, ``gt_RTs (g,4,4)``,
    ``gt_scales (g,3)`` (normalised extents), ``gt_handle_visibility (g,)`` int64; ``domain ()``; ``index ()``;
    ``path`` (the frame) and ``result_path`` str; ``skipped`` bool and ``reason`` str (set when the frame was
    bad and ``on_bad_frame="skip"``); what drawing the frame needs, so that no consumer knows the file layout:
    ``color_path`` str, ``intrinsics`` (fx, fy, cx, cy), ``category_set`` str.
    """

    domain: int = 0
    category_set: str = "nocs"

    def __init__(self, options: ReaderOptions, name: str):
        super().__init__(options, name)
        self.fill_holes, self.min_pixels = bool(options.fill_holes), int(options.min_pixels)

    def frame(self, index: int) -> TestFrame:
        """What is known of frame ``index`` before a file is read."""
        raise NotImplementedError

    def read(self, index: int, frame: TestFrame, rng: np.random.Generator) -> Detections:
        """Read frame ``index``: fill ``frame`` (``gt``, ``candidates``, ...) and return its detections."""
        raise NotImplementedError

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Any]:
        index, rng = rng_for(self.seed, key)
        frame = self.frame(index)
        try:
            return self.item(index, frame, self.read(index, frame, rng))
        except BadFrameError as e:
            if self.on_bad_frame == "raise":
                raise
            self._skips.note(e)
            return self.item(index, frame, None, reason=str(e))

    def item(self, index: int, frame: TestFrame, det: Detections | None, reason: str = "") -> dict[str, Any]:
        """The item of one frame (class doc); ``det`` None: none kept (a bad frame)."""
        s, n = self.image_size, self.num_points
        if det is None:
            det = Detections(kept=np.zeros(frame.candidates, dtype=bool))
        some = len(det.pts) > 0
        cls = np.asarray(det.class_ids, dtype=np.int64).reshape(-1) - 1
        item: dict[str, Any] = {
            "pts": torch.from_numpy(np.stack(det.pts)) if some else torch.zeros(0, n, 3),
            "rgb": torch.from_numpy(np.stack(det.rgb)) if some else torch.zeros(0, 3, s, s),
            "choose": torch.from_numpy(np.stack(det.choose)) if some else torch.zeros(0, n, dtype=torch.long),
            "category": torch.from_numpy(cls),
            "pred_class_ids": torch.from_numpy(cls.copy()),
            "pred_bboxes": torch.from_numpy(np.asarray(det.boxes, dtype=np.int64).reshape(-1, 4)),
            "pred_scores": torch.from_numpy(np.asarray(det.scores, dtype=np.float32).reshape(-1)),
            "kept": torch.from_numpy(det.kept),
        }
        item.update(gt_fields(frame.gt))
        item.update(
            domain=torch.tensor(self.domain),
            index=torch.tensor(index),
            path=frame.path,
            result_path=str(frame.result_path),
            skipped=bool(reason),
            reason=reason,
            color_path=frame.color_path,
            intrinsics=tuple(float(v) for v in frame.intrinsics),
            category_set=self.category_set,
        )
        return item


def collate_frames(batch: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Collate for test/val loaders: frames stay separate (a list of per-frame dicts)."""
    return list(batch)
