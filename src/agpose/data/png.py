"""PNG decoding: ``cv2.imread``'s arrays, faster where libspng can give the same ones.

The readers and ``prepare --build`` decode three or four PNGs a frame, and that decoding is most of a CAMERA
frame's cost (``benchmarks/prepare.py``). libspng (``pyspng``) decodes the plain PNGs of the NOCS, HouseCat6D
and BOP files, 8-bit grey, RGB or RGBA and 16-bit grey, not interlaced, with no ``tRNS`` or ``PLTE`` chunk,
20-45% faster than OpenCV's libpng; :func:`imread` takes that path for exactly those and rearranges the result
to what ``cv2.imread(path, flags)`` returns (BGR order, no alpha channel for a 16-bit grey, the alpha dropped
under ``IMREAD_COLOR``). Every other PNG, every file that libspng refuses, and every other image format goes to
``cv2.imread`` itself, as it does when ``pyspng`` is not installed. ``tests/test_png.py`` holds the two equal on
every kind of PNG the path takes and on the ones it leaves to OpenCV.
"""

from __future__ import annotations

import os
import struct

import cv2
import numpy as np

try:  # an optional speed-up: without it every file goes to OpenCV
    import pyspng
except ImportError:  # pragma: no cover - the dependency is declared; a platform without a wheel lacks it
    pyspng = None

__all__ = ["imread", "spng_layout"]

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: (bit depth, colour type) that libspng decodes here: grey 8, grey 16, RGB 8, RGBA 8
_PLAIN = {(8, 0), (16, 0), (8, 2), (8, 6)}


def spng_layout(data: bytes) -> tuple[int, int] | None:
    """``(bit depth, colour type)`` of a PNG that the libspng path decodes (non-interlaced, of :data:`_PLAIN`, no
    ``tRNS`` or ``PLTE`` chunk before its image data), else None (another format, or a PNG left to OpenCV)."""
    if len(data) < 33 or not data.startswith(_SIGNATURE) or data[12:16] != b"IHDR":
        return None
    depth, colour, interlace = data[24], data[25], data[28]
    if (depth, colour) not in _PLAIN or interlace != 0:
        return None
    pos = 8
    while pos + 8 <= len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        if kind in (b"tRNS", b"PLTE"):
            return None
        if kind == b"IDAT":
            return depth, colour
        pos += 12 + length
    return None


def _spng(data: bytes, layout: tuple[int, int], flags: int) -> np.ndarray | None:
    """libspng's decoding as ``cv2.imread(.., flags)`` returns it, for ``IMREAD_UNCHANGED`` and ``IMREAD_COLOR``;
    None where this path does not give OpenCV's array (the caller then asks OpenCV)."""
    depth, colour = layout
    if flags == cv2.IMREAD_COLOR and colour not in (2, 6):
        return None  # grey to BGR, 16 to 8 bits: OpenCV's conversions
    if flags not in (cv2.IMREAD_UNCHANGED, cv2.IMREAD_COLOR):
        return None
    try:
        img = pyspng.load(data)
    except RuntimeError:  # truncated or corrupt: OpenCV decides what it gives
        return None
    if colour == 0:
        return cv2.extractChannel(img, 0) if depth == 16 else img  # 16-bit grey comes as grey + alpha
    if colour == 2:
        return cv2.cvtColor(img, cv2.COLOR_RGB2BGR)  # (a numpy channel flip copies ten times slower)
    return cv2.cvtColor(img, cv2.COLOR_RGBA2BGR if flags == cv2.IMREAD_COLOR else cv2.COLOR_RGBA2BGRA)


def imread(path: str | os.PathLike, flags: int = cv2.IMREAD_COLOR) -> np.ndarray | None:
    """``cv2.imread(path, flags)``'s array (None for a missing or undecodable file), by libspng for the plain PNGs
    of the module doc under ``IMREAD_UNCHANGED`` or ``IMREAD_COLOR``."""
    if pyspng is not None and str(path).lower().endswith(".png"):
        try:
            with open(path, "rb") as f:
                data = f.read()
        except OSError:
            return None
        if not data:  # cv2.imread's answer to an empty file (imdecode would raise)
            return None
        layout = spng_layout(data)
        fast = _spng(data, layout, flags) if layout is not None else None
        return fast if fast is not None else cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    img: np.ndarray | None = cv2.imread(str(path), flags)
    return img
