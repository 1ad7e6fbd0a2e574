"""PNG decoding: ``cv2.imread``'s arrays, faster where libspng can give the same ones.

The readers and ``prepare --build`` decode three or four PNGs a frame, and that decoding is most of a CAMERA
frame's cost (``benchmarks/prepare.py``). libspng (``pyspng``) decodes the plain 8-bit PNGs of the NOCS,
HouseCat6D and BOP files, grey, RGB or RGBA, not interlaced, with no ``tRNS`` or ``PLTE`` chunk, 15-40% faster
than OpenCV's libpng (measured on the project's machine; a 16-bit grey depth map is faster through OpenCV, which
keeps it); :func:`imread` takes that path for exactly those and rearranges the result to what
``cv2.imread(path, flags)`` returns (BGR order, the alpha dropped under ``IMREAD_COLOR``). Every other PNG,
every file that libspng refuses, and every other image format goes to ``cv2.imread`` itself, as it does when
``pyspng`` is not installed. ``tests/test_png.py`` holds the two equal on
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

__all__ = ["imread", "reuse_freed_buffers", "spng_layout"]

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: (bit depth, colour type) that libspng decodes here: grey, RGB, RGBA, 8 bits each
_PLAIN = {(8, 0), (8, 2), (8, 6)}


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


def _spng(data: bytes, layout: tuple[int, int], flags: int, rgb: bool) -> np.ndarray | None:
    """libspng's decoding as ``cv2.imread(.., flags)`` returns it (``rgb``: in RGB(A) order), for
    ``IMREAD_UNCHANGED`` and ``IMREAD_COLOR``; None where this path does not give OpenCV's array (the caller
    then asks OpenCV)."""
    colour = layout[1]
    if flags == cv2.IMREAD_COLOR and colour not in (2, 6):
        return None  # grey to BGR: OpenCV's conversion
    if flags not in (cv2.IMREAD_UNCHANGED, cv2.IMREAD_COLOR):
        return None
    try:
        img = pyspng.load(data)
    except RuntimeError:  # truncated or corrupt: OpenCV decides what it gives
        return None
    if colour == 0 or (rgb and (colour == 2 or flags == cv2.IMREAD_UNCHANGED)):
        return img  # libspng's own order is RGB(A)
    if colour == 2:
        return cv2.cvtColor(img, cv2.COLOR_RGB2BGR)  # (a numpy channel flip copies several times slower)
    if rgb:
        return cv2.cvtColor(img, cv2.COLOR_RGBA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_RGBA2BGR if flags == cv2.IMREAD_COLOR else cv2.COLOR_RGBA2BGRA)


def _to_rgb(img: np.ndarray | None) -> np.ndarray | None:
    """OpenCV's BGR(A) array in RGB(A) order (grey as it is)."""
    if img is None or img.ndim == 2:
        return img
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB if img.shape[2] == 3 else cv2.COLOR_BGRA2RGBA)


#: glibc's ``mallopt`` parameters: the size over which a block is mmapped, and the free memory kept unreturned
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def reuse_freed_buffers(size: int = 256 << 20) -> bool:
    """Keep freed blocks of up to ``size`` bytes in this process for reuse (glibc ``mallopt``); True if set.

    glibc gives each freed block over 128 KiB back to the system and maps fresh pages for the next one, so every
    decoded frame (a 921,600-byte coord map, and its copies) pays a page fault per 4 KiB: on the project's
    virtual machine that doubled the cost of decoding a PNG and converting its channels. A process that decodes
    frame after frame (``prepare --build``'s workers, the training loaders' workers) calls this once; freed
    memory then stays with the process (up to ``4 * size`` at the top of its heap) rather than going back to the
    system. A no-op (False) where the C library is not glibc.
    """
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, size)) and bool(mallopt(_M_TRIM_THRESHOLD, 4 * size))


def imread(path: str | os.PathLike, flags: int = cv2.IMREAD_COLOR, *, rgb: bool = False) -> np.ndarray | None:
    """``cv2.imread(path, flags)``'s array (None for a missing or undecodable file), by libspng for the plain PNGs
    of the module doc under ``IMREAD_UNCHANGED`` or ``IMREAD_COLOR``. ``rgb``: the colour channels in RGB(A)
    order instead of OpenCV's BGR(A) (libspng's own order: no conversion for the plain PNGs)."""
    if pyspng is not None and str(path).lower().endswith(".png"):
        try:
            with open(path, "rb") as f:
                data = f.read()
        except OSError:
            return None
        if not data:  # cv2.imread's answer to an empty file (imdecode would raise)
            return None
        layout = spng_layout(data)
        fast = _spng(data, layout, flags, rgb) if layout is not None else None
        if fast is not None:
            return fast
        img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    else:
        img = cv2.imread(str(path), flags)
    return _to_rgb(img) if rgb else img
