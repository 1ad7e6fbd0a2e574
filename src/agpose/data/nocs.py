"""Readers of the NOCS data (CAMERA25 / REAL275) in the layout of ``docs/nocs-data-format.md``.

* :class:`NOCSTrainDataset`: one random instance of one training frame per item (``camera`` frames with the
  composed depth, or ``real`` frames), preprocessed as the official AG-Pose training reader.
* :class:`NOCSTestDataset`: one item per ``segmentation_results/<SPLIT>/results_*.pkl`` with all kept
  detections of the frame stacked, plus the frame's ground truth for the metric.

Randomness and bad inputs follow :mod:`agpose.data.reader` (the base of every reader): an item is a pure
function of its key, and a frame that cannot be used raises :class:`~agpose.data.reader.BadFrameError`
naming the file and the fix, or with ``on_bad_frame="skip"`` is counted, logged once and replaced (training)
or yields its ground truth alone (test; its objects count as misses).
"""

from __future__ import annotations

import logging
import os
import pickle
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from agpose.data import depth as dp
from agpose.data import preprocess as pp
from agpose.data.constants import CAMERA_INTRINSICS, IMAGE_HEIGHT, IMAGE_WIDTH, REAL_INTRINSICS
from agpose.data.datasets import reader_options
from agpose.data.reader import (
    FRAME_FIX,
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
from agpose.geometry import BUILT_IN_SETS, CATEGORIES

__all__ = [
    "NOCSTrainDataset",
    "NOCSTestDataset",
    "LABEL_KEYS",
    "PREPARE_HINT",
    "depth_file",
    "frame_of",
]

log = logging.getLogger(__name__)

#: the file of ``conf/data/`` whose settings a reader made without ``options`` takes (a Python caller)
OPTIONS_OF = "real275"

PREPARE_HINT = (
    "check the data root with `python -m agpose.data.prepare ROOT`, or make it from the NOCS downloads with "
    "`python -m agpose.data.prepare ROOT --build` (README section 'Preparing CAMERA25 / REAL275')"
)

#: Keys of a training ``_label.pkl`` that the reader needs.
LABEL_KEYS = ("class_ids", "instance_ids", "bboxes", "scales", "sizes", "rotations", "translations", "model_list")
#: Keys of a ``results_*.pkl`` that the test reader needs.
RESULT_GT_KEYS = ("image_path", "gt_class_ids", "gt_bboxes", "gt_RTs", "gt_scales", "gt_handle_visibility")
RESULT_PRED_KEYS = ("pred_class_ids", "pred_bboxes", "pred_scores", "pred_masks")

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


#: Advice of a label or result pickle that lacks keys.
KEYS_FIX = (
    "write it with the keys that the DPDN/AG-Pose preprocessing writes (an SPD-style label lacks 'sizes'): "
    "`python -m agpose.data.prepare ROOT --build` writes them; or pass on_bad_frame='skip'"
)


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


def depth_file(root: Path, frame: str) -> Path:
    """The depth PNG a frame is read with: CAMERA frames use the composed depth under
    ``camera_full_depths/`` (as AG-Pose), REAL frames their ``_depth.png``."""
    if frame.startswith("camera/"):
        return root / ("camera_full_depths" + frame[len("camera") :] + "_composed.png")
    return root / (frame + "_depth.png")


# -------------------------------------------------------------------------------------------- train
class NOCSTrainDataset(TrainReader):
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
        options: the reader settings (:class:`~agpose.data.reader.ReaderOptions`; ``object_aware`` must be on);
            None: those of ``conf/data/real275.yaml``. ``overrides``: fields of it to change (``image_size=...``).
        categories: train on these categories alone (names of ``agpose.CATEGORIES``); ``None``: all. The
            reader then reads every frame's label once at start, keeps the frames with an instance of them
            and draws among those instances only.

    Item (key ``i`` or ``(i, sample_seed)``): the keys of :class:`~agpose.data.reader.TrainReader`, ``domain``
    0 for camera and 1 for real, ``path`` the frame (``camera/train/00000/0000``).
    """

    symmetry = BUILT_IN_SETS["nocs"]
    fix = FRAME_FIX
    hint = PREPARE_HINT

    def __init__(
        self,
        root: str | os.PathLike,
        source: Source = "real",
        options: ReaderOptions | None = None,
        *,
        categories: Sequence[str] | None = None,
        **overrides: Any,
    ):
        if source not in TRAIN_SOURCES:
            raise ValueError(f"source must be one of {sorted(TRAIN_SOURCES)}, got {source!r}")
        options = reader_options(OPTIONS_OF, options, **overrides)
        if not options.object_aware:
            raise ValueError("object_aware=False is a HouseCat6D option: the NOCS readers always make pc_mask")
        super().__init__(options, f"NOCSTrainDataset({root}/{source})")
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
        self.category_ids: frozenset[int] | None = None
        if categories is not None:
            self._keep_categories(categories, list_path)

    def _keep_categories(self, categories: Sequence[str], list_path: Path) -> None:
        """Keep the frames with an instance of ``categories`` (``self.category_ids``, 0-based)."""
        unknown = [c for c in categories if c not in CATEGORIES]
        if unknown or not categories:
            raise ValueError(
                f"train categories (data.train_categories) must be a non-empty list of {list(CATEGORIES)}, got {list(categories)}"
            )
        self.category_ids = frozenset(CATEGORIES.index(c) for c in categories)
        kept = []
        for frame in self.frames:
            label_path = Path(f"{self.root / frame}_label.pkl")
            ids = load_pickle(label_path, "training label", LABEL_KEYS, keys_fix=KEYS_FIX)["class_ids"]
            if any(int(c) - 1 in self.category_ids for c in ids):
                kept.append(frame)
        if not kept:
            raise DataError(
                f"{list_path}: no frame has an instance of {list(categories)}; check data.train_categories."
            )
        log.info(
            "%s: %d of %d frames have an instance of %s",
            self._skips.name,
            len(kept),
            len(self.frames),
            list(categories),
        )
        self.frames = kept

    def load(self, index: int, rng: np.random.Generator) -> dict[str, Any]:
        frame = self.frames[index]
        base = self.root / frame
        label_path = Path(f"{base}_label.pkl")
        label = load_pickle(label_path, "training label", LABEL_KEYS, keys_fix=KEYS_FIX)
        n_inst = len(label["instance_ids"])
        if n_inst == 0:
            raise BadFrameError(label_path, "label has no instance", FRAME_FIX)
        if self.category_ids is None:
            k = int(rng.integers(n_inst))
        else:
            wanted = [i for i, c in enumerate(label["class_ids"]) if int(c) - 1 in self.category_ids]
            if not wanted:
                raise BadFrameError(label_path, f"no instance of the categories {sorted(self.category_ids)}", FRAME_FIX)
            k = wanted[int(rng.integers(len(wanted)))]
        cat = int(label["class_ids"][k]) - 1
        if not 0 <= cat < len(CATEGORIES):
            raise BadFrameError(label_path, f"class id {cat + 1} outside 1..{len(CATEGORIES)}", FRAME_FIX)
        model_name = str(label["model_list"][k])
        if model_name not in self.models:
            raise BadFrameError(label_path, f"model {model_name!r} not in the {self.source} model pickle", FRAME_FIX)

        window = window_of(label["bboxes"][k], label_path, IMAGE_HEIGHT, IMAGE_WIDTH, FRAME_FIX)
        depth = load_depth(depth_file(self.root, frame))
        mask_path = Path(f"{base}_mask.png")
        instance_id = int(label["instance_ids"][k])
        mask = load_mask(mask_path) == instance_id
        inputs = self.instance_inputs(
            depth, mask, window, lambda: load_color(f"{base}_color.png"), self.intrinsics, rng, mask_path, instance_id
        )
        size = float(label["scales"][k]) * np.asarray(label["sizes"][k], dtype=np.float32)
        model = self.models[model_name]
        return self.sample(
            inputs,
            cat,
            label["rotations"][k],
            label["translations"][k],
            size,
            model,
            frame,
            self.model_tree(model_name, model),
        )


# --------------------------------------------------------------------------------------------- test
def frame_of(image_path: str) -> str:
    """The frame (``real/test/scene_1/0000``) of a result's ``image_path`` (``data/real/test/...``)."""
    p = str(image_path).replace("\\", "/")
    return p[5:] if p.startswith("data/") else p.lstrip("./")


class NOCSTestDataset(TestReader):
    """Test frames of ``CAMERA25`` or ``REAL275`` from ``segmentation_results/<split>/results_*.pkl``.

    Each detection whose mask ∩ valid (hole-filled) depth ∩ square crop has more than ``min_pixels``
    pixels is kept and preprocessed like a training instance without augmentation. Every frame yields
    its ground truth, also when no detection is kept (its objects then count as misses).

    Item: the keys of :class:`~agpose.data.reader.TestReader` (m = the detections in the file),
    ``result_path`` the pkl, ``color_path`` the frame's ``_color.png``, ``category_set`` ``"nocs"``. Class ids
    are 0-based here, as in every tensor of agpose (the files hold 1-based ids).

    Args: ``root``, ``split`` (``CAMERA25`` or ``REAL275``), ``options`` and ``overrides`` as
    :class:`NOCSTrainDataset`'s, ``max_frames`` (the first frames only; None: all).
    """

    category_set = "nocs"

    def __init__(
        self,
        root: str | os.PathLike,
        split: TestSplit = "REAL275",
        options: ReaderOptions | None = None,
        *,
        max_frames: int | None = None,
        **overrides: Any,
    ):
        if split not in TEST_SPLITS:
            raise ValueError(f"split must be one of {sorted(TEST_SPLITS)}, got {split!r}")
        super().__init__(reader_options(OPTIONS_OF, options, **overrides), f"NOCSTestDataset({split})")
        self.root = _check_root(root)
        folder, self.intrinsics, self.domain = TEST_SPLITS[split]
        self.split = split
        d = _require(self.root / folder, f"{split} segmentation results")
        self.results = sorted(d.glob("results_*.pkl"))
        if not self.results:
            raise DataError(f"no results_*.pkl in {d}; {PREPARE_HINT}.")
        if max_frames is not None:
            self.results = self.results[: int(max_frames)]
        self.frames = self.results

    def frame(self, index: int) -> TestFrame:
        return TestFrame(result_path=self.results[index], intrinsics=self.intrinsics)

    def read(self, index: int, frame: TestFrame, rng: np.random.Generator) -> Detections:
        path = frame.result_path
        data = load_pickle(path, "segmentation result", RESULT_GT_KEYS, keys_fix=KEYS_FIX)
        frame.gt, frame.candidates = data, len(data.get("pred_class_ids", ()))
        frame.path = frame_of(data["image_path"])
        base = self.root / frame.path
        frame.color_path = f"{base}_color.png"
        missing = [k for k in RESULT_PRED_KEYS if k not in data]
        if missing:
            raise BadFrameError(
                path,
                f"segmentation result lacks key(s) {missing}",
                "re-create it with the DPDN/AG-Pose segmentation results (they carry these keys); or pass on_bad_frame='skip'",
            )
        masks = np.asarray(data["pred_masks"])
        cls = np.asarray(data["pred_class_ids"], dtype=np.int64).reshape(-1)
        boxes = np.asarray(data["pred_bboxes"]).reshape(-1, 4)
        scores = np.asarray(data["pred_scores"], dtype=np.float32).reshape(-1)
        m = len(cls)
        if len(boxes) != m or len(scores) != m:
            raise BadFrameError(
                path, f"{m} pred_class_ids but {len(boxes)} pred_bboxes, {len(scores)} scores", FRAME_FIX
            )
        if m and (masks.ndim != 3 or masks.shape[:2] != (IMAGE_HEIGHT, IMAGE_WIDTH) or masks.shape[2] != m):
            raise BadFrameError(path, f"pred_masks has shape {masks.shape}, expected (480, 640, {m})", FRAME_FIX)
        windows = [window_of(b, path, IMAGE_HEIGHT, IMAGE_WIDTH, FRAME_FIX) for b in boxes]
        depth = load_depth(depth_file(self.root, frame.path))
        if self.fill_holes and windows:
            depth = dp.fill_missing(depth, window=pp.union_window(windows))  # one fill, exact in all windows
        color = load_color(frame.color_path)
        kept, pts, rgbs, chooses = pp.prepare_detections(
            color, depth, masks, windows, self.intrinsics, self.image_size, self.num_points, self.min_pixels, rng
        )
        return Detections(kept, pts, rgbs, chooses, cls[kept], boxes[kept].astype(np.int64), scores[kept])
