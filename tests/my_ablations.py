"""The worked examples of ``docs/extending.md``, as the user's ``my_ablations.py`` (a file in the folder they run
``python -m agpose.train`` from): the guide shows this code, each block with its imports;
``tests/test_extending.py`` checks that the guide's blocks are this file's and runs them through ``agpose.train``,
in-process and, pasted into a fresh folder, as typed."""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

from agpose.models.detectors import KeypointDetector
from agpose.models.gafa import GAFABlock, global_stage_params, local_stage_params
from agpose.models.layers import ResidualMLP


class MeanNeighbourBlock(GAFABlock):
    """A GAFA variant: each keypoint adds the mean feature of its K nearest points, then a residual MLP
    with the parameters of both official stages (so that it compares with Table 6's rows)."""

    def __init__(self, dim: int, K: int) -> None:
        super().__init__(dim, K)
        budget = local_stage_params(dim) + global_stage_params(dim)
        self.mlp = ResidualMLP.for_budget(dim, budget, out_relu=True)

    def forward(self, f: torch.Tensor, p: torch.Tensor, F_obj: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
        knn_feat = self.neighbours(p, F_obj, pts)[1]  # (B, k, K, C)
        out: torch.Tensor = self.mlp(f + knn_feat.mean(dim=2))
        return out


def keypoint_spread(outputs: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """A loss term: how far the keypoints' spread (RMS distance to their mean, m) is from the object's
    (the half diagonal of its GT box over sqrt(3)), per sample (B,)."""
    kpts = outputs["keypoints"]  # (B, k, 3)
    spread = (kpts - kpts.mean(dim=1, keepdim=True)).pow(2).sum(-1).mean(-1).sqrt()
    target = batch["size"].norm(dim=-1) / (2 * 3**0.5)
    return (spread - target).abs()


class PointScoreDetector(KeypointDetector):
    """A keypoint detector: one linear layer scores every point for every keypoint; the heatmap is the softmax
    of the scores over the points, the keypoints and their features its weighted means."""

    def __init__(self, kpt: int, dim: int, temperature: float = 0.1) -> None:
        super().__init__(kpt, dim)
        self.score = nn.Linear(dim, kpt)
        self.temperature = temperature

    def forward(self, features: torch.Tensor, pts: torch.Tensor) -> dict[str, torch.Tensor]:
        self.check_inputs(features, pts)
        heatmap = torch.softmax(self.score(features).transpose(1, 2) / self.temperature, dim=-1)  # (B, kpt, N)
        kpt_features = torch.bmm(heatmap, features)  # (B, kpt, C)
        return {
            "heatmap": heatmap,
            "keypoints": torch.bmm(heatmap, pts),
            "keypoint_features": kpt_features,
            "queries": kpt_features,
        }
