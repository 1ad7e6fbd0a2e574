"""Per-instance preprocessing shared by every NOCS reader: one implementation, array in, array out.

Semantics follow the official AG-Pose preprocessing (``provider/nocs_dataset.py``, ``utils/data_utils.py``),
written for speed: only the chosen pixels are back-projected (no full-frame coordinate grids), the crop is
resized once, and the hole filling runs on separable or shifted-array filters.

Conventions: images are ``(H, W[, C])`` NumPy arrays, rows first; depth is in millimetres until
:func:`backproject` turns it into metres; boxes are ``[y1, x1, y2, x2]`` with exclusive maxima;
crop windows are ``(rmin, rmax, cmin, cmax)`` with exclusive maxima.

Functions (all pure; randomness comes in as a ``numpy.random.Generator``):

* :func:`decode_depth`: the two accepted depth encodings -> uint16 millimetres.
* :func:`fill_missing`: IP-Basic multi-scale hole filling (the official ``fill_missing(depth, 1000, 1)``).
* :func:`crop_window`: the official ``get_bbox`` square window rule.
* :func:`select_pixels`, :func:`sample_choose`, :func:`remap_choose`, :func:`backproject`.
* :func:`resize_bilinear`: OpenCV ``INTER_LINEAR`` semantics (no antialiasing).
* :func:`color_jitter`, :func:`official_image_noise`, :func:`normalize_rgb`: the training colour path.
* :func:`point_noise`, :func:`outlier_mask`.
* :func:`prepare_detections`: every detection of a frame -> network inputs (test reader, ``agpose.predict``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageEnhance
from scipy import ndimage

from agpose.data.constants import IMAGE_HEIGHT, IMAGE_WIDTH

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "decode_depth",
    "fill_missing",
    "crop_window",
    "select_pixels",
    "sample_choose",
    "remap_choose",
    "backproject",
    "resize_bilinear",
    "color_jitter",
    "scale_saturation_value",
    "official_image_noise",
    "normalize_rgb",
    "point_noise",
    "outlier_mask",
    "prepare_detections",
]

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)

#: Depth value of "no data" in the 3-channel encoded form.
_ENCODED_NO_DEPTH = 32001


# --------------------------------------------------------------------------------------------- depth
def decode_depth(arr: np.ndarray) -> np.ndarray:
    """Depth PNG pixels -> ``(H, W)`` uint16 millimetres.

    Accepts a single-channel 16-bit image (used as is) or a 3-channel 8-bit encoded image in RGB
    order, decoded as ``256 * G + R`` with 32001 meaning "no depth" (the official OpenCV-order rule
    ``ch1 * 256 + ch2``). Raises ``ValueError`` for anything else.
    """
    if arr.ndim == 2 and arr.dtype in (np.uint16, np.int32, np.uint32, np.int64):
        if arr.dtype != np.uint16:
            if arr.min(initial=0) < 0 or arr.max(initial=0) > 65535:
                raise ValueError("depth values outside the uint16 range")
            arr = arr.astype(np.uint16)
        return arr
    if arr.ndim == 3 and arr.shape[2] >= 3 and arr.dtype == np.uint8:
        d = arr[:, :, 1].astype(np.uint32) * 256 + arr[:, :, 0].astype(np.uint32)
        d[d == _ENCODED_NO_DEPTH] = 0
        return d.astype(np.uint16)
    raise ValueError(
        f"unsupported depth image (shape {arr.shape}, dtype {arr.dtype}): expected a 16-bit single-channel "
        "PNG or a 3-channel 8-bit encoded PNG"
    )


def _dilate_cross(x: np.ndarray, k: int) -> np.ndarray:
    """Grey dilation with a ``k x k`` cross (plus-shaped) kernel; outside pixels do not contribute."""
    return np.maximum(
        ndimage.maximum_filter1d(x, k, axis=0, mode="nearest"),
        ndimage.maximum_filter1d(x, k, axis=1, mode="nearest"),
    )


def _dilate_full(x: np.ndarray, k: int) -> np.ndarray:
    return ndimage.maximum_filter(x, size=k, mode="nearest")


# 5x5 median as a selection network of elementwise min/max (about 3x faster than
# scipy.ndimage.median_filter, exact). Wires are 5 * column + rank: each 5-row column is sorted once
# for the whole image (shared by neighbouring windows), then each rank is sorted across the 5 columns,
# which leaves the 5x5 window sorted along rows and columns. There 6 entries are surely below and 6 surely
# above the median, so the median of the window is the median of the 13 remaining "candidates".
_SORT5 = ((0, 1), (3, 4), (2, 4), (2, 3), (0, 3), (0, 2), (1, 4), (1, 3), (1, 2))


def _oddeven_merge_sort(n: int) -> list[tuple[int, int]]:
    """Batcher's odd-even merge sort comparators for ``n`` a power of two."""
    net, p = [], 1
    while p < n:
        k = p
        while k >= 1:
            for j in range(k % p, n - k, 2 * k):
                for i in range(min(k, n - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p):
                        net.append((i + j, i + j + k))
            k //= 2
        p *= 2
    return net


def _median25_network() -> tuple[list[tuple[int, int, bool, bool]], int]:
    net = [(5 * i + r, 5 * j + r) for r in range(5) for i, j in _SORT5]
    cand = [5 * c + r for r in range(5) for c in range(5) if (r + 1) * (c + 1) <= 13 and (5 - r) * (5 - c) <= 13]
    # sorting 16 wires with the top 3 fixed at +inf is sorting 13: drop comparators that touch them
    net += [(cand[a], cand[b]) for a, b in _oddeven_merge_sort(16) if b < 13]
    out = cand[6]
    needed, kept = {out}, []
    for i, j in reversed(net):  # keep only what feeds the output, and only the needed half
        need_min, need_max = i in needed, j in needed
        if need_min or need_max:
            kept.append((i, j, need_min, need_max))
            needed |= {i, j}
    return kept[::-1], out


_MEDIAN25, _MEDIAN25_OUT = _median25_network()


def _median5(x: np.ndarray) -> np.ndarray:
    """5x5 median with replicated borders (``cv2.medianBlur(x, 5)`` on float32), exact."""
    h, w = x.shape
    p = np.pad(x, 2, mode="edge")
    col = [p[k : k + h] for k in range(5)]
    for i, j in _SORT5:
        col[i], col[j] = np.minimum(col[i], col[j]), np.maximum(col[i], col[j])
    wires = {5 * c + r: col[r][:, c : c + w] for c in range(5) for r in range(5)}
    for i, j, need_min, need_max in _MEDIAN25:
        a, b = wires[i], wires[j]
        if need_min:
            wires[i] = np.minimum(a, b)
        if need_max:
            wires[j] = np.maximum(a, b)
    return np.ascontiguousarray(wires[_MEDIAN25_OUT])


# Offsets of OpenCV's bilateral window for d=5 (radius 2, disc |offset| <= 2): 13 taps.
_BILATERAL_OFFSETS = [(i, j) for i in range(-2, 3) for j in range(-2, 3) if i * i + j * j <= 4]


def _bilateral(x: np.ndarray, sigma_color: float = 0.5, sigma_space: float = 2.0) -> np.ndarray:
    """``cv2.bilateralFilter(x, 5, sigma_color, sigma_space)`` on a float32 image (reflect-101 border).

    Uses the exact Gaussian colour weight where OpenCV interpolates a lookup table (differences are
    far below the depth quantisation).
    """
    if float(x.max() - x.min()) < np.finfo(np.float32).eps:
        return x.copy()
    h, w = x.shape
    p = np.pad(x, 2, mode="reflect")
    cc = -0.5 / (sigma_color * sigma_color)
    cs = -0.5 / (sigma_space * sigma_space)
    num = np.zeros_like(x)
    den = np.zeros_like(x)
    for i, j in _BILATERAL_OFFSETS:
        nb = p[2 + i : 2 + i + h, 2 + j : 2 + j + w]
        d = nb - x
        wgt = np.exp(d * d * cc + (i * i + j * j) * cs, dtype=np.float32)
        num += wgt * nb
        den += wgt
    return num / den


def _top_mask(valid: np.ndarray) -> np.ndarray:
    """False above the first valid pixel of each column (all True in a column without one)."""
    top_row = np.argmax(valid, axis=0)
    return np.arange(valid.shape[0])[:, None] >= top_row[None, :]


#: Reach of the hole filling in pixels: the sum of the radii of its filters (3 + 4 + 2 + 4 + 6*2 + 2 + 2 = 29),
#: rounded up. A pixel's filled value depends only on the raw depth within this distance, and on its column
#: above (the top mask), which is what makes the windowed form exact.
FILL_REACH = 32


def fill_missing(
    depth_mm: np.ndarray, max_depth: float = 3.0, window: tuple[int, int, int, int] | None = None
) -> np.ndarray:
    """IP-Basic multi-scale depth completion, as the official ``fill_missing(depth, 1000, 1)``.

    Steps (depth in metres, float32): invert valid depths ``d -> max_depth - d``; dilate the near
    (0.01, 1], medium (1, 2] and far (> 2) m bins with 7x7, 5x5, 3x3 cross kernels and merge
    far-to-near; 5x5 closing; 5x5 median on valid pixels; per-column top mask; 9x9 dilation into
    empty pixels; six 5x5 masked dilations; 5x5 median and 5x5 bilateral (sigma 0.5, 2.0) on valid
    pixels; invert back. No extrapolation. Depth beyond ``max_depth`` comes out non-positive, as in
    the official code.

    Cost (measured on the 2-core development machine, under load): about 0.12 s for a full 480x640 frame
    and 25 ms for one 200x200 crop window (``window=``); the two 5x5 medians and the bilateral dominate.
    It is the largest single cost of a sample, hence the reader option ``fill_holes`` to turn it off.

    With ``window = (rmin, rmax, cmin, cmax)`` only the region rows ``[0, rmax + FILL_REACH)``, columns
    ``[cmin - FILL_REACH, cmax + FILL_REACH)`` is processed, which gives exactly the full-frame result inside
    the window (the top mask needs every row above it; all other steps reach at most 29 pixels) at a
    fraction of the cost; outside the window the returned values are not meaningful. The training reader
    uses this (one crop per frame); the test reader fills the whole frame once for all its detections.

    Args:
        depth_mm: ``(H, W)`` depth in millimetres (any numeric dtype), 0 = missing.
        max_depth: inversion depth in metres.
        window: optional crop window whose values must be exact.

    Returns:
        ``(H, W)`` float32 depth in millimetres.
    """
    if window is not None:
        h, w = depth_mm.shape
        rmin, rmax, cmin, cmax = window
        r1 = min(h, rmax + FILL_REACH)
        c0, c1 = max(0, cmin - FILL_REACH), min(w, cmax + FILL_REACH)
        out = np.asarray(depth_mm, dtype=np.float32).copy()
        out[:r1, c0:c1] = fill_missing(depth_mm[:r1, c0:c1], max_depth)
        return out
    d = np.asarray(depth_mm, dtype=np.float32) / np.float32(1000.0)
    near = (d > 0.01) & (d <= 1.0)
    med = (d > 1.0) & (d <= 2.0)
    far = d > 2.0
    valid = d > 0.01
    s1 = d.copy()
    s1[valid] = max_depth - s1[valid]

    dil_far = _dilate_cross(s1 * far, 3)
    dil_med = _dilate_cross(s1 * med, 5)
    dil_near = _dilate_cross(s1 * near, 7)
    s2 = s1.copy()
    for dil in (dil_far, dil_med, dil_near):
        m = dil > 0.01
        s2[m] = dil[m]

    s3 = ndimage.minimum_filter(_dilate_full(s2, 5), size=5, mode="nearest")  # 5x5 closing

    s4 = s3.copy()
    m = s3 > 0.01
    s4[m] = _median5(s3)[m]

    top = _top_mask(s4 > 0.01)
    empty = (s4 <= 0.01) & top
    s5 = s4.copy()
    s5[empty] = _dilate_full(s4, 9)[empty]

    top = _top_mask(s5 > 0.01)
    s7 = s5.copy()
    for _ in range(6):
        empty = (s7 < 0.01) & top
        if not empty.any():
            break
        s7[empty] = _dilate_full(s7, 5)[empty]

    valid = (s7 > 0.01) & top
    s7[valid] = _median5(s7)[valid]
    s7[valid] = _bilateral(s7)[valid]

    out = s7
    m = out > 0.01
    out[m] = max_depth - out[m]
    return out * np.float32(1000.0)


# ---------------------------------------------------------------------------------- crop and choose
def crop_window(
    bbox: Sequence[int], height: int = IMAGE_HEIGHT, width: int = IMAGE_WIDTH, max_size: int = 440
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


# ----------------------------------------------------------------------------------------- colour
def _linear_taps(src_size: int, dst_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    scale = src_size / dst_size
    s = (np.arange(dst_size) + 0.5) * scale - 0.5
    i0 = np.floor(s).astype(np.int64)
    f = (s - i0).astype(np.float32)
    low = i0 < 0
    i0[low], f[low] = 0, 0.0
    high = i0 >= src_size - 1
    i0[high], f[high] = src_size - 1, 0.0
    i1 = np.minimum(i0 + 1, src_size - 1)
    return i0, i1, f


def resize_bilinear(img: np.ndarray, size: int | tuple[int, int]) -> np.ndarray:
    """Bilinear resize with ``cv2.resize(..., INTER_LINEAR)`` semantics (pixel-centre mapping, edge
    clamping, no antialiasing), separable. uint8 in, uint8 out (rounded); float in, float32 out.

    Args:
        img: ``(H, W)`` or ``(H, W, C)``.
        size: ``S`` or ``(rows, cols)``.
    """
    rows, cols = (size, size) if isinstance(size, int) else size
    r0, r1, fr = _linear_taps(img.shape[0], rows)
    c0, c1, fc = _linear_taps(img.shape[1], cols)
    x = img.astype(np.float32)
    shape = (-1,) + (1,) * (x.ndim - 1)
    fr = fr.reshape(shape)
    x = x[r0] + (x[r1] - x[r0]) * fr
    shape = (1, -1) + (1,) * (x.ndim - 2)
    fc = fc.reshape(shape)
    x = x[:, c0] + (x[:, c1] - x[:, c0]) * fc
    if img.dtype == np.uint8:
        return np.clip(np.rint(x), 0, 255).astype(np.uint8)
    return x


def color_jitter(
    img: np.ndarray,
    rng: np.random.Generator,
    brightness: float = 0.4,
    contrast: float = 0.4,
    saturation: float = 0.4,
    hue: float = 0.3,
) -> np.ndarray:
    """torchvision ``ColorJitter(brightness, contrast, saturation, hue)`` on a PIL image, with PIL ops.

    Factors ``U(1 - b, 1 + b)`` (brightness, contrast, saturation) and ``U(-hue, hue)``, applied in a
    random order; hue shifts the 8-bit H channel of PIL's HSV with wrap-around. ``(H, W, 3)`` uint8 RGB.
    """
    pil = Image.fromarray(img)
    factors = (
        rng.uniform(1 - brightness, 1 + brightness),
        rng.uniform(1 - contrast, 1 + contrast),
        rng.uniform(1 - saturation, 1 + saturation),
        rng.uniform(-hue, hue),
    )
    for k in rng.permutation(4):
        f = factors[k]
        if k == 0:
            pil = ImageEnhance.Brightness(pil).enhance(f)
        elif k == 1:
            pil = ImageEnhance.Contrast(pil).enhance(f)
        elif k == 2:
            pil = ImageEnhance.Color(pil).enhance(f)
        else:
            h, s, v = pil.convert("HSV").split()
            hh = np.asarray(h, dtype=np.uint8) + np.array(f * 255).astype(np.int64).astype(np.uint8)
            pil = Image.merge("HSV", (Image.fromarray(hh.astype(np.uint8), "L"), s, v)).convert("RGB")
    return np.asarray(pil)


def _correlate_rgb(img: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """``cv2.filter2D(img, -1, kernel)`` per channel (reflect-101 border), float32 result."""
    x = img.astype(np.float32)
    k = kernel.astype(np.float32)
    return np.stack([ndimage.correlate(x[:, :, c], k, mode="mirror") for c in range(x.shape[2])], axis=2)


def _saturate_u8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def _line_kernel(angle_deg: int, length: int) -> np.ndarray | None:
    """The official linear motion-blur kernel (a rasterised segment from the centre), or None."""
    rad = math.radians(angle_deg)
    dx, dy = math.cos(rad), math.sin(rad)
    a = int(max(abs(dx), abs(dy)) * length * 2)
    if a <= 0:
        return None
    kern = np.zeros((a, a), dtype=np.float32)
    c = a // 2
    x1, y1 = int(dx * length + c), int(dy * length + c)
    steps = max(abs(x1 - c), abs(y1 - c))
    xs = np.rint(np.linspace(c, x1, steps + 1)).astype(int)
    ys = np.rint(np.linspace(c, y1, steps + 1)).astype(int)
    keep = (xs >= 0) & (xs < a) & (ys >= 0) & (ys < a)  # the line is clipped to the kernel
    kern[ys[keep], xs[keep]] = 1.0
    s = kern.sum()
    if s == 0:
        kern[c, c] = 1.0
    else:
        kern /= s
    return kern


def _gaussian_kernel1d(ksize: int, sigma: float) -> np.ndarray:
    if sigma <= 0:
        sigma = 0.3 * ((ksize - 1) * 0.5 - 1) + 0.8  # OpenCV's default for sigma <= 0
    x = np.arange(ksize, dtype=np.float64) - (ksize - 1) / 2
    k = np.exp(-(x * x) / (2 * sigma * sigma))
    return (k / k.sum()).astype(np.float32)


def scale_saturation_value(img: np.ndarray, s_gain: float, v_gain: float) -> np.ndarray:
    """Scale HSV saturation and value (each clipped to its maximum) keeping the hue; float32 result.

    With ``V = max``, ``C = max - min`` and ``S = C / V`` a channel is ``V - (V - c)``; scaling S and V keeps
    the hue when ``c' = V' - (V - c) * (V' S') / (V S)``. Same as an HSV round trip without its quantisation.
    """
    x = img.astype(np.float32)
    v = x.max(axis=2, keepdims=True)
    chroma = v - x.min(axis=2, keepdims=True)
    s = np.divide(chroma, v, out=np.zeros_like(v), where=v > 0)
    v_new = np.minimum(v * np.float32(v_gain), 255.0)
    s_new = np.minimum(s * np.float32(s_gain), 1.0)
    gain = np.divide(v_new * s_new, chroma, out=np.zeros_like(v), where=chroma > 0)
    return v_new - (v - x) * gain


def official_image_noise(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The official ``rgb_add_noise`` on ``(H, W, 3)`` uint8, with a NumPy generator.

    Always: HSV saturation x U(1.25, 1.45) and value x U(1.15, 1.35), clipped (done in RGB with the
    exact HSV algebra, so hue is untouched as in the official code). Each with p = 0.2: sharpen (3x3,
    centre U(9, 12), normalised), linear motion blur (angle U(0, 360) deg, length 1..15), Gaussian blur
    (3x3 with p 0.8 else 5x5, sigma U(0, 1)). Always Gaussian pixel noise with sigma ``randint(15)``
    (p 0.8) or ``randint(25)``, truncated to uint8; p = 0.2 extra N(0, 7) noise.
    """
    s_gain = rng.uniform(1.25, 1.45)
    out = _saturate_u8(scale_saturation_value(img, s_gain, rng.uniform(1.15, 1.35)))

    if rng.random() > 0.8:  # sharpen
        kernel = -np.ones((3, 3), dtype=np.float32)
        kernel[1, 1] = rng.random() * 3 + 9
        kernel /= kernel.sum()
        out = _saturate_u8(_correlate_rgb(out, kernel))
    if rng.random() > 0.8:  # motion blur
        kern = _line_kernel(int(rng.random() * 360), int(rng.random() * 15) + 1)
        if kern is not None:
            out = _saturate_u8(_correlate_rgb(out, kern))
    if rng.random() > 0.8:  # Gaussian blur
        k1 = _gaussian_kernel1d(3 if rng.random() > 0.2 else 5, rng.random())
        out = _saturate_u8(_correlate_rgb(out, np.outer(k1, k1)))

    sigma = rng.integers(15) if rng.random() > 0.2 else rng.integers(25)
    noisy = out + rng.standard_normal(out.shape, dtype=np.float32) * np.float32(sigma)
    out = np.clip(noisy, 0, 255).astype(np.uint8)
    if rng.random() > 0.8:
        out = np.clip(out + rng.normal(0.0, 7.0, out.shape).astype(np.float32), 0, 255).astype(np.uint8)
    return out


def normalize_rgb(img: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB -> ``(3, H, W)`` float32, scaled to [0, 1] and ImageNet-normalised."""
    x = img.astype(np.float32) * np.float32(1.0 / 255.0)
    x = (x - IMAGENET_MEAN) / IMAGENET_STD
    return np.ascontiguousarray(x.transpose(2, 0, 1))


# ----------------------------------------------------------------------------------------- points
def point_noise(pts: np.ndarray, rng: np.random.Generator, sigma: float = 0.001, clip: float = 0.005) -> np.ndarray:
    """Add ``clip(sigma * N(0, 1), -clip, clip)`` per coordinate (metres), the official training noise."""
    noise = np.clip(sigma * rng.standard_normal(pts.shape), -clip, clip)
    return (pts + noise).astype(np.float32)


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
        rgbs.append(normalize_rgb(resize_bilinear(color[rmin:rmax, cmin:cmax], image_size)))
        chooses.append(remap_choose(choose, rmax - rmin, image_size))
    return kept, pts, rgbs, chooses
