import math

import numpy as np
import pytest
import torch

from agpose.geometry import SYMMETRIC_IDS, canonicalize_symmetric
from agpose.models.rotation import (
    euler_xyz_matrix,
    fit_rotation,
    geodesic_angle_deg,
    ortho6d_to_matrix,
    rotation_about_x,
    rotation_about_y,
    rotation_about_z,
)

pytestmark = pytest.mark.numeric  # also run under the second floating-point setting (tests/test_float_environments.py)


def _assert_rotation(R, atol=1e-5):
    eye = torch.eye(3, dtype=R.dtype).expand_as(R)
    assert torch.allclose(R.transpose(1, 2) @ R, eye, atol=atol)
    assert torch.allclose(torch.linalg.det(R), torch.ones(R.shape[0], dtype=R.dtype), atol=atol)


def _random_rotations(n, gen, dtype=torch.float64):
    q = torch.randn(n, 3, 3, generator=gen, dtype=dtype)
    Q, Rr = torch.linalg.qr(q)
    Q = Q * torch.sign(torch.diagonal(Rr, dim1=1, dim2=2))[:, None, :]
    Q[torch.linalg.det(Q) < 0, :, 0] *= -1
    return Q


@pytest.mark.parametrize("scale", [1.0, 1e6, 1e-5])
def test_ortho6d_is_rotation(scale):
    gen = torch.Generator().manual_seed(0)
    r = torch.randn(64, 6, generator=gen) * scale
    R = ortho6d_to_matrix(r)
    assert R.shape == (64, 3, 3)
    _assert_rotation(R)


def test_ortho6d_nearly_parallel_and_y_column():
    gen = torch.Generator().manual_seed(1)
    b = torch.randn(32, 3, generator=gen)
    a = 3.0 * b + 1e-3 * torch.randn(32, 3, generator=gen)  # a almost parallel to b
    R = ortho6d_to_matrix(torch.cat([a, b], dim=1))
    _assert_rotation(R, atol=1e-4)
    assert torch.allclose(R[:, :, 1], b / b.norm(dim=1, keepdim=True), atol=1e-7)
    # x lies in the plane of a and y, on a's side
    assert ((R[:, :, 0] * a).sum(1) > 0).all()


def test_ortho6d_identity_and_shape_error():
    R = ortho6d_to_matrix(torch.tensor([[1.0, 0, 0, 0, 1, 0]]))
    assert torch.allclose(R[0], torch.eye(3))
    with pytest.raises(ValueError, match="r must"):
        ortho6d_to_matrix(torch.zeros(2, 9))
    assert torch.isfinite(ortho6d_to_matrix(torch.zeros(1, 6))).all()


def test_elementary_and_euler():
    a = torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64)
    Ry = rotation_about_y(a)
    assert Ry.shape == (3, 3, 3)
    _assert_rotation(Ry)
    assert torch.allclose(
        Ry[0],
        torch.tensor(
            [[math.cos(0.3), 0, math.sin(0.3)], [0, 1, 0], [-math.sin(0.3), 0, math.cos(0.3)]], dtype=torch.float64
        ),
    )
    assert rotation_about_y(0.5).shape == (3, 3)
    # right-handed: Rz(90deg) maps x to y
    assert torch.allclose(
        rotation_about_z(math.pi / 2) @ torch.tensor([1.0, 0, 0]), torch.tensor([0.0, 1, 0]), atol=1e-6
    )
    ang = torch.tensor([[0.1, 0.2, 0.3], [-0.4, 0.5, -0.6]], dtype=torch.float64)
    dR = euler_xyz_matrix(ang)
    ref = rotation_about_x(ang[:, 0]) @ rotation_about_y(ang[:, 1]) @ rotation_about_z(ang[:, 2])
    assert torch.allclose(dR, ref)
    _assert_rotation(dR)
    with pytest.raises(ValueError):
        euler_xyz_matrix(torch.zeros(3))


def test_geodesic_angle():
    gen = torch.Generator().manual_seed(2)
    R = _random_rotations(8, gen)
    ang = torch.tensor([0.0, 10.0, 45.0, 90.0, 135.0, 170.0, 179.0, 30.0], dtype=torch.float64)
    R2 = R @ rotation_about_x(torch.deg2rad(ang))
    assert torch.allclose(geodesic_angle_deg(R, R2), ang, atol=1e-4)
    assert torch.allclose(geodesic_angle_deg(R2, R), ang, atol=1e-4)


