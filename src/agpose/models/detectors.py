"""Keypoint detectors: IAKD (the paper's) and the FPS baseline of Table 3.

The contract is :class:`KeypointDetector`: built as ``cls(kpt=..., dim=..., **options)`` from a file of
``conf/model/detector/`` (its ``_target_``), it takes ``features`` (B, N, C) = F_obj and centred ``pts``
(B, N, 3) and returns a dict with ``heatmap`` (B, kpt, N) (rows sum to 1), ``keypoints`` (B, kpt, 3),
``keypoint_features`` (B, kpt, C) (what GAFA starts from) and ``queries`` (B, kpt, C) (Q_ins).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from agpose.models.layers import AttentionBlock, ResidualMLP, count_parameters
from agpose.ops.points import farthest_point_sample, gather_points


class KeypointDetector(nn.Module):
    """The contract of a keypoint detector (module doc): ``kpt`` keypoints from ``dim``-wide point features.

    A subclass calls ``super().__init__(kpt, dim)`` (which checks both) and implements ``forward``, calling
    :meth:`check_inputs` first. The suite's detector tests read the options of ``conf/model/detector/`` and test
    every one against this contract (shapes, heatmap rows, gradients), and the model tests run each in AG-Pose.
    """

    def __init__(self, kpt: int, dim: int) -> None:
        super().__init__()
        if not isinstance(kpt, int) or isinstance(kpt, bool) or kpt < 1:
            raise ValueError(f"kpt={kpt!r} must be an int >= 1")
        if not isinstance(dim, int) or isinstance(dim, bool) or dim < 1:
            raise ValueError(f"dim={dim!r} must be an int >= 1")
        self.kpt, self.dim = kpt, dim

    def check_inputs(self, features: torch.Tensor, pts: torch.Tensor) -> None:
        """A ``ValueError`` naming the shape, unless ``features`` is (B, N, dim), ``pts`` (B, N, 3), N >= kpt."""
        if features.dim() != 3 or features.shape[-1] != self.dim:
            raise ValueError(f"features: expected (B, N, {self.dim}), got {tuple(features.shape)}")
        B, N, _ = features.shape
        if pts.shape != (B, N, 3):
            raise ValueError(f"pts: expected {(B, N, 3)} to match features, got {tuple(pts.shape)}")
        if N < self.kpt:
            raise ValueError(f"N={N} points is fewer than kpt={self.kpt} keypoints")

    def forward(self, features: torch.Tensor, pts: torch.Tensor) -> dict[str, torch.Tensor]:
        """``features`` (B, N, dim), ``pts`` (B, N, 3) -> ``heatmap``, ``keypoints``, ``keypoint_features``,
        ``queries`` (module doc)."""
        raise NotImplementedError


class IAKD(KeypointDetector):
    """Instance-Adaptive Keypoint Detector.

    Learnable category-shared queries ``Q_cat`` (kpt, dim), Xavier-normal, repeated over the batch,
    are turned into instance queries ``Q_ins`` by ``num_blocks`` :class:`AttentionBlock` s that attend
    to the raw F_obj. The heatmap is the cosine similarity ``<q, f> / (|q| |f| + 1e-7)`` (B, kpt, N),
    softmaxed over the N points after dividing by ``temperature``; ``keypoints = H @ pts`` and
    ``keypoint_features = H @ F_obj``, so keypoints are convex combinations of the points.

    Presets:
        * official (default): 4 pre-norm blocks of cross-attention, self-attention and FFN 256,
          4 heads: 2,662,400 parameters at kpt 96, dim 256.
        * paper: the single post-norm step ``Q_ins = Norm(Q_cat + softmax(QK^T)V)``:
          ``num_blocks=1, norm_first=False, self_attention=False, ffn=False`` (``nn.MultiheadAttention``
          also scales by 1/sqrt(d/heads) and projects the output, which the formula leaves out).

    Official keys map as ``kpt_query -> queries`` and ``attn_layer.attn_blocks.<i>.X -> blocks.<i>.Y``
    with X -> Y: ``multihead_attn -> cross_attn``, ``self_attn -> self_attn``, ``norm1 -> norm_cross``,
    ``norm2 -> norm_self``, ``norm3 -> norm_ffn``, ``ffn.0 -> ffn.0``, ``ffn.3 -> ffn.2`` (the official
    FFN has a Dropout at index 2).
    """

    def __init__(
        self,
        kpt: int = 96,
        dim: int = 256,
        num_blocks: int = 4,
        heads: int = 4,
        ffn_dim: int = 256,
        temperature: float = 0.1,
        norm_first: bool = True,
        self_attention: bool = True,
        ffn: bool = True,
    ) -> None:
        super().__init__(kpt, dim)
        if num_blocks < 1:
            raise ValueError(f"num_blocks={num_blocks!r} must be >= 1")
        if temperature <= 0:
            raise ValueError(f"temperature={temperature!r} must be > 0")
        self.temperature = temperature
        self.queries = nn.Parameter(torch.empty(kpt, dim))
        nn.init.xavier_normal_(self.queries)
        self.blocks = nn.ModuleList(
            AttentionBlock(
                dim, heads, ffn_dim, cross_attention=True, self_attention=self_attention, ffn=ffn, norm_first=norm_first
            )
            for _ in range(num_blocks)
        )

    def forward(self, features: torch.Tensor, pts: torch.Tensor) -> dict[str, torch.Tensor]:
        self.check_inputs(features, pts)
        q = self.queries.unsqueeze(0).expand(features.shape[0], -1, -1)
        for block in self.blocks:
            q = block(q, features)
        cos = torch.bmm(q, features.transpose(1, 2)) / (
            q.norm(dim=-1, keepdim=True) * features.norm(dim=-1).unsqueeze(1) + 1e-7
        )
        heatmap = F.softmax(cos / self.temperature, dim=-1)  # (B, kpt, N)
        return {
            "heatmap": heatmap,
            "keypoints": torch.bmm(heatmap, pts),
            "keypoint_features": torch.bmm(heatmap, features),
            "queries": q,
        }


class FPSDetector(KeypointDetector):
    """Table 3's FPS baseline, with the parameter count of the IAKD it replaces.

    The paper: "we use FPS to sample the same number of keypoints and use their corresponding features
    in F_obj as Q_ins. For a fair comparison, we add extra MLPs to ensure that the number of parameters
    remain unchanged." It does not say where the MLPs sit.

    Chosen here: ``kpt`` keypoints by farthest point sampling on ``pts`` (PointNet++ CUDA semantics),
    ``heatmap`` the one-hot (B, kpt, N) selection, and the selected F_obj rows passed through a
    :class:`ResidualMLP` with ``num_blocks`` residual layers (``x <- x + W2 ReLU(W1 x)``) whose hidden
    width is computed from the parameter count of the detector it replaces (``matches``: IAKD, for any
    kpt/dim); the counts differ by at most ``num_blocks * (dim + 0.5)`` parameters, well under 1% for
    dim >= 32 (68 of 2,662,400 at the defaults). Both ``queries`` and
    ``keypoint_features`` are the MLP output, so the MLP is trained through GAFA and the heads.
    Keypoints are points of the cloud and get no gradient (FPS is not differentiable).
    """

    def __init__(
        self, kpt: int = 96, dim: int = 256, num_blocks: int = 4, matches: Callable[..., nn.Module] = IAKD
    ) -> None:
        """``num_blocks``: the MLP's residual layers; ``matches``: the detector whose parameter count the MLP
        matches, built as ``matches(kpt=kpt, dim=dim)`` (a class or a partial; Table 3: the IAKD it replaces,
        ``conf/model/detector/fps.yaml`` gives ``iakd.yaml``'s)."""
        super().__init__(kpt, dim)
        if num_blocks < 1:
            raise ValueError(f"num_blocks={num_blocks!r} must be >= 1")
        with torch.device("meta"):
            budget = count_parameters(matches(kpt=kpt, dim=dim))
        self.budget = budget
        self.mlp = ResidualMLP.for_budget(dim, budget, layers=num_blocks)

    def forward(self, features: torch.Tensor, pts: torch.Tensor) -> dict[str, torch.Tensor]:
        self.check_inputs(features, pts)
        idx = farthest_point_sample(pts, self.kpt)  # (B, kpt), no gradient
        B, N, _ = features.shape
        heatmap = torch.zeros(B, self.kpt, N, dtype=features.dtype, device=features.device)
        heatmap.scatter_(2, idx.unsqueeze(-1), 1.0)
        q = self.mlp(gather_points(features, idx))
        keypoints = gather_points(pts, idx)
        return {"heatmap": heatmap, "keypoints": keypoints, "keypoint_features": q, "queries": q}
