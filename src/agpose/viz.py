"""Visualisation: 3D pose boxes, keypoints and keypoint NOCS-error maps drawn on images.

Every function is pure: it takes arrays and returns a new ``(H, W, 3)`` ``uint8`` RGB image (inputs are
never modified, there is no global state). Drawing uses Pillow's ``ImageDraw``; no OpenCV.

Conventions (as in :mod:`agpose.models.rotation`): ``x_cam = s R x_nocs + t`` with column vectors, ``s``
the NOCS scale ``||size||``, ``size`` the metric box extents and ``t`` the box centre in metres, so the
metric box corner ``c`` maps to ``R c + t``. Intrinsics are ``(fx, fy, cx, cy)`` (or a ``(3, 3)`` matrix);
pixel ``(u, v)`` is (column, row) with integer values at pixel centres. Category ids are 0-based.

What follows the official ``visualize.py`` / ``utils/draw_utils.py`` (facts, not code):

* box corners in the official order (4 corners of the +y face, then the -y face);
* the -y face drawn at 0.3x the colour, pillars at 0.6x, then the +y face at full colour, width 3;
* axes of length ``0.3 * ||size||`` (0.3 NOCS units): z blue, x red, then y green last;
* projected points truncated to integer pixels before drawing;
* GT green ``(0, 255, 0)``, predictions red ``(255, 0, 0)`` on the same image; bottle/bowl/can GT, and mug
  GT with a hidden handle, have their free y rotation removed first;
* keypoint NOCS-error map: filled circles of radius 3, colour ``GREEN + e (RED - GREEN)`` with
  ``e = min(||nocs_gt - nocs_pred||, 0.2) / 0.2`` and ``nocs_gt = R^T (p - t) / ||size||``.

Additions: the same y canonicalisation may be applied to predictions (on by default, so a symmetric
prediction lines up with its GT box), box edges are clipped at a near plane (``z = 1 mm``) so boxes
partly behind the camera still draw correctly, and keypoints can be drawn on the network's resized crop.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image, ImageDraw

from agpose.data.preprocess import IMAGENET_MEAN, IMAGENET_STD
from agpose.geometry import CATEGORY_SETS, box_corners, canonical_rotation

__all__ = [
    "GT_COLOR",
    "PRED_COLOR",
    "KPT_COLOR",
    "project_points",
    "draw_pose_box",
    "draw_frame_poses",
    "keypoints_to_crop_pixels",
    "draw_keypoints",
    "keypoint_error_colors",
    "keypoint_error_map",
    "denormalize_rgb",
    "save_image",
]

#: Colours (RGB, 0-255) of the official visualisation.
GT_COLOR: tuple[int, int, int] = (0, 255, 0)
PRED_COLOR: tuple[int, int, int] = (255, 0, 0)
KPT_COLOR: tuple[int, int, int] = (0, 255, 0)
_RED = np.array([255.0, 0.0, 0.0])
_GREEN = np.array([0.0, 255.0, 0.0])
_BLUE = (0, 0, 255)

#: Mug category id (0-based): symmetric about y only when its handle is hidden.
#: Near plane (metres) at which box edges are clipped.
_NEAR = 1e-3
#: Drawing coordinates are clipped to the image grown by this many pixels on each side.
_MARGIN = 64

# ----------------------------------------------------------------------------------------- input checks


def _to_numpy(x: Any, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x)
    except Exception as e:  # pragma: no cover - exotic inputs
        raise ValueError(f"{name} must be array-like, got {type(x).__name__}") from e


def _float_array(x: Any, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """``x`` as float64 with ``shape`` (``None`` = any length); ValueError naming ``name`` otherwise."""
    a = _to_numpy(x, name)
    if a.ndim != len(shape) or any(s is not None and d != s for d, s in zip(a.shape, shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{name} must have shape {want}, got {tuple(a.shape)}")
    if not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise ValueError(f"{name} must be numeric, got dtype {a.dtype}")
    return a.astype(np.float64)


def _intrinsics(intrinsics: Any) -> tuple[float, float, float, float]:
    k = _to_numpy(intrinsics, "intrinsics")
    if k.shape == (3, 3):
        return float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    if k.shape == (4,):
        fx, fy, cx, cy = (float(v) for v in k)
        return fx, fy, cx, cy
    raise ValueError(f"intrinsics must be (fx, fy, cx, cy) or a (3, 3) matrix, got shape {tuple(k.shape)}")


def _image(image: Any, name: str = "image") -> np.ndarray:
    a = _to_numpy(image, name)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{name} must have shape (H, W, 3), got {tuple(a.shape)}")
    if a.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8, got dtype {a.dtype}")
    return a


def _color(color: Any, name: str = "color") -> tuple[int, int, int]:
    c = _to_numpy(color, name).reshape(-1)
    if c.shape != (3,):
        raise ValueError(f"{name} must be an RGB triple, got {tuple(c.shape)} values")
    return tuple(int(v) for v in np.clip(c, 0, 255))  # type: ignore[return-value]


def _category(category: Any, name: str = "category", category_set: str = "nocs") -> int:
    arr = _to_numpy(category, name)
    if arr.size != 1 or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name} must be one integer 0-based category id, got {category!r}")
    c = int(arr.reshape(-1)[0])
    n = len(CATEGORY_SETS[category_set].categories)
    if not 0 <= c < n:
        raise ValueError(f"{name} must be a 0-based id in [0, {n}) of {category_set}, got {c}")
    return c


# ----------------------------------------------------------------------------------------- geometry


def project_points(pts: Any, intrinsics: Any) -> np.ndarray:
    """Pinhole projection of camera-frame points.

    ``u = fx x / z + cx``, ``v = fy y / z + cy``. Points with ``z <= 0`` give non-finite or mirrored
    values; the drawing functions clip or skip them.

    Args:
        pts: ``(N, 3)`` camera-frame points in metres.
        intrinsics: ``(fx, fy, cx, cy)`` or a ``(3, 3)`` matrix.

    Returns:
        ``(N, 2)`` float64 pixel coordinates ``(u, v)`` (column, row).

    Example:
        >>> project_points([[0.0, 0.0, 1.0], [0.1, -0.2, 2.0]], (500.0, 500.0, 320.0, 240.0))
        array([[320., 240.],
               [345., 190.]])
    """
    p = _float_array(pts, "pts", (None, 3))
    fx, fy, cx, cy = _intrinsics(intrinsics)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = fx * p[:, 0] / p[:, 2] + cx
        v = fy * p[:, 1] / p[:, 2] + cy
    return np.stack([u, v], axis=1)


def _canonical(R: np.ndarray, category: int, handle_visible: bool, category_set: str = "nocs") -> np.ndarray:
    """``R`` (3, 3) with its category's symmetry removed (the symmetric ids of ``category_set``, their axes and
    discrete groups, and the mug whose handle is hidden), by :func:`agpose.geometry.canonical_rotation`; others
    come back unchanged."""
    cs = CATEGORY_SETS[category_set]
    R_c = canonical_rotation(torch.from_numpy(R)[None], torch.tensor([category]), cs, handle_visible)
    return R_c[0].numpy()


def _clip_near(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Clip the 3D segment ``p-q`` to ``z >= _NEAR``; None when it lies wholly in front of the plane."""
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        return None
    if p[2] < _NEAR and q[2] < _NEAR:
        return None
    if p[2] < _NEAR:
        p = p + (q - p) * (_NEAR - p[2]) / (q[2] - p[2])
    elif q[2] < _NEAR:
        q = q + (p - q) * (_NEAR - q[2]) / (p[2] - q[2])
    return p, q


