"""agpose.viz: projection, box corners, box/axes drawing, symmetric canonicalisation, keypoint maps."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from agpose import viz
from agpose.data.constants import CAMERA_INTRINSICS, REAL_INTRINSICS
from agpose.data.preprocess import normalize_rgb
from agpose.models.rotation import rotation_about_x, rotation_about_y, rotation_about_z

K = CAMERA_INTRINSICS
H, W = 480, 640
SIZE = np.array([0.2, 0.2, 0.2])
T = np.array([0.0, 0.0, 1.0])


def blank() -> np.ndarray:
    return np.zeros((H, W, 3), np.uint8)


def px(img: np.ndarray, p3: np.ndarray) -> tuple[int, ...]:
    """Colour at the (truncated) projection of the camera-frame point ``p3``."""
    u, v = viz.project_points(np.asarray(p3, float)[None], K)[0]
    return tuple(int(c) for c in img[int(v), int(u)])


def f64(a: float) -> torch.Tensor:
    return torch.tensor(a, dtype=torch.float64)


def rot(m: torch.Tensor) -> np.ndarray:
    assert m.dtype == torch.float64
    return m.numpy()


# ----------------------------------------------------------------------------------------- geometry


def test_project_points_known_values():
    pts = np.array([[0.0, 0.0, 1.0], [0.1, -0.2, 2.0], [1.0, 1.0, 4.0]])
    uv = viz.project_points(pts, (500.0, 400.0, 320.0, 240.0))
    np.testing.assert_allclose(uv, [[320, 240], [345, 200], [445, 340]])
    # a (3, 3) matrix and torch input give the same
    Km = np.array([[500.0, 0, 320], [0, 400.0, 240], [0, 0, 1]])
    np.testing.assert_allclose(viz.project_points(torch.tensor(pts), Km), uv)
    assert uv.shape == (3, 2) and uv.dtype == np.float64


# ----------------------------------------------------------------------------------------- boxes


def test_draw_pose_box_colours_expected_pixels():
    img = blank()
    out = viz.draw_pose_box(img, np.eye(3), T, SIZE, K, color=viz.GT_COLOR)
    assert out.shape == (H, W, 3) and out.dtype == np.uint8
    assert not img.any(), "input must not be modified"
    # +y face edge (corner 0 -> corner 1 at x=+0.1, y=+0.1): full colour
    assert px(out, [0.1, 0.1, 1.05]) == (0, 255, 0)
    # the +y face edge 2-0 at its centre (x = 0): full colour (not overdrawn: the y axis ends above it)
    assert px(out, [0.0, 0.1, 1.1]) == (0, 255, 0)
    # -y face edge 4-5: 0.3x colour; pillar 0-4 (away from the x axis): 0.6x colour
    assert px(out, [0.1, -0.1, 1.0]) == (0, 76, 0)
    assert px(out, [0.1, 0.05, 1.1]) == (0, 153, 0)
    # axes of length 0.3 * ||size||: x red, y green
    L = 0.3 * np.linalg.norm(SIZE)
    assert px(out, [L / 2, 0.0, 1.0]) == (255, 0, 0)
    assert px(out, [0.0, L / 2, 1.0]) == (0, 255, 0)
    assert px(out, [0.0, 1.2 * L, 1.0]) == (0, 0, 0)  # axis stops at its length
    # the box interior and the image outside stay untouched
    assert px(out, [0.05, -0.05, 1.0]) == (0, 0, 0)
    assert out[0, 0].tolist() == [0, 0, 0]
    no_axes = viz.draw_pose_box(img, np.eye(3), T, SIZE, K, axes=False)
    assert px(no_axes, [L / 2, 0.0, 1.0]) == (0, 0, 0)


def test_draw_pose_box_z_axis_blue_and_offscreen_boxes():
    R = rot(rotation_about_y(f64(np.pi / 2)))  # object z axis -> camera +x, object x -> camera -z
    out = viz.draw_pose_box(blank(), R, T, SIZE, K, axes=True)
    L = 0.3 * np.linalg.norm(SIZE)
    assert px(out, [L / 2, 0.0, 1.0]) == (0, 0, 255)
    # a box partly behind the camera, or far off-screen, draws without error
    viz.draw_pose_box(blank(), np.eye(3), [0.0, 0.0, 0.05], SIZE, K)
    far = viz.draw_pose_box(blank(), np.eye(3), [1e4, 0.0, 1.0], SIZE, K)
    assert not far.any()


def test_frame_poses_gt_green_pred_red():
    pred_t = T + np.array([0.3, 0.0, 0.5])
    out = viz.draw_frame_poses(blank(), [(np.eye(3), T, SIZE, 2, True)], [(np.eye(3), pred_t, SIZE, 2)], K)
    assert px(out, [0.1, 0.1, 1.05]) == (0, 255, 0)
    assert px(out, pred_t + [0.1, 0.1, 0.05]) == (255, 0, 0)
    assert px(out, pred_t + [0.1, -0.1, 0.0]) == (76, 0, 0)


def test_frame_poses_symmetric_gt_is_canonicalised():
    size = np.array([0.08, 0.2, 0.12])  # unequal x/z so a y rotation would change the box
    R0 = rot(rotation_about_x(f64(0.3)) @ rotation_about_z(f64(0.2)))
    Ry = rot(rotation_about_y(f64(1.0)))
    draw = lambda R, cat, handle=True: viz.draw_frame_poses(blank(), [(R, T, size, cat, handle)], [], K)
    # bottle (0), bowl (1), can (3): the y rotation is removed first
    for cat in (0, 1, 3):
        np.testing.assert_array_equal(draw(R0, cat), draw(R0 @ Ry, cat))
    # camera: not symmetric; mug: only with a hidden handle
    assert not np.array_equal(draw(R0, 2), draw(R0 @ Ry, 2))
    assert not np.array_equal(draw(R0, 5, True), draw(R0 @ Ry, 5, True))
    np.testing.assert_array_equal(draw(R0, 5, False), draw(R0 @ Ry, 5, False))
    # the same is applied to a prediction, so it lines up with the GT box (mug inherits the GT flag)
    for cat, handle in ((0, True), (5, False)):
        both = viz.draw_frame_poses(blank(), [(R0, T, size, cat, handle)], [(R0 @ Ry, T, size, cat)], K,
                                    pred_color=(0, 255, 0))  # fmt: skip
        np.testing.assert_array_equal(both, draw(R0 @ Ry, cat, handle))
    raw = viz.draw_frame_poses(blank(), [], [(R0 @ Ry, T, size, 0)], K, canonicalize_pred=False)
    canon = viz.draw_frame_poses(blank(), [], [(R0 @ Ry, T, size, 0)], K)
    assert not np.array_equal(raw, canon)


# ----------------------------------------------------------------------------------------- keypoints


def test_keypoint_error_map_colours():
    R = rot(rotation_about_x(f64(0.5)))
    t = np.array([0.02, -0.01, 0.8])
    size = np.array([0.1, 0.15, 0.1])
    s = np.linalg.norm(size)
    nocs_gt = np.array([[0.1, 0.0, 0.0], [-0.1, 0.1, 0.0], [0.0, -0.15, 0.05]])
    kpts = s * nocs_gt @ R.T + t  # x_cam = s R x_nocs + t
    offsets = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.0, 0.5]])  # errors 0, 0.05, 0.5 (red)
    out = viz.keypoint_error_map(blank(), kpts, nocs_gt + offsets, R, t, size, REAL_INTRINSICS)
    uv = viz.project_points(kpts, REAL_INTRINSICS).astype(int)
    colours = [tuple(int(c) for c in out[v, u]) for u, v in uv]
    assert colours == [(0, 255, 0), (64, 191, 0), (255, 0, 0)]
    # filled circle of radius 3 around the projection, nothing beyond
    u, v = uv[0]
    assert tuple(out[v + 3, u]) == (0, 255, 0) and tuple(out[v, u - 3]) == (0, 255, 0)
    assert tuple(out[v + 5, u]) == (0, 0, 0)
    np.testing.assert_array_equal(
        viz.keypoint_error_colors([0.0, 0.05, 0.2, 1.0]), [[0, 255, 0], [64, 191, 0], [255, 0, 0], [255, 0, 0]]
    )


def test_keypoint_error_map_symmetric_category():
    R0 = rot(rotation_about_x(f64(0.5)))
    Ry = rot(rotation_about_y(f64(0.9)))
    size = np.array([0.1, 0.15, 0.1])
    t = np.array([0.0, 0.0, 0.8])
    nocs = np.array([[0.1, 0.05, -0.1]])
    kpts = np.linalg.norm(size) * nocs @ R0.T + t  # predicted in the canonical frame of a bottle
    # with the GT given as R0 @ Ry, the bottle's canonicalisation recovers R0: zero error
    out = viz.keypoint_error_map(blank(), kpts, nocs, R0 @ Ry, t, size, K, category=0)
    u, v = viz.project_points(kpts, K)[0].astype(int)
    assert tuple(out[v, u]) == (0, 255, 0)
    out = viz.keypoint_error_map(blank(), kpts, nocs, R0 @ Ry, t, size, K)
    assert tuple(out[v, u]) != (0, 255, 0)


def test_keypoints_to_crop_pixels_and_draw():
    bbox = (200, 300, 300, 400)  # 100 x 100 window, resized to 50
    fx, fy, cx, cy = K
    uv_frame = np.array([[299.5, 199.5], [399.5, 299.5], [350.0, 250.0]])
    z = 0.7
    kpts = np.stack([(uv_frame[:, 0] - cx) * z / fx, (uv_frame[:, 1] - cy) * z / fy, np.full(3, z)], 1)
    uv = viz.keypoints_to_crop_pixels(kpts, K, bbox, 50)
    np.testing.assert_allclose(uv, [[-0.5, -0.5], [49.5, 49.5], [24.75, 24.75]], atol=1e-9)

    crop = np.full((50, 50, 3), 10, np.uint8)
    out = viz.draw_keypoints(crop, kpts, intrinsics=K, bbox=bbox)
    assert out.shape == (50, 50, 3) and out.dtype == np.uint8
    assert tuple(out[24, 24]) == viz.KPT_COLOR and tuple(out[40, 10]) == (10, 10, 10)
    out2 = viz.draw_keypoints(crop, [[10.0, 40.0], [30.0, 5.0]], colors=[[255, 0, 0], [0, 0, 255]], radius=2)
    assert tuple(out2[40, 10]) == (255, 0, 0) and tuple(out2[5, 30]) == (0, 0, 255)
    assert tuple(out2[40, 13]) == (10, 10, 10)
    # a normalised (3, S, S) tensor is denormalised first
    out3 = viz.draw_keypoints(torch.from_numpy(normalize_rgb(crop)), [[10.0, 40.0]])
    assert tuple(out3[40, 10]) == viz.KPT_COLOR and tuple(out3[0, 0]) == (10, 10, 10)
    with pytest.raises(ValueError, match="intrinsics and bbox"):
        viz.draw_keypoints(crop, kpts)


# ----------------------------------------------------------------------------------------- images


def test_denormalize_rgb_round_trip():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (16, 16, 3), dtype=np.uint8)
    x = normalize_rgb(img)
    np.testing.assert_array_equal(viz.denormalize_rgb(x), img)
    out = viz.denormalize_rgb(torch.from_numpy(x))
    assert out.dtype == np.uint8 and out.shape == (16, 16, 3)
    np.testing.assert_array_equal(out, img)


def test_save_image(tmp_path):
    img = viz.draw_pose_box(blank(), np.eye(3), T, SIZE, K)
    path = viz.save_image(img, tmp_path / "a" / "b" / "box.png")
    assert path.exists()
    np.testing.assert_array_equal(np.asarray(Image.open(path)), img)


# ----------------------------------------------------------------------------------------- bad inputs


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: viz.project_points(np.zeros(3), K), "pts"),
        (lambda: viz.project_points(np.zeros((2, 3)), (1.0, 2.0, 3.0)), "intrinsics"),
        (lambda: viz.draw_pose_box(np.zeros((H, W)), np.eye(3), T, SIZE, K), "image"),
        (lambda: viz.draw_pose_box(np.zeros((H, W, 3)), np.eye(3), T, SIZE, K), "image"),
        (lambda: viz.draw_pose_box(blank(), np.eye(4), T, SIZE, K), "R"),
        (lambda: viz.draw_pose_box(blank(), np.eye(3), T[:2], SIZE, K), "t"),
        (lambda: viz.draw_pose_box(blank(), np.eye(3), T, SIZE[:2], K), "size"),
        (lambda: viz.draw_pose_box(blank(), np.eye(3), T, SIZE, K, color=(1, 2)), "color"),
        (lambda: viz.draw_frame_poses(blank(), [(np.eye(3), T, SIZE, 0)], [], K), "gt"),
        (lambda: viz.draw_frame_poses(blank(), [], [(np.eye(3), T, SIZE, 9)], K), "category"),
        (lambda: viz.draw_frame_poses(blank(), [], [(np.eye(3), T, SIZE)], K), "pred"),
        (lambda: viz.keypoints_to_crop_pixels(np.zeros((2, 3)), K, (0, 10, 0), 8), "bbox"),
        (lambda: viz.keypoints_to_crop_pixels(np.zeros((2, 2)), K, (0, 10, 0, 10), 8), "kpts"),
        (lambda: viz.draw_keypoints(np.zeros((3, 8, 8), np.uint8), np.zeros((2, 2))), "crop"),
        (lambda: viz.draw_keypoints(np.zeros((8, 8, 3), np.uint8), np.zeros((2, 4))), "keypoints"),
        (lambda: viz.draw_keypoints(np.zeros((8, 8, 3), np.uint8), np.zeros((2, 2)), colors=np.zeros((3, 3))), "colors"),
        (lambda: viz.keypoint_error_map(blank(), np.ones((2, 3)), np.zeros((3, 3)), np.eye(3), T, SIZE, K), "kpts_nocs_pred"),
        (lambda: viz.keypoint_error_map(blank(), np.ones((2, 3)), np.zeros((2, 3)), np.eye(3), T, np.zeros(3), K), "size"),
        (lambda: viz.denormalize_rgb(np.zeros((8, 8, 3))), "rgb"),
        (lambda: viz.save_image(np.zeros((4, 4)), "/tmp/never.png"), "image"),
    ],
)  # fmt: skip
def test_bad_inputs_name_the_argument(call, name):
    with pytest.raises(ValueError, match=name):
        call()
