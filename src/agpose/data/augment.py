"""Training-time augmentation, as the official AG-Pose training reader (``provider/nocs_dataset.py``).

All functions are pure; randomness comes in as a ``numpy.random.Generator``. Images are ``(H, W, 3)`` uint8
RGB, points ``(N, 3)`` metres.

* :func:`color_jitter`: torchvision ``ColorJitter(0.4, 0.4, 0.4, 0.3)`` with PIL ops.
* :func:`official_image_noise`: the official ``rgb_add_noise`` (HSV gains, sharpen, blurs, pixel noise).
* :func:`scale_saturation_value`: the exact HSV saturation/value scaling it uses.
* :func:`point_noise`: the official clipped Gaussian point noise.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image, ImageEnhance
from scipy import ndimage

__all__ = ["color_jitter", "official_image_noise", "scale_saturation_value", "point_noise"]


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


def point_noise(pts: np.ndarray, rng: np.random.Generator, sigma: float = 0.001, clip: float = 0.005) -> np.ndarray:
    """Add ``clip(sigma * N(0, 1), -clip, clip)`` per coordinate (metres), the official training noise."""
    noise = np.clip(sigma * rng.standard_normal(pts.shape), -clip, clip)
    return (pts + noise).astype(np.float32)
