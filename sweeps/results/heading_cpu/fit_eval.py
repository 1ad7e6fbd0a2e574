"""``python -m agpose.eval`` with the rotation taken from the keypoint NOCS instead of the pose regressor.

    python sweeps/results/heading_cpu/fit_eval.py ckpt_path=RUN/checkpoints/last.ckpt [eval overrides ...]

A measurement for issue 27, not a model option: the trained network runs unchanged, and each test
instance's rotation is replaced by the rotation of the least-squares similarity (Umeyama, with scale) that
maps its predicted keypoint NOCS ``keypoints_nocs`` (k, 3) onto its predicted camera-frame keypoints
``keypoints`` (k, 3); translation and size stay the regressed ones. The NOCS metric then scores that pose,
so its table says what the keypoint-NOCS correspondences are worth as a rotation estimate (as NOCS and
SPD-style methods use them). Everything else is ``agpose.eval``: the same test frames, metric and
``metrics.json``.
"""

from __future__ import annotations

import runpy
import sys

import torch

from agpose.models import agpose as agpose_model


def fit_rotation(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Rotations ``R (B, 3, 3)`` of the similarities ``p ~ s R q + t`` that fit ``q (B, k, 3)`` onto ``p``
    in least squares (Umeyama 1991: SVD of the cross-covariance, the reflection removed)."""
    p = p.double() - p.double().mean(dim=1, keepdim=True)
    q = q.double() - q.double().mean(dim=1, keepdim=True)
    u, _, vh = torch.linalg.svd(p.transpose(1, 2) @ q)
    d = torch.sign(torch.det(u @ vh))
    fix = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=1))
    return u @ fix @ vh


_forward = agpose_model.AGPose.forward


def _forward_with_fit(self: agpose_model.AGPose, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    out = _forward(self, batch)
    if not self.training:
        out["rotation"] = fit_rotation(out["keypoints"], out["keypoints_nocs"]).to(out["rotation"].dtype)
    return out


if __name__ == "__main__":
    agpose_model.AGPose.forward = _forward_with_fit  # type: ignore[method-assign]
    sys.argv = ["agpose.eval", *sys.argv[1:]]
    runpy.run_module("agpose.eval", run_name="__main__")
