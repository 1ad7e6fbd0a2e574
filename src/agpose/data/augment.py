"""Training-time augmentation, as the released AG-Pose training reader (``provider/nocs_dataset.py``).

All functions are pure; randomness comes in as a ``numpy.random.Generator``. Images are ``(H, W, 3)`` uint8
RGB, points ``(N, 3)`` metres.

* :func:`color_jitter`: torchvision ``ColorJitter(0.4, 0.4, 0.4, 0.3)`` with PIL ops.
* :func:`official_image_noise`: the released ``rgb_add_noise`` (HSV gains, sharpen, blurs, pixel noise), with
  its OpenCV calls.
* :func:`point_noise`: the released clipped Gaussian point noise.

The image noise and point noise draw from the generator in the order, and with the distributions, in which the
released code draws from ``np.random`` (``rand`` -> ``random``, ``randn`` -> ``standard_normal``, ``randint`` ->
``integers``): with a generator standing in for ``np.random`` both give the same result
(``tests/test_released_readers.py``).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from PIL import Image, ImageEnhance

__all__ = ["color_jitter", "official_image_noise", "point_noise"]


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


def _motion_blur_kernel(angle_deg: int, length: int) -> np.ndarray | None:
    """The released linear motion-blur kernel: a 1-pixel ``cv2.line`` from the centre of an ``a x a`` float64
    kernel (``a = int(max(|cos|, |sin|) * length * 2)``), normalised; None when ``a <= 0`` (no blur)."""
    rad = math.radians(angle_deg)
    dx, dy = math.cos(rad), math.sin(rad)
    a = int(max(abs(dx), abs(dy)) * length * 2)
    if a <= 0:
        return None
    kern = np.zeros((a, a), dtype=np.float64)
    c = a // 2
    cv2.line(kern, (c, c), (int(dx * length + c), int(dy * length + c)), 1.0)
    total = kern.sum()
    if total == 0:
        kern[c, c] = 1.0
    else:
        kern /= total
    return kern


def official_image_noise(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The released ``rgb_add_noise`` on ``(H, W, 3)`` uint8, with a NumPy generator.

    Always (after one draw the released code compares with 0): HSV saturation x U(1.25, 1.45) and value x
    U(1.15, 1.35), truncated and clipped at 255, through ``cv2.cvtColor`` with ``COLOR_BGR2HSV`` / ``HSV2BGR`` on
    the RGB crop, as released (hue is kept either way; the 8-bit HSV round trip's quantisation is the released
    one). Each with p = 0.2: sharpen (3x3, centre U(9, 12), normalised, ``cv2.filter2D``), linear motion blur
    (angle U(0, 360) deg, length 1..15), Gaussian blur (``cv2.GaussianBlur`` 3x3 with p 0.8 else 5x5, sigma
    U(0, 1)). Always Gaussian pixel noise with sigma ``randint(15)`` (p 0.8) or ``randint(25)``, truncated to
    uint8; p = 0.2 extra N(0, 7) noise.
    """
    rng.random()  # the released `if rng.rand() > 0:` around the HSV gains
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV).astype(np.uint16)
    hsv[:, :, 1] = hsv[:, :, 1] * rng.uniform(1.25, 1.45)  # the uint16 store truncates, as released
    hsv[:, :, 2] = hsv[:, :, 2] * rng.uniform(1.15, 1.35)
    out = cv2.cvtColor(np.minimum(hsv, 255).astype(np.uint8), cv2.COLOR_HSV2BGR)

    if rng.random() > 0.8:  # sharpen
        kernel = -np.ones((3, 3))
        kernel[1, 1] = rng.random() * 3 + 9
        out = cv2.filter2D(out, -1, kernel / kernel.sum())
    if rng.random() > 0.8:  # motion blur
        kern = _motion_blur_kernel(int(rng.random() * 360), int(rng.random() * 15) + 1)
        if kern is not None:
            out = cv2.filter2D(out, -1, kern)
    if rng.random() > 0.8:  # Gaussian blur
        k = 3 if rng.random() > 0.2 else 5
        out = cv2.GaussianBlur(out, (k, k), rng.random())

    sigma = rng.integers(15) if rng.random() > 0.2 else rng.integers(25)
    out = np.clip(out + rng.standard_normal(out.shape) * sigma, 0, 255).astype(np.uint8)
    if rng.random() > 0.8:
        out = np.clip(out + rng.normal(0.0, 7.0, out.shape), 0, 255).astype(np.uint8)
    return out


def point_noise(pts: np.ndarray, rng: np.random.Generator, sigma: float = 0.001, clip: float = 0.005) -> np.ndarray:
    """Add ``clip(sigma * N(0, 1), -clip, clip)`` per coordinate (metres), the released training noise."""
    noise = np.clip(sigma * rng.standard_normal(pts.shape), -clip, clip)
    return (pts + noise).astype(np.float32)
