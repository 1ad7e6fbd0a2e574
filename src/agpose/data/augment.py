"""Training-time augmentation, as the released AG-Pose training reader (``provider/nocs_dataset.py``).

All functions are pure; randomness comes in as a ``numpy.random.Generator``. Images are ``(H, W, 3)`` uint8
RGB, points ``(N, 3)`` metres.

* :func:`color_jitter`: torchvision ``ColorJitter(0.4, 0.4, 0.4, 0.3)`` with PIL ops.
* :func:`official_image_noise`: the released ``rgb_add_noise`` (HSV gains, sharpen, blurs, pixel noise), with
  its OpenCV calls; optionally scaled to the crop (:func:`noise_scale`, not released).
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

__all__ = ["color_jitter", "noise_scale", "official_image_noise", "point_noise"]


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


def noise_scale(image_noise: bool | int, image_size: int) -> float | None:
    """The scale of :func:`official_image_noise` for an ``image_noise`` setting: None when it is off
    (``False``), 1 for the released noise (``True``: its lengths and sigmas in pixels of whatever crop), and
    ``image_size / C`` for an integer ``C``: the noise the released code sizes for its 224-pixel crops, sized
    for ``C``-pixel crops and scaled to this one (``image_noise=224`` at a 32-pixel crop: x 1/7)."""
    if isinstance(image_noise, bool):
        return 1.0 if image_noise else None
    if not isinstance(image_noise, int) or image_noise < 1:
        raise ValueError(
            f"image_noise must be true, false or the crop side (pixels) the noise is sized for, e.g. 224; "
            f"got {image_noise!r}"
        )
    return image_size / image_noise


def official_image_noise(img: np.ndarray, rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    """The released ``rgb_add_noise`` on ``(H, W, 3)`` uint8, with a NumPy generator.

    Always (after one draw the released code compares with 0): HSV saturation x U(1.25, 1.45) and value x
    U(1.15, 1.35), truncated and clipped at 255, through ``cv2.cvtColor`` with ``COLOR_BGR2HSV`` / ``HSV2BGR`` on
    the RGB crop, as released (hue is kept either way; the 8-bit HSV round trip's quantisation is the released
    one). Each with p = 0.2: sharpen (3x3, centre U(9, 12), normalised, ``cv2.filter2D``), linear motion blur
    (angle U(0, 360) deg, length 1..15), Gaussian blur (``cv2.GaussianBlur`` 3x3 with p 0.8 else 5x5, sigma
    U(0, 1)). Always Gaussian pixel noise with sigma ``randint(15)`` (p 0.8) or ``randint(25)``, truncated to
    uint8; p = 0.2 extra N(0, 7) noise.

    ``scale`` (not released; 1: the released noise, bit for bit): the motion-blur length (rounded; none below
    1 pixel), the Gaussian blur's sigma and the pixel noises' sigmas are multiplied by it, and the sharpened
    image is blended in with weight ``min(scale, 1)`` (3x3 is the smallest kernel there is). With ``scale = S /
    224`` an ``S``-pixel crop sees what a released 224-pixel one does: at 32 pixels a 15-pixel blur is 2 pixels,
    not half the crop, and the pixel noise is that of the 7 x 7 pixels one pixel stands for (their mean). The
    draws from ``rng`` are the same for every scale.
    """
    rng.random()  # the released `if rng.rand() > 0:` around the HSV gains
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV).astype(np.uint16)
    hsv[:, :, 1] = hsv[:, :, 1] * rng.uniform(1.25, 1.45)  # the uint16 store truncates, as released
    hsv[:, :, 2] = hsv[:, :, 2] * rng.uniform(1.15, 1.35)
    out = cv2.cvtColor(np.minimum(hsv, 255).astype(np.uint8), cv2.COLOR_HSV2BGR)

    if rng.random() > 0.8:  # sharpen
        kernel = -np.ones((3, 3))
        kernel[1, 1] = rng.random() * 3 + 9
        sharp = cv2.filter2D(out, -1, kernel / kernel.sum())
        out = sharp if scale >= 1 else cv2.addWeighted(sharp, scale, out, 1.0 - scale, 0.0)
    if rng.random() > 0.8:  # motion blur
        angle, length = int(rng.random() * 360), int(rng.random() * 15) + 1
        if scale != 1:
            length = round(length * scale)
        kern = _motion_blur_kernel(angle, length) if length >= 1 else None
        if kern is not None:
            out = cv2.filter2D(out, -1, kern)
    if rng.random() > 0.8:  # Gaussian blur
        k = 3 if rng.random() > 0.2 else 5
        sigma = rng.random() * scale
        if scale == 1 or sigma > 0:  # sigma 0 would mean "from the kernel size" to OpenCV
            out = cv2.GaussianBlur(out, (k, k), sigma)

    pixel_sigma = rng.integers(15) if rng.random() > 0.2 else rng.integers(25)
    out = np.clip(out + rng.standard_normal(out.shape) * pixel_sigma * scale, 0, 255).astype(np.uint8)
    if rng.random() > 0.8:
        out = np.clip(out + rng.normal(0.0, 7.0 * scale, out.shape), 0, 255).astype(np.uint8)
    return out


def point_noise(pts: np.ndarray, rng: np.random.Generator, sigma: float = 0.001, clip: float = 0.005) -> np.ndarray:
    """Add ``clip(sigma * N(0, 1), -clip, clip)`` per coordinate (metres), the released training noise."""
    noise = np.clip(sigma * rng.standard_normal(pts.shape), -clip, clip)
    return (pts + noise).astype(np.float32)
