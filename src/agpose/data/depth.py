"""Depth decoding and hole filling, as the official AG-Pose readers (``utils/data_utils.py``).

Depth is ``(H, W)`` in millimetres, 0 = missing. The hole filling runs on separable or shifted-array filters
(exact equivalents of the OpenCV calls of IP-Basic), and can be limited to a window around one crop.

* :func:`decode_depth`: the two accepted depth encodings -> uint16 millimetres.
* :func:`fill_missing`: IP-Basic multi-scale hole filling (the official ``fill_missing(depth, 1000, 1)``).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = ["FILL_REACH", "decode_depth", "fill_missing"]

#: Depth value of "no data" in the 3-channel encoded form.
_ENCODED_NO_DEPTH = 32001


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
    s = _dilate_bins(d, _invert(d, max_depth))
    s = _close_and_median(s)
    s, top = _fill_empty(s)
    _smooth_valid(s, top)
    return _invert(s, max_depth) * np.float32(1000.0)


def _invert(d: np.ndarray, max_depth: float) -> np.ndarray:
    """``max_depth - d`` on the pixels above 0.01 of ``(H, W)`` float32 metres (a new array); the others kept."""
    s = d.copy()
    valid = d > 0.01
    s[valid] = max_depth - s[valid]
    return s


def _dilate_bins(d: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Dilate the inverted depth ``s`` of the far (> 2), medium (1, 2] and near (0.01, 1] m bins of ``d`` with
    3x3, 5x5, 7x7 crosses, merged far-to-near over ``s``; ``(H, W)`` float32 each."""
    bins = ((d > 2.0, 3), ((d > 1.0) & (d <= 2.0), 5), ((d > 0.01) & (d <= 1.0), 7))
    dilated = [_dilate_cross(s * mask, k) for mask, k in bins]
    out = s.copy()
    for dil in dilated:
        m = dil > 0.01
        out[m] = dil[m]
    return out


def _close_and_median(s: np.ndarray) -> np.ndarray:
    """5x5 closing, then a 5x5 median on the valid pixels; ``(H, W)`` float32."""
    closed = ndimage.minimum_filter(_dilate_full(s, 5), size=5, mode="nearest")
    out = closed.copy()
    m = closed > 0.01
    out[m] = _median5(closed)[m]
    return out


def _fill_empty(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fill the empty pixels below each column's first valid one: a 9x9 dilation, then up to six 5x5 ones.

    Returns the filled ``(H, W)`` float32 and the top mask ``(H, W)`` bool of the result of the 9x9 step.
    """
    top = _top_mask(s > 0.01)
    empty = (s <= 0.01) & top
    out = s.copy()
    out[empty] = _dilate_full(s, 9)[empty]
    top = _top_mask(out > 0.01)
    for _ in range(6):
        empty = (out < 0.01) & top
        if not empty.any():
            break
        out[empty] = _dilate_full(out, 5)[empty]
    return out, top


def _smooth_valid(s: np.ndarray, top: np.ndarray) -> None:
    """5x5 median, then 5x5 bilateral, on the valid pixels under the top mask, in place; ``(H, W)``."""
    valid = (s > 0.01) & top
    s[valid] = _median5(s)[valid]
    s[valid] = _bilateral(s)[valid]
