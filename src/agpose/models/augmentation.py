"""Online point-cloud augmentation inside the forward pass, as in the official AG-Pose code.

Official ``utils/data_utils.py::generate_augmentation`` and ``model/Net.py``: per sample a translation
``dt ~ U(-0.02, 0.02)^3`` (m), one isotropic scale ``ds ~ U(0.8, 1.2)`` and Euler angles
``~ U(-20, 20)`` degrees per axis with ``dR = Rx @ Ry @ Rz``. The centred points become
``dR^T (p - dt) / ds`` (row form ``((p - dt) / ds) @ dR``); the RGB features are gathered before, so the
image is never augmented. Predictions made in the augmented frame are mapped back to the camera frame so
that every loss uses the un-augmented ground truth:

- points (keypoints, reconstruction): ``ds * dR q + dt + c``
- rotation: ``dR @ R``; translation: ``dt + ds * dR t + c``; size: ``ds * s``

The paper writes rotation angles ``U(0, 20)`` and scaling ``U(-0.8, 1.2)`` (a typo for 0.8..1.2);
``angle_range_deg`` selects either reading.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from agpose.models.rotation import euler_xyz_matrix


@dataclass
class PointAugmentation:
    """A sampled augmentation for a batch. ``rotation`` (B,3,3), ``translation`` (B,3), ``scale`` (B,)."""

    rotation: torch.Tensor
    translation: torch.Tensor
    scale: torch.Tensor

    def apply(self, pts: torch.Tensor) -> torch.Tensor:
        """Centred camera-frame points (B,N,3) -> augmented points ``dR^T (p - dt) / ds`` (B,N,3)."""
        return ((pts - self.translation[:, None]) / self.scale[:, None, None]) @ self.rotation

    def points_to_camera(self, q: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
        """Augmented-frame points (B,M,3) -> camera frame ``ds dR q + dt + c``; ``centre`` (B,1,3)."""
        return (q @ self.rotation.transpose(1, 2)) * self.scale[:, None, None] + self.translation[:, None] + centre

    def pose_to_camera(
        self, R: torch.Tensor, t: torch.Tensor, s: torch.Tensor, centre: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Pose predicted in the augmented frame -> camera frame. R (B,3,3), t (B,3), s (B,3), centre (B,1,3)."""
        R_cam = self.rotation @ R
        t_cam = self.translation + self.scale[:, None] * (self.rotation @ t[..., None])[..., 0] + centre[:, 0]
        return R_cam, t_cam, s * self.scale[:, None]


def sample_point_augmentation(
    batch_size: int,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
    max_translation: float = 0.02,
    scale_range: tuple[float, float] = (0.8, 1.2),
    angle_range_deg: tuple[float, float] = (-20.0, 20.0),
    generator: torch.Generator | None = None,
) -> PointAugmentation:
    """Draw the official augmentation for ``batch_size`` samples (defaults = the official distributions)."""

    def uniform(shape: tuple[int, ...], low: float, high: float) -> torch.Tensor:
        u = torch.rand(shape, generator=generator, dtype=torch.float32)
        return (low + (high - low) * u).to(device=device, dtype=dtype)

    translation = uniform((batch_size, 3), -max_translation, max_translation)
    scale = uniform((batch_size,), *scale_range)
    angles = torch.deg2rad(uniform((batch_size, 3), *angle_range_deg))
    return PointAugmentation(euler_xyz_matrix(angles), translation, scale)