def test_canonicalize_symmetric_properties():
    gen = torch.Generator().manual_seed(3)
    n = 48
    R = _random_rotations(n, gen)
    cat = torch.arange(n) % 6
    sym = torch.isin(cat, torch.tensor(SYMMETRIC_IDS))
    C = canonicalize_symmetric(R, cat)
    _assert_rotation(C)
    # non-symmetric categories unchanged (exactly)
    assert torch.equal(C[~sym], R[~sym])
    # y axis unchanged
    assert torch.allclose(C[:, :, 1], R[:, :, 1], atol=1e-12)
    # canonical form: R02 == R20, R00 + R22 >= 0
    assert torch.allclose(C[sym, 0, 2], C[sym, 2, 0], atol=1e-12)
    assert (C[sym, 0, 0] + C[sym, 2, 2] >= 0).all()
    # idempotent
    assert torch.allclose(canonicalize_symmetric(C, cat), C, atol=1e-12)
    # invariant to any rotation about the object's y axis
    for theta in torch.linspace(-math.pi, math.pi, 7, dtype=torch.float64):
        C2 = canonicalize_symmetric(R @ rotation_about_y(theta), cat)
        assert torch.allclose(C2[sym], C[sym], atol=1e-10)
    # custom symmetric id set
    C3 = canonicalize_symmetric(R, cat, symmetric_ids=(5,))
    assert torch.equal(C3[cat != 5], R[cat != 5])


def test_canonicalize_degenerate_flipped_y():
    # y axis pointing to -y: theta = 0, no yaw can be read off; the rotation is returned unchanged
    R = rotation_about_x(torch.tensor([math.pi], dtype=torch.float64)) @ rotation_about_y(
        torch.tensor([0.7], dtype=torch.float64)
    )
    C = canonicalize_symmetric(R, torch.tensor([0]))
    assert torch.isfinite(C).all()
    assert torch.allclose(C, R)
    with pytest.raises(ValueError, match="category"):
        canonicalize_symmetric(R, torch.tensor([0, 1]))


def test_conventions_against_scipy():
    """Independent references: scipy's ``Rotation`` for the elementary rotations and the Euler product
    ``Rx @ Ry @ Rz`` (intrinsic ``XYZ`` in scipy's naming), a hand-written matrix for Rz(90°), scipy's
    ``magnitude`` for the geodesic angle."""
    from scipy.spatial.transform import Rotation

    angles = np.array([[0.1, 0.2, 0.3], [-0.4, 0.5, -0.6], [2.5, -1.0, 3.0]])
    for axis, fn in (("x", rotation_about_x), ("y", rotation_about_y), ("z", rotation_about_z)):
        for a in angles[:, 0]:
            ref = Rotation.from_euler(axis, a).as_matrix()
            np.testing.assert_allclose(fn(torch.tensor(a, dtype=torch.float64)).numpy(), ref, atol=1e-12)
    ours = euler_xyz_matrix(torch.from_numpy(angles)).numpy()
    np.testing.assert_allclose(ours, Rotation.from_euler("XYZ", angles).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(
        rotation_about_z(math.pi / 2).double().numpy(), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-7
    )
    gen = torch.Generator().manual_seed(5)
    R1, R2 = _random_rotations(16, gen), _random_rotations(16, gen)
    ref = np.degrees((Rotation.from_matrix(R1.numpy()).inv() * Rotation.from_matrix(R2.numpy())).magnitude())
    np.testing.assert_allclose(geodesic_angle_deg(R1, R2).numpy(), ref, atol=1e-5)


def test_ortho6d_is_gram_schmidt_on_the_y_column():
    """The 6D head's rotation, against Gram-Schmidt written out here: y = b/|b|, x = a - (a.y) y normalised,
    z = x cross y (columns of R)."""
    gen = torch.Generator().manual_seed(6)
    r = torch.randn(32, 6, generator=gen, dtype=torch.float64)
    a, b = r[:, :3].numpy(), r[:, 3:].numpy()
    y = b / np.linalg.norm(b, axis=1, keepdims=True)
    x = a - (a * y).sum(1, keepdims=True) * y
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    z = np.cross(x, y)
    np.testing.assert_allclose(ortho6d_to_matrix(r).numpy(), np.stack([x, y, z], axis=2), atol=1e-10)


def test_fit_rotation_recovers_a_similarity():
    """``fit_rotation`` returns the rotation of ``p = s R q + t`` (up to the noise), a proper rotation also when
    the best orthogonal fit is a reflection, and the shape error names both shapes."""
    g = torch.Generator().manual_seed(0)
    R = ortho6d_to_matrix(torch.randn(5, 6, generator=g, dtype=torch.float64))
    q = torch.randn(5, 16, 3, generator=g, dtype=torch.float64)
    p = 0.4 * q @ R.transpose(1, 2) + torch.randn(5, 1, 3, generator=g, dtype=torch.float64)
    assert torch.allclose(fit_rotation(p, q), R, atol=1e-10)
    noisy = p + 0.01 * torch.randn(p.shape, generator=g, dtype=torch.float64)
    assert geodesic_angle_deg(fit_rotation(noisy, q), R).max() < 2.0
    mirrored = q * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)  # p is q's mirror image
    fit = fit_rotation(mirrored, q)
    assert torch.allclose(torch.det(fit), torch.ones(5, dtype=torch.float64), atol=1e-10)
    _assert_rotation(fit.float())
    assert fit_rotation(p.float(), q.float()).dtype == torch.float32
    with pytest.raises(ValueError, match=r"\(5, 16, 3\) and \(5, 16\)"):
        fit_rotation(p, q[..., 0])
