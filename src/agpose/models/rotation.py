"""Rotation conventions and helpers: the one place where they are written down.

Conventions used everywhere in ``agpose``:

* Rotations are ``(B, 3, 3)`` matrices acting on **column vectors**. A point of the normalised object
  coordinate space (NOCS) maps to the camera frame as ``x_cam = s * R @ x_nocs + t`` with ``s`` the
  scalar NOCS scale (the norm of the box extents) and ``t`` the object centre in metres. For a batch of
  row-vector points ``P (B, N, 3)`` this reads ``P_cam = s * P_nocs @ R^T + t`` and, inversely,
  ``P_nocs = (P_cam - t) @ R / s``.
* The NOCS frame is **y-up**: the y axis is the symmetry axis of the rotationally symmetric categories
  (bottle, bowl, can). The columns of ``R`` are the object's x, y, z axes expressed in the camera frame.
* Category ids are 0-based in tensors (see :data:`agpose.CATEGORIES`); 1-based only in NOCS files.
* Elementary rotations are right-handed: ``rotation_about_y(a) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]``.
* Angles are radians in tensors; degrees only in metric names and :func:`geodesic_angle_deg`.
"""

from __future__ import annotations

import torch

__all__ = [
    "ortho6d_to_matrix",
    "euler_xyz_matrix",
    "rotation_about_x",
    "rotation_about_y",
    "rotation_about_z",
    "geodesic_angle_deg",
    "fit_rotation",
]

_NORM_EPS = 1e-8


def _normalise(v: torch.Tensor) -> torch.Tensor:
    norm: torch.Tensor = v.norm(dim=-1, keepdim=True)  # Tensor.norm is not annotated in torch
    return v / norm.clamp_min(_NORM_EPS)


def ortho6d_to_matrix(r: torch.Tensor) -> torch.Tensor:
    """Map a raw 6-d rotation representation to a rotation matrix (y-first Gram-Schmidt).

    With ``a = r[:, :3]`` and ``b = r[:, 3:]``: ``y = b / |b|``, ``z = normalise(a x y)``,
    ``x = y x z`` and ``R = [x y z]`` as columns. The second vector fixes the y (symmetry) axis exactly;
    this is the form of the official ``Ortho6d2Mat``, not the x-first form of Zhou et al. Norms are
    clamped at 1e-8 (so a zero vector gives a zero column rather than NaN; any non-degenerate input
    gives a proper rotation).

    Args:
        r: ``(B, 6)``.

    Returns:
        ``(B, 3, 3)`` rotation matrices.
    """
    if r.dim() != 2 or r.shape[-1] != 6:
        raise ValueError(f"r must have shape (B, 6), got {tuple(r.shape)}")
    if r.dtype in (torch.float16, torch.bfloat16):  # mixed precision: orthonormalise in float32
        r = r.float()
    a, b = r[:, :3], r[:, 3:]
    y = _normalise(b)
    z = _normalise(torch.linalg.cross(a, y, dim=-1))
    x = torch.linalg.cross(y, z, dim=-1)
    return torch.stack([x, y, z], dim=-1)


def _elementary(angle: torch.Tensor | float, axis: int) -> torch.Tensor:
    angle = torch.as_tensor(angle)
    if not angle.is_floating_point():
        angle = angle.to(torch.get_default_dtype())
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    if axis == 0:
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif axis == 1:
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    else:
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)


def rotation_about_x(angle: torch.Tensor | float) -> torch.Tensor:
    """Right-handed rotation about x by ``angle`` (rad); shape ``angle.shape + (3, 3)``."""
    return _elementary(angle, 0)


def rotation_about_y(angle: torch.Tensor | float) -> torch.Tensor:
    """Right-handed rotation about y by ``angle`` (rad): ``[[c,0,s],[0,1,0],[-s,0,c]]``.

    Shape ``angle.shape + (3, 3)`` (a scalar gives one ``(3, 3)`` matrix).
    """
    return _elementary(angle, 1)


def rotation_about_z(angle: torch.Tensor | float) -> torch.Tensor:
    """Right-handed rotation about z by ``angle`` (rad); shape ``angle.shape + (3, 3)``."""
    return _elementary(angle, 2)


def euler_xyz_matrix(angles: torch.Tensor) -> torch.Tensor:
    """``dR = Rx(angles[:, 0]) @ Ry(angles[:, 1]) @ Rz(angles[:, 2])`` (radians), as in the official
    online augmentation (``utils/data_utils.py generate_augmentation``).

    Args:
        angles: ``(B, 3)`` in radians.

    Returns:
        ``(B, 3, 3)``.
    """
    if angles.dim() != 2 or angles.shape[-1] != 3:
        raise ValueError(f"angles must have shape (B, 3), got {tuple(angles.shape)}")
    return rotation_about_x(angles[:, 0]) @ rotation_about_y(angles[:, 1]) @ rotation_about_z(angles[:, 2])


def geodesic_angle_deg(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Angle of the relative rotation ``R1^T R2`` in degrees, ``(...,3,3) x (...,3,3) -> (...)``.

    Computed as ``acos(clamp((trace - 1) / 2, -1, 1))``; accurate to about 1e-3 degrees in float32
    near 0 and 180 degrees.
    """
    if R1.shape[-2:] != (3, 3) or R2.shape[-2:] != (3, 3):
        raise ValueError(f"R1 and R2 must end in (3, 3), got {tuple(R1.shape)} and {tuple(R2.shape)}")
    trace = (R1 * R2).sum(dim=(-2, -1))  # trace(R1^T R2)
    cos = ((trace - 1.0) / 2.0).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.acos(cos))


def fit_rotation(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Rotation ``R (B, 3, 3)`` of the least-squares similarity ``p ~ s R q + t`` from ``q (B, k, 3)`` onto
    ``p (B, k, 3)`` (Umeyama 1991: the SVD of the cross-covariance, a reflection turned into a rotation).

    With ``q`` the keypoint NOCS and ``p`` the keypoints it is the rotation the keypoint correspondences
    give (``AGPose(test_rotation="keypoint_fit")``). Computed in float64, returned in ``p``'s dtype.
    """
    if p.dim() != 3 or p.shape[-1] != 3 or q.shape != p.shape:
        raise ValueError(f"p and q must both have shape (B, k, 3), got {tuple(p.shape)} and {tuple(q.shape)}")
    pc = p.double() - p.double().mean(dim=1, keepdim=True)
    qc = q.double() - q.double().mean(dim=1, keepdim=True)
    u, _, vh = torch.linalg.svd(pc.transpose(1, 2) @ qc)
    d = torch.sign(torch.det(u @ vh))
    d = torch.where(d == 0, torch.ones_like(d), d)
    fix = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=1))
    rotation: torch.Tensor = (u @ fix @ vh).to(p.dtype)
    return rotation
