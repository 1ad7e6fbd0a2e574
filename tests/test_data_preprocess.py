"""agpose.data.preprocess, .depth and .augment: hand cases against the official formulas and brute-force references.

Their outputs against the released readers' on the same frames: ``tests/test_released_readers.py``."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from agpose.data import augment
from agpose.data import depth as dp
from agpose.data import preprocess as pp


# ------------------------------------------------------------------------------------- crop window
def official_window(y1, x1, y2, x2):
    """The rule of the reference sheet, written out step by step."""
    w = (max(y2 - y1, x2 - x1) // 40 + 1) * 40
    w = min(w, 440)
    cr, cc = (y1 + y2) // 2, (x1 + x2) // 2
    rmin, rmax, cmin, cmax = cr - int(w / 2), cr + int(w / 2), cc - int(w / 2), cc + int(w / 2)
    if rmin < 0:
        rmax += -rmin
        rmin = 0
    if cmin < 0:
        cmax += -cmin
        cmin = 0
    if rmax > 480:
        rmin -= rmax - 480
        rmax = 480
    if cmax > 640:
        cmin -= cmax - 640
        cmax = 640
    return rmin, rmax, cmin, cmax


@pytest.mark.parametrize(
    "bbox, expected",
    [
        ((100, 200, 180, 260), (80, 200, 170, 290)),  # 80 tall -> 120 window, centred
        ((0, 0, 30, 50), (0, 80, 0, 80)),  # shifted in at the top-left
        ((450, 600, 480, 640), (400, 480, 560, 640)),  # shifted in at the bottom-right
        ((0, 0, 479, 639), (19, 459, 99, 539)),  # capped at 440
        ((10, 10, 50, 50), (0, 80, 0, 80)),  # exactly 40 -> 80 (the +1 step), shifted in
    ],
)
def test_crop_window_hand_cases(bbox, expected):
    assert pp.crop_window(bbox) == expected
    assert official_window(*bbox) == expected


def test_crop_window_matches_official_rule_on_random_boxes():
    rng = np.random.default_rng(0)
    for _ in range(500):
        y1, y2 = np.sort(rng.integers(0, 481, 2))
        x1, x2 = np.sort(rng.integers(0, 641, 2))
        win = pp.crop_window((y1, x1, y2, x2))
        assert win == official_window(int(y1), int(x1), int(y2), int(x2))
        rmin, rmax, cmin, cmax = win
        assert rmax - rmin == cmax - cmin and 0 <= rmin and rmax <= 480 and 0 <= cmin and cmax <= 640


# ------------------------------------------------------------------------------------ choose remap
def test_remap_choose_hand_cases():
    # crop 120 -> 224: ratio 224/120
    cases = {0: 0, 119: 222, 120: 224, 120 * 119 + 119: 222 * 224 + 222, 120 * 60 + 30: 112 * 224 + 56}
    out = pp.remap_choose(np.array(list(cases)), 120, 224)
    assert out.tolist() == list(cases.values())
    # crop 440 -> 192 (downscale): row 439 col 1 -> floor(439 * 192/440) * 192 + floor(192/440) = 191 * 192
    assert pp.remap_choose(np.array([439 * 440 + 1]), 440, 192).tolist() == [191 * 192]


def test_remap_choose_matches_official_formula():
    rng = np.random.default_rng(1)
    for crop, s in [(80, 224), (200, 192), (440, 224), (224, 224)]:
        choose = rng.integers(0, crop * crop, 1000)
        ratio = s / crop
        ref = (np.floor((choose // crop) * ratio) * s + np.floor((choose % crop) * ratio)).astype(np.int64)
        out = pp.remap_choose(choose, crop, s)
        assert np.array_equal(out, ref) and out.min() >= 0 and out.max() < s * s


# ------------------------------------------------------------------------- select, sample, project
def test_backproject_equals_full_grid_formula():
    rng = np.random.default_rng(2)
    depth = rng.uniform(300, 2500, (480, 640)).astype(np.float32)
    fx, fy, cx, cy = 591.0125, 590.16775, 322.525, 244.11084
    xmap, ymap = np.meshgrid(np.arange(640), np.arange(480))  # full-frame grids, as the official code
    z = depth / 1000.0
    grid = np.stack([(xmap - cx) * z / fx, (ymap - cy) * z / fy, z], axis=2).astype(np.float32)
    for window in [(40, 200, 100, 260), (0, 440, 200, 640), (400, 480, 0, 80)]:
        rmin, rmax, cmin, cmax = window
        choose = rng.integers(0, (rmax - rmin) * (cmax - cmin), 1024)
        ref = grid[rmin:rmax, cmin:cmax].reshape(-1, 3)[choose]
        out = pp.backproject(depth, choose, window, (fx, fy, cx, cy))
        assert out.dtype == np.float32 and out.shape == (1024, 3)
        np.testing.assert_allclose(out, ref, rtol=1e-6, atol=1e-6)


def test_select_pixels_and_sample_choose():
    mask = np.zeros((480, 640), bool)
    mask[100:110, 200:205] = True
    depth = np.ones((480, 640), np.float32)
    depth[100, 200] = 0  # no depth: excluded
    window = (80, 200, 150, 270)
    cand = pp.select_pixels(mask, depth, window)
    assert len(cand) == 49
    rows, cols = np.divmod(cand, 120)
    assert mask[rows + 80, cols + 150].all()
    rng = np.random.default_rng(0)
    few = pp.sample_choose(cand, 1024, rng)  # <= N candidates: with replacement
    assert len(few) == 1024 and set(few.tolist()) <= set(cand.tolist())
    many = np.arange(5000)
    drawn = pp.sample_choose(many, 1024, rng)  # > N: without replacement
    assert len(np.unique(drawn)) == 1024
    with pytest.raises(ValueError):
        pp.sample_choose(np.zeros(0, np.int64), 8, rng)


# ----------------------------------------------------------------------------------------- depth
def test_decode_depth_both_encodings():
    d16 = np.array([[0, 1234], [65535, 32001]], np.uint16)
    assert np.array_equal(dp.decode_depth(d16), d16)
    enc = np.zeros((2, 2, 3), np.uint8)
    enc[0, 1] = (0, 1234 // 256, 1234 % 256)  # OpenCV's BGR order: R low byte, G high byte
    enc[1, 0] = (0, 32001 // 256, 32001 % 256)  # "no depth"
    out = dp.decode_depth(enc)
    assert out.dtype == np.uint16 and out.tolist() == [[0, 1234], [0, 0]]
    rgb = enc[:, :, ::-1]  # the same pixels in RGB order, as a strided view, and with an alpha channel
    for pixels in (rgb, np.ascontiguousarray(rgb), np.dstack([rgb, np.full((2, 2), 9, np.uint8)])):
        out = dp.decode_depth(pixels, rgb=True)
        assert out.dtype == np.uint16 and out.tolist() == [[0, 1234], [0, 0]]
    with pytest.raises(ValueError):
        dp.decode_depth(np.zeros((2, 2), np.uint8))


def _scene_depth(rng):
    yy, xx = np.mgrid[0:480, 0:640]
    d = (700 + 0.4 * xx + 0.3 * yy + 250 * (xx > 320)).astype(np.float64)
    d[rng.random((480, 640)) < 0.25] = 0  # random holes
    d[200:206, 300:310] = 0  # a small hole
    d[:40] = 0  # nothing at the top (top mask)
    return d.astype(np.uint16)


def test_fill_missing_fills_holes_and_keeps_surface():
    rng = np.random.default_rng(4)
    raw = _scene_depth(rng)
    out = dp.fill_missing(raw)
    assert out.dtype == np.float32 and out.shape == raw.shape
    assert (out[200:206, 300:310] > 0).all()  # small hole filled
    assert (out[:30] == 0).all()  # well above the first valid row: left empty (no extrapolation)
    smooth = (slice(100, 180), slice(60, 300))
    np.testing.assert_allclose(
        out[smooth], (700 + 0.4 * np.arange(640) + 0.3 * np.arange(480)[:, None])[smooth], atol=3.0
    )
    far = np.full((64, 64), 3500, np.uint16)  # beyond the 3 m inversion depth: lost, as officially
    assert (dp.fill_missing(far) <= 0).all()


def test_fill_missing_window_is_exact():
    raw = _scene_depth(np.random.default_rng(5))
    full = dp.fill_missing(raw)
    for window in [(0, 440, 0, 440), (40, 480, 200, 640), (120, 240, 300, 420), (200, 240, 0, 40)]:
        rmin, rmax, cmin, cmax = window
        part = dp.fill_missing(raw, window=window)
        assert np.array_equal(part[rmin:rmax, cmin:cmax], full[rmin:rmax, cmin:cmax])


# ---------------------------------------------------------------------------------------- colour
def test_colour_augmentations_are_seeded():
    img = np.random.default_rng(7).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    a = augment.official_image_noise(augment.color_jitter(img, np.random.default_rng(1)), np.random.default_rng(2))
    b = augment.official_image_noise(augment.color_jitter(img, np.random.default_rng(1)), np.random.default_rng(2))
    c = augment.official_image_noise(augment.color_jitter(img, np.random.default_rng(3)), np.random.default_rng(4))
    assert a.dtype == np.uint8 and a.shape == img.shape
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # all optional branches (sharpen, motion blur, Gaussian blur, extra noise) run without error
    for seed in range(30):
        augment.official_image_noise(img, np.random.default_rng(seed))
    x = pp.normalize_rgb(img)
    assert x.shape == (3, 64, 64) and x.dtype == np.float32
    np.testing.assert_allclose(x[:, 0, 0], (img[0, 0] / 255.0 - pp.IMAGENET_MEAN) / pp.IMAGENET_STD, rtol=1e-5)


def test_image_noise_scaled_to_the_crop():
    """``image_noise=C``: the released noise sized for C-pixel crops. At a 32-pixel crop with C = 224 (scale
    1/7) the pixel noise is 1/7 as strong and the blurs leave more of the crop, from the same draws."""
    assert augment.noise_scale(True, 32) == 1.0 and augment.noise_scale(False, 32) is None
    assert augment.noise_scale(224, 32) == pytest.approx(1 / 7) and augment.noise_scale(224, 224) == 1.0
    for bad in (0, -224, 22.4, "224"):
        with pytest.raises(ValueError, match="image_noise must be true, false or the crop side"):
            augment.noise_scale(bad, 32)  # type: ignore[arg-type]
    # the pixel noise alone, on a flat grey crop (the gains keep it flat, the blurs and the sharpen leave it)
    grey = np.full((32, 32, 3), 128, np.uint8)
    spread = {s: np.mean([augment.official_image_noise(grey, np.random.default_rng(i), s).std() for i in range(40)])
              for s in (1.0, 1 / 7)}  # fmt: skip
    assert 0.08 < spread[1 / 7] / spread[1.0] < 0.25, spread
    # the blurs: on a texture of 4-pixel squares, what is left of it under a 5 x 5 mean (the pixel noise averages
    # out). Measured: 0.88 of the released noise's change at scale 1/7; 1.02 with the motion blur left unscaled.
    texture = cv2.resize(np.random.default_rng(7).integers(0, 256, (8, 8, 3), dtype=np.uint8), (32, 32),
                         interpolation=cv2.INTER_NEAREST)  # fmt: skip
    smooth = cv2.blur(texture.astype(np.float32), (5, 5))
    change = {}
    for scale in (1.0, 1 / 7):
        outs = [augment.official_image_noise(texture, np.random.default_rng(i), scale) for i in range(100)]
        change[scale] = np.mean([np.abs(cv2.blur(o.astype(np.float32), (5, 5)) - smooth).mean() for o in outs])
    assert change[1 / 7] < 0.95 * change[1.0], change
    # the same draws for every scale: the generator ends in the same state
    states = []
    for scale in (1.0, 1 / 7, 0.5):
        rng = np.random.default_rng(3)
        for _ in range(20):
            augment.official_image_noise(texture, rng, scale)
        states.append(rng.random())
    assert states[0] == states[1] == states[2]


def test_point_noise_is_clipped():
    pts = np.zeros((10000, 3), np.float32)
    out = augment.point_noise(pts, np.random.default_rng(0))
    assert out.dtype == np.float32 and np.abs(out).max() <= 0.005 and 0.0005 < out.std() < 0.0015


def test_outlier_mask_matches_brute_force():
    rng = np.random.default_rng(8)
    model = rng.uniform(-0.5, 0.5, (256, 3))
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.linalg.det(R)
    t, size = np.array([0.1, -0.05, 0.9]), np.array([0.2, 0.3, 0.1])
    q = rng.uniform(-0.7, 0.7, (500, 3))
    pts = q @ R.T * np.linalg.norm(size) + t
    ref = np.linalg.norm(q[:, None] - model[None], axis=2).min(1) < 0.1
    assert np.array_equal(pp.outlier_mask(pts, R, t, size, model, 0.1), ref)
