"""Depth decoding and hole filling, as the released AG-Pose readers (``utils/data_utils.py``).

Depth is ``(H, W)`` in millimetres, 0 = missing. The hole filling makes the OpenCV calls of the released
IP-Basic code (dilations, closing, median and bilateral filters), and can be limited to a window around one crop.

* :func:`decode_depth`: the two accepted depth encodings -> uint16 millimetres.
* :func:`fill_missing`: IP-Basic multi-scale hole filling (the released ``fill_missing(depth, 1000, 1)``).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["FILL_REACH", "decode_depth", "fill_missing"]

#: Depth value of "no data" in the 3-channel encoded form.
_ENCODED_NO_DEPTH = 32001


def decode_depth(arr: np.ndarray, *, rgb: bool = False) -> np.ndarray:
    """Depth PNG pixels as ``cv2.imread(path, cv2.IMREAD_UNCHANGED)`` returns them -> ``(H, W)`` uint16 millimetres.

    Accepts a single-channel 16-bit image (used as is) or a 3- or 4-channel 8-bit encoded image in OpenCV's BGR
    order (``rgb``: in RGB order), decoded as the released ``load_depth``: ``256 * ch1 + ch2`` in BGR order
    (green high byte, red low byte), 32001 meaning "no depth". Raises ``ValueError`` for anything else.
    """
    if arr.ndim == 2 and arr.dtype == np.uint16:
        return arr
    if arr.ndim == 3 and arr.shape[2] >= 3 and arr.dtype == np.uint8:
        if rgb:  # each pixel's first two bytes, red then green, read as one little-endian 16-bit number
            a = np.ascontiguousarray(arr)
            d = np.ndarray(a.shape[:2], "<u2", a, 0, a.strides[:2]).astype(np.uint16)
        else:
            d = arr[:, :, 1].astype(np.uint16) * np.uint16(256) + arr[:, :, 2]
        d *= d != _ENCODED_NO_DEPTH  # 0 where no depth (a third of a masked assignment's time)
        return d
    raise ValueError(
        f"unsupported depth image (shape {arr.shape}, dtype {arr.dtype}): expected a 16-bit single-channel "
        "PNG or a 3-channel 8-bit encoded PNG"
    )


#: Structuring elements of the released IP-Basic code: crosses for the depth bins, full squares otherwise.
_CROSS = {k: cv2.getStructuringElement(cv2.MORPH_CROSS, (k, k)) for k in (3, 5, 7)}
_FULL = {k: np.ones((k, k), np.uint8) for k in (5, 9)}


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
    """IP-Basic multi-scale depth completion, as the released ``fill_missing(depth, 1000, 1)`` (equal to it).

    Steps (depth in metres, float32): invert valid depths ``d -> max_depth - d``; dilate the near
    (0.01, 1], medium (1, 2] and far (> 2) m bins with 7x7, 5x5, 3x3 cross kernels and merge
    far-to-near; 5x5 closing; 5x5 median on valid pixels; per-column top mask; 9x9 dilation into
    empty pixels; six 5x5 masked dilations; 5x5 median and 5x5 bilateral (sigma 0.5, 2.0) on valid
    pixels; invert back. No extrapolation. Depth beyond ``max_depth`` comes out non-positive, as in
    the released code. The filters are OpenCV's (``cv2.dilate``, ``morphologyEx``, ``medianBlur``,
    ``bilateralFilter``), with its border rules.

    Cost (the 2-core development machine, shared): about 15 ms for a full 480x640 frame, a few ms for one
    200x200 crop window (``window=``); ``benchmarks/README.md`` has the figures.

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
    dilated = [cv2.dilate(s * mask, _CROSS[k]) for mask, k in bins]
    out = s.copy()
    for dil in dilated:
        m = dil > 0.01
        out[m] = dil[m]
    return out


def _close_and_median(s: np.ndarray) -> np.ndarray:
    """5x5 closing, then a 5x5 median on the valid pixels; ``(H, W)`` float32."""
    closed = cv2.morphologyEx(s, cv2.MORPH_CLOSE, _FULL[5])
    out = closed.copy()
    m = closed > 0.01
    out[m] = cv2.medianBlur(closed, 5)[m]
    return out


def _fill_empty(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fill the empty pixels below each column's first valid one: a 9x9 dilation, then six 5x5 ones.

    Returns the filled ``(H, W)`` float32 and the top mask ``(H, W)`` bool of the result of the 9x9 step.
    """
    top = _top_mask(s > 0.01)
    empty = (s <= 0.01) & top
    out = s.copy()
    out[empty] = cv2.dilate(s, _FULL[9])[empty]
    top = _top_mask(out > 0.01)
    for _ in range(6):
        empty = (out < 0.01) & top
        if not empty.any():  # nothing left to fill: the remaining rounds would change nothing
            break
        out[empty] = cv2.dilate(out, _FULL[5])[empty]
    return out, top


def _smooth_valid(s: np.ndarray, top: np.ndarray) -> None:
    """5x5 median, then 5x5 bilateral (sigma colour 0.5, space 2.0), on the valid pixels under the top mask,
    in place; ``(H, W)`` float32."""
    valid = (s > 0.01) & top
    s[valid] = cv2.medianBlur(s, 5)[valid]
    s[valid] = cv2.bilateralFilter(s, 5, 0.5, 2.0)[valid]
