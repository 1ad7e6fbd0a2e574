"""AG-Pose: the full network, composed from its parts (official ``model/Net.py``).

Data flow (reference sheet sec. 1), B batch, N points, S crop side, k keypoints, C = 256:

1. ``c = mean(pts)``; points are centred, ``pts_c = pts - c`` (B,N,3).
2. RGB branch: ``rgb`` (B,3,S,S) -> (B,128,S,S) -> gathered at ``choose`` -> ``F_I`` (B,N,128).
3. Training only: online point augmentation of ``pts_c`` (``models/augmentation.py``); RGB is untouched.
4. PointNet++ on the (augmented) points -> ``F_P`` (B,N,128); ``F_obj = [F_P | F_I]`` (B,N,256).
5. Keypoint detector (IAKD or FPS) -> heatmap (B,k,N), ``P_kpt`` (B,k,3), ``F_kpt`` (B,k,256), ``Q_ins``.
6. GAFA(features, ``P_kpt.detach()``, ``F_obj``, ``pts_c``) -> (B,k,256). The official code feeds ``F_kpt``
   (``gafa_input="keypoint_features"``); the paper text feeds ``Q_ins`` (``gafa_input="queries"``).
7. Optional Reconstructor(``P_kpt`` (not detached), features) -> k*10 points and offsets.
8. NOCS head(features, category) -> ``P_kpt^nocs`` (B,k,3).
9. Estimator(``P_kpt``, ``P_kpt^nocs.detach()``, features) -> R, t (residual on ``c``), s (metric extents).
10. Outputs are mapped back to the camera frame (undoing the augmentation when it was applied).

``test_rotation="keypoint_fit"`` (not in the paper or the released code) replaces, in eval mode only, the
regressed R by the rotation of the least-squares fit of ``P_kpt^nocs`` onto ``P_kpt``
(:func:`~agpose.models.rotation.fit_rotation`), the correspondence-based estimate of NOCS-style methods;
training, the losses and t, s are unchanged (measured for issue 27: ``sweeps/results/heading_cpu``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from agpose.config import instantiate_preset
from agpose.models.augmentation import sample_point_augmentation
from agpose.models.psp_resnet import gather_pixel_features
from agpose.models.rotation import fit_rotation

GAFA_INPUTS = ("keypoint_features", "queries")
TEST_ROTATIONS = ("regressed", "keypoint_fit")


class AGPose(nn.Module):
    """The AG-Pose network.

    Args:
        rgb_backbone: image module, (B,3,S,S) -> (B,C_I,S,S).
        point_backbone: point module, (B,N,3) -> (B,N,C_P).
        detector: keypoint detector, ``(F_obj (B,N,C), pts (B,N,3)) -> dict`` (see ``models/detectors.py``).
        gafa: feature aggregator, ``(f, p, F_obj, pts) -> (B,k,C)``.
        nocs_head: ``(f (B,k,C), category (B,)) -> (B,k,3)``.
        estimator: ``(kpts, nocs, f) -> (R, t, s)``.
        reconstructor: optional, ``(kpts, f) -> (points, offsets)``.
        augment: apply the online point augmentation in training mode.
        augmentation: keyword arguments of ``sample_point_augmentation`` (its distributions).
        gafa_input: ``"keypoint_features"`` (official) or ``"queries"`` (paper text).
        num_categories: number of object categories (ids 0..num_categories-1).
        test_rotation: the rotation in eval mode: ``"regressed"`` (the estimator's, as the paper and the
            released code) or ``"keypoint_fit"`` (the fit of the keypoint NOCS onto the keypoints).
    """

    def __init__(
        self,
        rgb_backbone: nn.Module,
        point_backbone: nn.Module,
        detector: nn.Module,
        gafa: nn.Module,
        nocs_head: nn.Module,
        estimator: nn.Module,
        reconstructor: nn.Module | None = None,
        augment: bool = True,
        augmentation: dict[str, Any] | None = None,
        gafa_input: str = "keypoint_features",
        num_categories: int = 6,
        test_rotation: str = "regressed",
    ) -> None:
        super().__init__()
        if gafa_input not in GAFA_INPUTS:
            raise ValueError(f"gafa_input={gafa_input!r}: expected one of {GAFA_INPUTS}")
        if test_rotation not in TEST_ROTATIONS:
            raise ValueError(f"test_rotation={test_rotation!r}: expected one of {TEST_ROTATIONS}")
        self.rgb_backbone = rgb_backbone
        self.point_backbone = point_backbone
        self.detector = detector
        self.gafa = gafa
        self.nocs_head = nocs_head
        self.estimator = estimator
        self.reconstructor = reconstructor
        self.augment = augment
        self.augmentation = dict(augmentation or {})
        self.gafa_input = gafa_input
        self.num_categories = num_categories
        self.test_rotation = test_rotation

    @classmethod
    def from_preset(cls, name: str = "agpose", overrides: Sequence[str] = ()) -> AGPose:
        """The network of ``conf/model/<name>.yaml``, built as training builds it (the one definition).

        Its rotation readout is the preset's (``test_rotation="regressed"``), not the default CPU recipe's,
        unless an override sets ``model.net.test_rotation``.

        ``agpose`` is the paper preset, ``agpose_official`` the released code's extended version.
        ``overrides`` are command-line overrides, e.g. ``["kpt=16", "K=8", "model/detector=fps",
        "model/gafa=local", "model.net.reconstructor=null"]``.
        """
        if not any(o.lstrip("+~").split("=")[0] == "model.net.test_rotation" for o in overrides):
            overrides = [*overrides, "model.net.test_rotation=regressed"]  # the preset's readout, not recipe=demo's
        model = instantiate_preset("model", name, "model.net", overrides)
        if not isinstance(model, cls):
            raise TypeError(f"conf/model/{name}.yaml builds {type(model).__name__}, not {cls.__name__}")
        return model

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Args: ``batch`` with ``pts`` (B,N,3) camera-frame metres, ``rgb`` (B,3,S,S) normalised crop,
        ``choose`` (B,N) flat indices into the S*S crop, ``category`` (B,) 0-based ids.

        Returns a dict, all in the camera frame: ``rotation`` (B,3,3), ``translation`` (B,3), ``size``
        (B,3) metric extents, ``keypoints`` (B,k,3), ``keypoints_nocs`` (B,k,3), ``heatmap`` (B,k,N), and
        ``reconstruction`` / ``reconstruction_offsets`` (B,10k,3) when the reconstructor is on (offsets in
        the augmented frame, as in the official code).
        """
        pts, rgb, choose, category = self._check_inputs(batch)
        centre = pts.mean(dim=1, keepdim=True)
        pts_c = pts - centre

        rgb_features = gather_pixel_features(self.rgb_backbone(rgb), choose)  # (B,N,C_I)

        aug = None
        if self.training and self.augment:
            aug = sample_point_augmentation(pts.shape[0], pts.device, pts.dtype, **self.augmentation)
            pts_c = aug.apply(pts_c)

        point_features = self.point_backbone(pts_c)  # (B,N,C_P)
        f_obj = torch.cat([point_features, rgb_features], dim=2)  # (B,N,C)

        det = self.detector(f_obj, pts_c)
        kpts = det["keypoints"]
        features = det["keypoint_features"] if self.gafa_input == "keypoint_features" else det["queries"]
        features = self.gafa(features, kpts.detach(), f_obj, pts_c)

        out: dict[str, torch.Tensor] = {"heatmap": det["heatmap"]}
        if self.reconstructor is not None:
            recon, offsets = self.reconstructor(kpts, features)
            out["reconstruction_offsets"] = offsets
        nocs = self.nocs_head(features, category)
        R, t, s = self.estimator(kpts, nocs.detach(), features)
        if not self.training and self.test_rotation == "keypoint_fit":
            R = fit_rotation(kpts.detach().float(), nocs.detach().float())  # float32 at least (bf16 autocast)

        if aug is not None:
            out["keypoints"] = aug.points_to_camera(kpts, centre)
            R, t, s = aug.pose_to_camera(R, t, s, centre)
            if self.reconstructor is not None:
                out["reconstruction"] = aug.points_to_camera(recon, centre)
        else:
            out["keypoints"] = kpts + centre
            t = t + centre[:, 0]
            if self.reconstructor is not None:
                out["reconstruction"] = recon + centre
        out.update(rotation=R, translation=t, size=s, keypoints_nocs=nocs)
        # under mixed precision the heads run in bf16/fp16: hand out float32 (losses, metric, results)
        return {k: v.float() if v.dtype in (torch.float16, torch.bfloat16) else v for k, v in out.items()}

    @property
    def outputs(self) -> tuple[str, ...]:
        """The keys of :meth:`forward`'s dict (what the loss terms may read, checked at start)."""
        keys = ("rotation", "translation", "size", "keypoints", "keypoints_nocs", "heatmap")
        return keys + (("reconstruction", "reconstruction_offsets") if self.reconstructor is not None else ())

    def _check_inputs(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        missing = [k for k in ("pts", "rgb", "choose", "category") if k not in batch]
        if missing:
            raise ValueError(f"AGPose input is missing key(s) {missing}")
        pts, rgb, choose, category = (batch[k] for k in ("pts", "rgb", "choose", "category"))
        if pts.dim() != 3 or pts.shape[2] != 3:
            raise ValueError(f"pts must be (B,N,3), got {tuple(pts.shape)}")
        b, n = pts.shape[:2]
        if rgb.dim() != 4 or rgb.shape[0] != b or rgb.shape[1] != 3 or rgb.shape[2] != rgb.shape[3]:
            raise ValueError(f"rgb must be (B,3,S,S) with B={b}, got {tuple(rgb.shape)}")
        if tuple(choose.shape) != (b, n):
            raise ValueError(f"choose must be (B,N)=({b},{n}), got {tuple(choose.shape)}")
        category = category.reshape(-1)
        if category.shape[0] != b:
            raise ValueError(f"category must be (B,)=({b},), got {tuple(batch['category'].shape)}")
        bad = category[(category < 0) | (category >= self.num_categories)]
        if bad.numel():
            raise ValueError(f"category id {int(bad[0])} out of range: expected 0..{self.num_categories - 1} (0-based)")
        return pts, rgb, choose.long(), category.long()
