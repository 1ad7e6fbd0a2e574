"""Per-instance preprocessing shared by every NOCS reader: crop, sample, back-project; array in, array out.

Semantics follow the released AG-Pose preprocessing (``provider/nocs_dataset.py``, ``utils/data_utils.py``),
written for speed: only the chosen pixels are back-projected (no full-frame coordinate grids). The crop is resized
with ``cv2.resize(..., INTER_LINEAR)`` on uint8, as the released readers do. Depth decoding and hole filling
are in :mod:`agpose.data.depth`, the training augmentation in :mod:`agpose.data.augment`.

Conventions: images are ``(H, W[, C])`` NumPy arrays, rows first; depth is in millimetres until
:func:`backproject` turns it into metres; boxes are ``[y1, x1, y2, x2]`` with exclusive maxima;
crop windows are ``(rmin, rmax, cmin, cmax)`` with exclusive maxima.

Functions (all pure; randomness comes in as a ``numpy.random.Generator``):

* :func:`crop_window`: the official ``get_bbox`` square window rule.
* :func:`select_pixels`, :func:`sample_choose`, :func:`remap_choose`, :func:`backproject`.
* :func:`normalize_rgb`: uint8 crop -> ImageNet-normalised network input (torchvision ``ToTensor`` + ``Normalize``).
* :func:`outlier_mask`: the training label ``pc_mask``.
* :func:`prepare_detections`: every detection of a frame -> network inputs (test reader, ``agpose.predict``).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from agpose.data.constants import IMAGE_HEIGHT, IMAGE_WIDTH

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "crop_window",
    "select_pixels",
    "sample_choose",
    "remap_choose",
    "backproject",
    "normalize_rgb",
    "outlier_mask",
    "prepare_detections",
]

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


# ---------------------------------------------------------------------------------- crop and choose
def crop_window(
    bbox: Sequence[int] | np.ndarray, height: int = IMAGE_HEIGHT, width: int = IMAGE_WIDTH, max_size: int = 440
) -> tuple[int, int, int, int]:
    """Square crop window around a box, the official ``get_bbox`` rule.

    ``w = (max(y2 - y1, x2 - x1) // 40 + 1) * 40`` capped at ``max_size``; centred at
    ``((y1 + y2) // 2, (x1 + x2) // 2)`` with half-size ``w // 2``; a window that leaves the image is
    shifted back in (its size is kept).

    Args:
        bbox: ``[y1, x1, y2, x2]`` integers, exclusive maxima.

    Returns:
        ``(rmin, rmax, cmin, cmax)``, exclusive maxima; ``rmax - rmin == cmax - cmin``.
    """
    y1, x1, y2, x2 = (int(v) for v in bbox)
    size = min((max(y2 - y1, x2 - x1) // 40 + 1) * 40, max_size)
    half = size // 2
    cy, cx = (y1 + y2) // 2, (x1 + x2) // 2
    rmin, rmax, cmin, cmax = cy - half, cy + half, cx - half, cx + half
    if rmin < 0:
        rmax, rmin = rmax - rmin, 0
    if cmin < 0:
        cmax, cmin = cmax - cmin, 0
    if rmax > height:
        rmin, rmax = rmin - (rmax - height), height
    if cmax > width:
        cmin, cmax = cmin - (cmax - width), width
    return rmin, rmax, cmin, cmax


def union_window(windows: Sequence[tuple[int, int, int, int]]) -> tuple[int, int, int, int]:
    """The ``(rmin, rmax, cmin, cmax)`` box holding every crop window: where a test frame's one hole filling must
    be exact (:func:`agpose.data.depth.fill_missing`'s ``window``)."""
    w = np.asarray(windows)
    return int(w[:, 0].min()), int(w[:, 1].max()), int(w[:, 2].min()), int(w[:, 3].max())


def select_pixels(mask: np.ndarray, depth: np.ndarray, window: tuple[int, int, int, int]) -> np.ndarray:
    """Flat indices (row-major in the crop) of the crop pixels with ``mask`` set and ``depth > 0``.

    Args:
        mask: ``(H, W)`` bool (or anything truthy) instance mask of the full frame.
        depth: ``(H, W)`` depth of the full frame (after hole filling when that is on).
        window: ``(rmin, rmax, cmin, cmax)``.
    """
    rmin, rmax, cmin, cmax = window
    m = np.asarray(mask[rmin:rmax, cmin:cmax], dtype=bool) & (depth[rmin:rmax, cmin:cmax] > 0)
    return np.flatnonzero(m)


def sample_choose(choose: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Draw ``n`` of the candidate pixels: with replacement when there are at most ``n``, else without."""
    if len(choose) == 0:
        raise ValueError("no candidate pixels to sample")
    idx = rng.choice(len(choose), n, replace=len(choose) <= n)
    return choose[idx]


def remap_choose(choose: np.ndarray, crop_size: int, out_size: int) -> np.ndarray:
    """Map flat indices of a ``crop_size``-square crop to flat indices of its ``out_size`` resize.

    Official rule: ``ratio = out_size / crop_size``; ``floor(row * ratio) * out_size + floor(col * ratio)``.
    """
    ratio = out_size / crop_size
    row, col = np.divmod(np.asarray(choose, dtype=np.int64), crop_size)
    return (np.floor(row * ratio) * out_size + np.floor(col * ratio)).astype(np.int64)


def backproject(
    depth_mm: np.ndarray,
    choose: np.ndarray,
    window: tuple[int, int, int, int],
    intrinsics: Sequence[float],
    depth_scale: float = 1000.0,
) -> np.ndarray:
    """Camera-frame points (metres) of the chosen crop pixels only.

    ``z = depth / depth_scale``, ``x = (u - cx) z / fx``, ``y = (v - cy) z / fy`` with ``u`` the column and
    ``v`` the row in the full frame. Equal to building the full-frame coordinate grid and indexing it.

    Args:
        depth_mm: ``(H, W)`` depth of the full frame.
        choose: ``(N,)`` flat indices in the crop (row-major, crop width ``cmax - cmin``).
        window: ``(rmin, rmax, cmin, cmax)``.
        intrinsics: ``(fx, fy, cx, cy)``.

    Returns:
        ``(N, 3)`` float32.
    """
    rmin, _, cmin, cmax = window
    row, col = np.divmod(np.asarray(choose, dtype=np.int64), cmax - cmin)
    v, u = row + rmin, col + cmin
    fx, fy, cx, cy = intrinsics
    z = depth_mm[v, u].astype(np.float32) / np.float32(depth_scale)
    x = (u - cx) * z / fx
    y = (v - cy) * z / fy
    return np.stack([x, y, z], axis=1).astype(np.float32)


# ------------------------------------------------------------------------------------------ normalise
def normalize_rgb(img: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB -> ``(3, H, W)`` float32, scaled to [0, 1] and ImageNet-normalised.

    The arithmetic of torchvision's ``ToTensor`` (``x / 255``) and ``Normalize`` (``(x - mean) / std``) in float32,
    which the released readers apply, so the values are equal to theirs.
    """
    x = img.astype(np.float32) / np.float32(255.0)
    x = (x - IMAGENET_MEAN) / IMAGENET_STD
    return np.ascontiguousarray(x.transpose(2, 0, 1))


# ----------------------------------------------------------------------------------------- points
def outlier_mask(
    pts: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    size: np.ndarray,
    model_points: np.ndarray,
    threshold: float = 0.1,
    tree=None,
) -> np.ndarray:
    """``pc_mask``: observed points whose NOCS-frame position lies within ``threshold`` of the model.

    ``q = (p - t) @ R / (|size| + 1e-8)``; a point is kept when its nearest model point is closer than
    ``threshold`` (normalised units). ``R`` should already be canonicalised for symmetric classes.

    Args:
        pts: ``(N, 3)`` camera-frame points (metres).
        rotation: ``(3, 3)``; translation ``(3,)``; size ``(3,)`` metric extents.
        model_points: ``(M, 3)`` NOCS model points.
        tree: optional prebuilt ``scipy.spatial.cKDTree`` of ``model_points``.

    Returns:
        ``(N,)`` bool.
    """
    q = (pts - translation[None, :]) @ rotation / (np.linalg.norm(size) + 1e-8)
    if tree is None:
        from scipy.spatial import cKDTree

        tree = cKDTree(model_points)
    dist, _ = tree.query(q, k=1, distance_upper_bound=threshold)
    return dist < threshold


def prepare_detections(
    color: np.ndarray,
    depth_mm: np.ndarray,
    masks: np.ndarray,
    windows: Sequence[tuple[int, int, int, int]],
    intrinsics: Sequence[float],
    image_size: int,
    num_points: int,
    min_pixels: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Network inputs of every detection of one frame (the official test preprocessing).

    Args:
        color: (H,W,3) uint8 RGB; depth_mm: (H,W) millimetres (already hole-filled if wanted);
        masks: (H,W,K) bool, one mask per detection; windows: K crop windows (:func:`crop_window`).

    Returns ``kept`` (K,) bool (a detection is kept with more than ``min_pixels`` valid pixels) and, for the
    kept ones, lists of ``pts`` (N,3) metres, ``rgb`` (3,S,S) normalised crops and ``choose`` (N,).
    """
    kept = np.zeros(len(windows), dtype=bool)
    pts, rgbs, chooses = [], [], []
    for j, window in enumerate(windows):
        rmin, rmax, cmin, cmax = window
        candidates = select_pixels(masks[:, :, j], depth_mm, window)
        if len(candidates) <= min_pixels:
            continue
        kept[j] = True
        choose = sample_choose(candidates, num_points, rng)
        pts.append(backproject(depth_mm, choose, window, intrinsics))
        crop = cv2.resize(color[rmin:rmax, cmin:cmax], (image_size, image_size), interpolation=cv2.INTER_LINEAR)
        rgbs.append(normalize_rgb(crop))
        chooses.append(remap_choose(choose, rmax - rmin, image_size))
    return kept, pts, rgbs, chooses