def _clip_rect(a: np.ndarray, b: np.ndarray, w: int, h: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Liang-Barsky clip of the 2D segment ``a-b`` to the image grown by ``_MARGIN`` pixels."""
    lo = np.array([-_MARGIN, -_MARGIN], dtype=np.float64)
    hi = np.array([w + _MARGIN, h + _MARGIN], dtype=np.float64)
    d = b - a
    t0, t1 = 0.0, 1.0
    for k in range(2):
        for pk, qk in ((-d[k], a[k] - lo[k]), (d[k], hi[k] - a[k])):
            if pk == 0:
                if qk < 0:
                    return None
                continue
            r = qk / pk
            if pk < 0:
                t0 = max(t0, r)
            else:
                t1 = min(t1, r)
            if t0 > t1:
                return None
    return a + t0 * d, a + t1 * d


def _pixel(p: np.ndarray) -> tuple[int, int]:
    # Truncation to integer pixels, as the official ``np.int32`` cast (floor for the visible range).
    return int(np.trunc(p[0])), int(np.trunc(p[1]))


def _segment(
    draw: ImageDraw.ImageDraw,
    p: np.ndarray,
    q: np.ndarray,
    K: tuple[float, float, float, float],
    size: tuple[int, int],
    color: tuple[int, int, int],
    width: int,
) -> None:
    seg = _clip_near(p, q)
    if seg is None:
        return
    uv = project_points(np.stack(seg), K)
    seg2 = _clip_rect(uv[0], uv[1], *size)
    if seg2 is None:
        return
    draw.line([_pixel(seg2[0]), _pixel(seg2[1])], fill=color, width=width)


_TOP_EDGES = ((0, 1), (1, 3), (3, 2), (2, 0))
_GROUND_EDGES = ((4, 5), (5, 7), (7, 6), (6, 4))
_PILLARS = ((0, 4), (1, 5), (2, 6), (3, 7))


def _draw_box(
    draw: ImageDraw.ImageDraw,
    R: np.ndarray,
    t: np.ndarray,
    size: np.ndarray,
    K: tuple[float, float, float, float],
    img_size: tuple[int, int],
    color: tuple[int, int, int],
    width: int,
    axes: bool,
) -> None:
    corners = box_corners(_float_array(size, "size", (3,))) @ R.T + t
    scaled = lambda f: (int(color[0] * f), int(color[1] * f), int(color[2] * f))
    for edges, col in ((_GROUND_EDGES, scaled(0.3)), (_PILLARS, scaled(0.6)), (_TOP_EDGES, color)):
        for i, j in edges:
            _segment(draw, corners[i], corners[j], K, img_size, col, width)
    if axes:
        length = 0.3 * float(np.linalg.norm(size))
        for k, col in ((2, _BLUE), (0, _color(_RED)), (1, _color(_GREEN))):
            _segment(draw, t, t + length * R[:, k], K, img_size, col, width)


def _check_pose(R: Any, t: Any, size: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return _float_array(R, "R", (3, 3)), _float_array(t, "t", (3,)), _float_array(size, "size", (3,))


def draw_pose_box(
    image: Any,
    R: Any,
    t: Any,
    size: Any,
    intrinsics: Any,
    color: Any = GT_COLOR,
    width: int = 3,
    axes: bool = True,
) -> np.ndarray:
    """Draw one posed 3D box (and its axes) on a copy of ``image``.

    Corners ``R c + t`` of :func:`agpose.geometry.box_corners` ``(size)`` are projected; the -y face is drawn at 0.3x
    ``color``, the pillars at 0.6x, the +y face at full ``color``; then the axes from ``t`` of length
    ``0.3 ||size||``: z blue, x red, y green (last).

    Args:
        image: ``(H, W, 3)`` uint8 RGB.
        R: ``(3, 3)`` rotation (columns: object axes in the camera frame).
        t: ``(3,)`` box centre in metres.
        size: ``(3,)`` metric extents (``s * nocs_size``).
        intrinsics: ``(fx, fy, cx, cy)`` or ``(3, 3)``.
        color: RGB 0-255.
        width: line width in pixels.
        axes: draw the object axes.

    Returns:
        ``(H, W, 3)`` uint8, a new array.
    """
    img = _image(image)
    Rn, tn, sn = _check_pose(R, t, size)
    K = _intrinsics(intrinsics)
    col = _color(color)
    if int(width) < 1:
        raise ValueError(f"width must be >= 1, got {width}")
    pil = Image.fromarray(np.ascontiguousarray(img))
    _draw_box(ImageDraw.Draw(pil), Rn, tn, sn, K, (img.shape[1], img.shape[0]), col, int(width), axes)
    return np.asarray(pil, dtype=np.uint8).copy()


def _parse_gt(gt: Sequence[Sequence[Any]], category_set: str) -> list[tuple[Any, ...]]:
    """:func:`draw_frame_poses`'s GT as checked ``(R, t, size, category, handle_visible)``."""
    parsed_gt = []
    for i, g in enumerate(gt):
        if len(g) != 5:
            raise ValueError(f"gt[{i}] must be (R, t, size, category, handle_visible), got {len(g)} items")
        R, t, s = _check_pose(*g[:3])
        parsed_gt.append((R, t, s, _category(g[3], f"gt[{i}] category", category_set), bool(g[4])))
    return parsed_gt


def _parse_pred(pred: Sequence[Sequence[Any]], mug_flags: list[bool], category_set: str) -> list[tuple[Any, ...]]:
    """:func:`draw_frame_poses`'s predictions as checked ``(R, t, size, category, handle_visible)``; without its
    own flag a prediction takes that of the only handle-class GT (``mug_flags``), else is handle-visible."""
    parsed_pred = []
    for i, p in enumerate(pred):
        if len(p) not in (4, 5):
            raise ValueError(f"pred[{i}] must be (R, t, size, category[, handle_visible]), got {len(p)} items")
        R, t, s = _check_pose(*p[:3])
        cat = _category(p[3], f"pred[{i}] category", category_set)
        if len(p) == 5:
            handle = bool(p[4])
        else:
            handle = mug_flags[0] if len(mug_flags) == 1 else True
        parsed_pred.append((R, t, s, cat, handle))
    return parsed_pred


def draw_frame_poses(
    image: Any,
    gt: Sequence[Sequence[Any]],
    pred: Sequence[Sequence[Any]],
    intrinsics: Any,
    *,
    gt_color: Any = GT_COLOR,
    pred_color: Any = PRED_COLOR,
    width: int = 3,
    axes: bool = True,
    canonicalize_pred: bool = True,
    category_set: str = "nocs",
) -> np.ndarray:
    """GT boxes (green) and predicted boxes (red) of one frame on a copy of ``image``.

    GT of bottle/bowl/can (ids 0, 1, 3), and of mugs (5) whose handle is hidden, have their y rotation
    removed first (:func:`agpose.geometry.canonical_rotation`), as in the official ``visualize.py``. With
    ``canonicalize_pred`` the same is done to predictions (the official code does not), so a symmetric
    prediction lines up with its GT box. A prediction may carry its own ``handle_visible`` as a fifth
    element; otherwise a mug prediction takes the flag of the only mug GT of the frame, and is treated as
    handle-visible (not symmetric) when there is not exactly one. GT is drawn first, predictions on top.

    Args:
        image: ``(H, W, 3)`` uint8 RGB.
        gt: ``(R (3,3), t (3,), size (3,), category, handle_visible)`` per GT instance (metric size).
        pred: ``(R, t, size, category)`` or ``(R, t, size, category, handle_visible)`` per prediction.
        intrinsics: ``(fx, fy, cx, cy)`` or ``(3, 3)``.
        gt_color, pred_color: RGB 0-255.
        width: line width.
        axes: draw the object axes.
        canonicalize_pred: apply the symmetric canonicalisation to predictions too.
        category_set: the benchmark of the category ids (``nocs``, ``housecat6d``: its symmetric ids, no
            handle rule).

    Returns:
        ``(H, W, 3)`` uint8, a new array.
    """
    img = _image(image)
    K = _intrinsics(intrinsics)
    gcol, pcol = _color(gt_color, "gt_color"), _color(pred_color, "pred_color")
    parsed_gt = _parse_gt(gt, category_set)
    mug_flags = [h for (_, _, _, c, h) in parsed_gt if c == CATEGORY_SETS[category_set].handle_id]
    parsed_pred = _parse_pred(pred, mug_flags, category_set)

    pil = Image.fromarray(np.ascontiguousarray(img))
    draw = ImageDraw.Draw(pil)
    wh = (img.shape[1], img.shape[0])
    for R, t, s, cat, handle in parsed_gt:
        _draw_box(draw, _canonical(R, cat, handle, category_set), t, s, K, wh, gcol, int(width), axes)
    for R, t, s, cat, handle in parsed_pred:
        Rd = _canonical(R, cat, handle, category_set) if canonicalize_pred else R
        _draw_box(draw, Rd, t, s, K, wh, pcol, int(width), axes)
    return np.asarray(pil, dtype=np.uint8).copy()


# ----------------------------------------------------------------------------------------- keypoints


def keypoints_to_crop_pixels(
    kpts: Any,
    intrinsics: Any,
    bbox: Sequence[int],
    crop_size: int,
) -> np.ndarray:
    """Map camera-frame points to pixel coordinates of the resized network crop.

    The frame projection ``(u, v)`` is shifted by the crop window and scaled with the pixel-centre
    mapping of the readers' bilinear resize (``cv2.resize(..., INTER_LINEAR)``):
    ``u' = (u - cmin + 0.5) * crop_size / (cmax - cmin) - 0.5`` (and likewise ``v'`` with rows).

    Args:
        kpts: ``(k, 3)`` camera-frame points in metres.
        intrinsics: ``(fx, fy, cx, cy)`` or ``(3, 3)``.
        bbox: crop window ``(rmin, rmax, cmin, cmax)`` in the frame, exclusive maxima.
        crop_size: side ``S`` of the resized square crop.

    Returns:
        ``(k, 2)`` float64 ``(u', v')`` in crop pixels.
    """
    uv = project_points(_float_array(kpts, "kpts", (None, 3)), intrinsics)
    b = _to_numpy(bbox, "bbox").reshape(-1)
    if b.shape != (4,):
        raise ValueError(f"bbox must be (rmin, rmax, cmin, cmax), got {tuple(b.shape)} values")
    rmin, rmax, cmin, cmax = (float(v) for v in b)
    if rmax <= rmin or cmax <= cmin:
        raise ValueError(f"bbox must have rmax > rmin and cmax > cmin, got {tuple(b.tolist())}")
    if int(crop_size) < 1:
        raise ValueError(f"crop_size must be >= 1, got {crop_size}")
    u = (uv[:, 0] - cmin + 0.5) * crop_size / (cmax - cmin) - 0.5
    v = (uv[:, 1] - rmin + 0.5) * crop_size / (rmax - rmin) - 0.5
    return np.stack([u, v], axis=1)


def _colors(colors: Any, k: int, default: tuple[int, int, int]) -> list[tuple[int, int, int]]:
    if colors is None:
        return [default] * k
    c = _to_numpy(colors, "colors")
    if c.shape == (3,):
        return [_color(c, "colors")] * k
    if c.shape != (k, 3):
        raise ValueError(f"colors must have shape (3,) or ({k}, 3), got {tuple(c.shape)}")
    c = np.clip(np.rint(c.astype(np.float64)), 0, 255).astype(int)
    return [tuple(int(v) for v in row) for row in c]  # type: ignore[misc]


def _circles(img: np.ndarray, uv: np.ndarray, colors: list[tuple[int, int, int]], radius: int) -> np.ndarray:
    pil = Image.fromarray(np.ascontiguousarray(img))
    draw = ImageDraw.Draw(pil)
    h, w = img.shape[:2]
    for (u, v), col in zip(uv, colors):
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        x, y = _pixel(np.array([u, v]))
        if x < -radius or y < -radius or x > w + radius or y > h + radius:
            continue
        draw.ellipse([x - radius, y - radius, x + radius, y + radius], fill=col)
    return np.asarray(pil, dtype=np.uint8).copy()


def draw_keypoints(
    crop: Any,
    keypoints: Any,
    colors: Any = None,
    radius: int = 2,
    *,
    intrinsics: Any = None,
    bbox: Sequence[int] | None = None,
) -> np.ndarray:
    """Filled keypoint dots over a crop (or any image).

    Args:
        crop: ``(S, S, 3)`` uint8 RGB, or the network's ``(3, S, S)`` ImageNet-normalised float
            tensor/array (denormalised with :func:`denormalize_rgb`). Any ``H x W`` works.
        keypoints: ``(k, 2)`` pixel coordinates ``(u, v)`` in the crop, or ``(k, 3)`` camera-frame points,
            which need ``intrinsics`` and the crop window ``bbox`` (mapped with
            :func:`keypoints_to_crop_pixels`, ``crop_size = S``).
        colors: None (green), one RGB triple, or ``(k, 3)`` RGB values in 0-255.
        radius: dot radius in pixels.
        intrinsics: ``(fx, fy, cx, cy)`` or ``(3, 3)``; only for 3D keypoints.
        bbox: ``(rmin, rmax, cmin, cmax)``; only for 3D keypoints.

    Returns:
        ``(H, W, 3)`` uint8, a new array.
    """
    c = _to_numpy(crop, "crop")
    if c.ndim == 3 and c.shape[0] == 3 and np.issubdtype(c.dtype, np.floating):
        img = denormalize_rgb(c)
    elif c.ndim == 3 and c.shape[2] == 3 and c.dtype == np.uint8:
        img = c
    else:
        raise ValueError(
            f"crop must be (S, S, 3) uint8 or a normalised (3, S, S) float, got {tuple(c.shape)} {c.dtype}"
        )
    k = _to_numpy(keypoints, "keypoints")
    if k.ndim != 2 or k.shape[1] not in (2, 3):
        raise ValueError(f"keypoints must have shape (k, 2) or (k, 3), got {tuple(k.shape)}")
    if k.shape[1] == 3:
        if intrinsics is None or bbox is None:
            raise ValueError("keypoints given in 3D (k, 3) need intrinsics and bbox to map them into the crop")
        if img.shape[0] != img.shape[1]:
            raise ValueError(f"crop must be square for 3D keypoints, got {img.shape[:2]}")
        uv = keypoints_to_crop_pixels(k, intrinsics, bbox, img.shape[0])
    else:
        uv = _float_array(k, "keypoints", (None, 2))
    if int(radius) < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    return _circles(img, uv, _colors(colors, uv.shape[0], KPT_COLOR), int(radius))


def keypoint_error_colors(err: Any, threshold: float = 0.2) -> np.ndarray:
    """Official error colours: ``GREEN + e (RED - GREEN)``, ``e = clip(err, 0, threshold) / threshold``.

    Args:
        err: ``(k,)`` NOCS errors.
        threshold: error at which the colour is fully red.

    Returns:
        ``(k, 3)`` uint8 RGB (rounded).
    """
    e = _float_array(err, "err", (None,))
    if not threshold > 0:
        raise ValueError(f"threshold must be > 0, got {threshold}")
    f = np.clip(e, 0.0, threshold) / threshold
    return np.rint(_GREEN + f[:, None] * (_RED - _GREEN)).astype(np.uint8)


def keypoint_error_map(
    image: Any,
    kpts: Any,
    kpts_nocs_pred: Any,
    R: Any,
    t: Any,
    size: Any,
    intrinsics: Any,
    *,
    category: Any = None,
    handle_visible: bool = True,
    threshold: float = 0.2,
    radius: int = 3,
) -> np.ndarray:
    """The official keypoint NOCS-error map: each keypoint as a filled circle coloured by its error.

    ``nocs_gt = R^T (p - t) / ||size||`` for each camera-frame keypoint ``p`` under the GT pose, the error
    is ``||nocs_gt - nocs_pred||`` and the colour goes linearly from green (0) to red (``>= threshold``),
    see :func:`keypoint_error_colors`. With ``category`` given, the GT rotation is first canonicalised
    for symmetric objects (:func:`agpose.geometry.canonical_rotation`), as the official script does.

    Args:
        image: ``(H, W, 3)`` uint8 RGB frame.
        kpts: ``(k, 3)`` predicted keypoints in the camera frame (metres).
        kpts_nocs_pred: ``(k, 3)`` their predicted NOCS coordinates.
        R, t, size: GT rotation ``(3, 3)``, translation ``(3,)`` and metric extents ``(3,)``.
        intrinsics: ``(fx, fy, cx, cy)`` or ``(3, 3)``.
        category: 0-based category id of the GT, or None for no canonicalisation.
        handle_visible: for mugs, whether the handle is visible.
        threshold: error of full red (official 0.2).
        radius: circle radius (official 3).

    Returns:
        ``(H, W, 3)`` uint8, a new array.
    """
    img = _image(image)
    p = _float_array(kpts, "kpts", (None, 3))
    q = _float_array(kpts_nocs_pred, "kpts_nocs_pred", (p.shape[0], 3))
    Rn, tn, sn = _check_pose(R, t, size)
    if category is not None:
        Rn = _canonical(Rn, _category(category), handle_visible)
    scale = float(np.linalg.norm(sn))
    if not scale > 0:
        raise ValueError(f"size must have a positive norm, got {sn.tolist()}")
    nocs_gt = (p - tn) @ Rn / scale
    colors = keypoint_error_colors(np.linalg.norm(nocs_gt - q, axis=1), threshold)
    if int(radius) < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    uv = project_points(p, intrinsics)
    uv[p[:, 2] <= 0] = np.nan
    return _circles(img, uv, [tuple(int(v) for v in c) for c in colors], int(radius))  # type: ignore[misc]


# ----------------------------------------------------------------------------------------- images


def denormalize_rgb(rgb: Any) -> np.ndarray:
    """Invert :func:`agpose.data.preprocess.normalize_rgb`: ``(3, H, W)`` ImageNet-normalised -> uint8.

    ``round(255 (x * std + mean))`` clipped to ``[0, 255]``; exact on outputs of ``normalize_rgb``.

    Args:
        rgb: ``(3, H, W)`` float tensor or array.

    Returns:
        ``(H, W, 3)`` uint8.
    """
    x = _to_numpy(rgb, "rgb")
    if x.ndim != 3 or x.shape[0] != 3:
        raise ValueError(f"rgb must have shape (3, H, W), got {tuple(x.shape)}")
    x = x.astype(np.float64).transpose(1, 2, 0)
    x = (x * IMAGENET_STD.astype(np.float64) + IMAGENET_MEAN.astype(np.float64)) * 255.0
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def save_image(image: Any, path: str | Path) -> Path:
    """Write an ``(H, W, 3)`` uint8 RGB image (creating parent folders); returns the path.

    PNG, or JPEG at quality 90 for a ``.jpg`` path (a fifth of the size on noisy crops: the validation drawings).
    """
    img = _image(image)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    jpeg = path.suffix.lower() in (".jpg", ".jpeg")
    Image.fromarray(np.ascontiguousarray(img)).save(
        path, format="JPEG" if jpeg else "PNG", **({"quality": 90} if jpeg else {})
    )
    return path


def draw_validation_frame(
    image: Any, frame: dict[str, Any], outputs: dict[str, Any], intrinsics: Any, category_set: str = "nocs"
) -> dict[str, np.ndarray]:
    """The drawings logged for one validation frame.

    Args:
        image: the frame's full colour image (H,W,3) uint8.
        frame: a test item of ``agpose.data.nocs.NOCSTestDataset`` (``rgb`` (K,3,S,S) crops, ``pred_bboxes``
            (K,4) detection boxes, ``category`` (K,), ``gt_*`` arrays with 0-based ids).
        outputs: the model outputs on the K detections (``rotation``, ``translation``, ``size``, ``keypoints``).
        intrinsics: (fx, fy, cx, cy) of the frame.
        category_set: the benchmark of its category ids (``nocs``, ``housecat6d``).

    Returns ``{"boxes": full image with GT (green) and predicted (red) boxes, "keypoints": the crops of the
    detections side by side with their predicted keypoints}``.
    """
    from agpose.data.preprocess import crop_window

    gt = []
    for rt, scale, cls, hv in zip(
        frame["gt_RTs"], frame["gt_scales"], frame["gt_class_ids"], frame["gt_handle_visibility"]
    ):
        rt = _to_numpy(rt, "gt_RTs").astype(np.float64)
        s = np.cbrt(np.linalg.det(rt[:3, :3]))
        gt.append((rt[:3, :3] / s, rt[:3, 3], _to_numpy(scale, "gt_scales") * s, int(cls), bool(hv)))
    pred = [
        (R, t, size, int(c))
        for R, t, size, c in zip(outputs["rotation"], outputs["translation"], outputs["size"], frame["category"])
    ]
    boxes = draw_frame_poses(image, gt, pred, intrinsics, category_set=category_set)
    crops = []
    size = frame["rgb"].shape[-1]
    shown = max(size, 192)  # small training crops are enlarged for display
    for rgb, bbox, kpts in zip(frame["rgb"], frame["pred_bboxes"], outputs["keypoints"]):
        window = crop_window([int(v) for v in bbox], *np.asarray(image).shape[:2])
        pixels = keypoints_to_crop_pixels(kpts, intrinsics, window, size)
        crop = np.asarray(Image.fromarray(denormalize_rgb(rgb)).resize((shown, shown), Image.Resampling.NEAREST))
        crops.append(draw_keypoints(crop, (pixels + 0.5) * (shown / size) - 0.5))
    keypoints = np.concatenate(crops, axis=1) if crops else np.zeros((shown, shown, 3), np.uint8)
    return {"boxes": boxes, "keypoints": keypoints}
