"""The exact oriented-box IoU against closed forms and a half-space-intersection brute force."""

from __future__ import annotations

import numpy as np
import pytest

from agpose.geometry import box_corners
from agpose.metrics.boxes import oriented_box_iou, pair_iou, transform_boxes

pytestmark = pytest.mark.numeric  # also run under the second floating-point setting (tests/test_float_environments.py)


def _corners(R, s, t, scales):
    RT = np.eye(4)
    RT[:3, :3] = R * s
    RT[:3, 3] = t
    return np.swapaxes(transform_boxes(RT[None], np.asarray(scales, float)[None]), -1, -2)[0]


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_closed_forms() -> None:
    I = np.eye(3)
    a = _corners(I, 1.0, [0, 0, 0], [1, 1, 1])
    cases = [
        (a, 1.0),  # identical (every face shared)
        (_corners(I, 1.0, [0.5, 0, 0], [1, 1, 1]), 0.5 / 1.5),  # half overlap
        (_corners(I, 1.0, [1.0, 0, 0], [1, 1, 1]), 0.0),  # touching faces
        (_corners(I, 1.0, [3.0, 0, 0], [1, 1, 1]), 0.0),  # disjoint
        (_corners(I, 0.5, [0, 0, 0], [1, 1, 1]), 0.125),  # nested
        (_corners(I, 1.0, [0.25, 0, 0.25], [1, 1, 1]), 0.5625 / (2 - 0.5625)),
    ]
    for b, want in cases:
        assert oriented_box_iou(a[None], b[None])[0] == pytest.approx(want, abs=1e-12)
    # a unit square prism turned by 45 degrees about its axis: the intersection is a regular octagon prism
    b = _corners(_rot_y(np.pi / 4), 1.0, [0, 0, 0], [1, 1, 1])
    octagon = 2 * (np.sqrt(2) - 1)  # area of the octagon inside a unit square turned by 45 degrees
    assert oriented_box_iou(a[None], b[None])[0] == pytest.approx(octagon / (2 - octagon), abs=1e-12)


def test_against_halfspace_intersection() -> None:
    spatial = pytest.importorskip("scipy.spatial")
    rng = np.random.default_rng(0)
    c1, c2, want = [], [], []
    for _ in range(60):
        A = _corners(_random_rotation(rng), 1.0, rng.normal(0, 0.1, 3), rng.uniform(0.3, 1.0, 3))
        B = _corners(_random_rotation(rng), 1.0, rng.normal(0, 0.1, 3), rng.uniform(0.3, 1.0, 3))
        hs = []
        for C in (A, B):
            centre = C.mean(0)
            for f in ([0, 1, 5, 4], [2, 3, 7, 6], [0, 1, 3, 2], [4, 5, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]):
                n = np.cross(C[f[1]] - C[f[0]], C[f[2]] - C[f[0]])
                if np.dot(n, C[f[0]] - centre) < 0:
                    n = -n
                n /= np.linalg.norm(n)
                hs.append(np.append(n, -np.dot(n, C[f[0]])))
        inter = 0.0
        inside = (A.mean(0) + B.mean(0)) / 2
        hs = np.array(hs)
        if np.all(hs[:, :3] @ inside + hs[:, 3] < -1e-9):
            inter = spatial.ConvexHull(spatial.HalfspaceIntersection(hs, inside).intersections).volume
        va = spatial.ConvexHull(A).volume
        vb = spatial.ConvexHull(B).volume
        if inter > 0:
            c1.append(A), c2.append(B), want.append(inter / (va + vb - inter))
    got = oriented_box_iou(np.array(c1), np.array(c2))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_exact_iou_between_legacy_and_truth() -> None:
    """For axis-aligned boxes CATRE's IoU is exact; the exact one agrees with it there."""
    rng = np.random.default_rng(1)
    n = 50
    RT1 = np.tile(np.eye(4), (n, 1, 1))
    RT2 = np.tile(np.eye(4), (n, 1, 1))
    RT1[:, :3, :3] *= rng.uniform(0.1, 0.3, n)[:, None, None]
    RT2[:, :3, :3] *= rng.uniform(0.1, 0.3, n)[:, None, None]
    RT1[:, :3, 3] = rng.normal(0, 0.05, (n, 3)) + [0, 0, 1]
    RT2[:, :3, 3] = rng.normal(0, 0.05, (n, 3)) + [0, 0, 1]
    s1, s2 = rng.uniform(0.3, 1, (n, 3)), rng.uniform(0.3, 1, (n, 3))
    no_sym = np.zeros(n, bool)
    np.testing.assert_allclose(
        pair_iou(RT1, s1, RT2, s2, no_sym, "exact"), pair_iou(RT1, s1, RT2, s2, no_sym, "catre"), rtol=0, atol=1e-12
    )
    # symmetric search: max over the prediction's 20 yaw steps, never below the unrotated value
    sym = np.ones(n, bool)
    assert np.all(pair_iou(RT1, s1, RT2, s2, sym, "exact") >= pair_iou(RT1, s1, RT2, s2, no_sym, "exact") - 1e-12)
    assert box_corners(np.ones(3)).shape == (8, 3)


def test_near_coincident_float32_boxes() -> None:
    """A prediction a few float32 ulps off its GT box (faces coplanar up to rounding) used to raise IndexError
    in the face clipping; the IoU is the closed form of a box shifted along its own axes."""
    rng = np.random.default_rng(5)
    for trial in range(200):
        R = _random_rotation(rng)
        s, t = rng.uniform(0.1, 0.3), rng.normal(size=3)
        scales = rng.uniform(0.2, 1.0, 3)
        scales /= np.linalg.norm(scales)
        shift = rng.normal(size=3) * 10.0 ** rng.uniform(-9, -5)  # in the box's frame, metres
        gt, pred = np.eye(4), np.eye(4)
        gt[:3, :3] = pred[:3, :3] = R * s
        gt[:3, 3], pred[:3, 3] = t, t + R @ shift
        iou = pair_iou(
            pred[None].astype(np.float32),
            scales[None].astype(np.float32),
            gt[None].astype(np.float32),
            scales[None].astype(np.float32),
            np.array([trial % 4 == 0]),
            method="exact",
        )[0]
        extent = s * scales
        inter = np.prod(extent - np.abs(shift))
        assert iou == pytest.approx(inter / (2 * np.prod(extent) - inter), abs=1e-4), trial
