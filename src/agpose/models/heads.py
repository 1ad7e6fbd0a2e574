"""Output heads on the keypoint features: NOCS coordinates, pose/size, and the point-cloud reconstructor.

All heads take per-keypoint features ``(B, k, dim)`` (point-major, as at every module boundary) and use
``(B, C, k)`` inside (Conv1d MLPs). Category ids are 0-based.

Submodule names mirror the official ``model/Net_modules.py``, so that a released checkpoint
(``Net.state_dict()``) maps key by key:

* ``nocs_predictor.*`` -> :class:`BinnedNOCSHead`: identical names (``nocs_mlp.{0..7}``,
  ``atten_mlp.{0,2,4}``, ``self_attn_layer.attn_blocks.{i}.self_attn.{in_proj_weight, in_proj_bias,
  out_proj.weight, out_proj.bias}``), except inside each attention block ``norm1 -> norm_self``,
  ``norm2 -> norm_ffn`` and ``ffn.3 -> ffn.2`` (the official FFN has a Dropout at index 2).
  The bin centres are a constant, not a state-dict entry.
* ``estimator.*`` -> :class:`PoseSizeEstimator`: identical names.
* ``reconstructor.*`` -> :class:`Reconstructor`: identical names.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from agpose.models.layers import AttentionBlock, conv_mlp, linear_mlp
from agpose.models.rotation import ortho6d_to_matrix

__all__ = ["BinnedNOCSHead", "MLPNOCSHead", "PoseSizeEstimator", "Reconstructor"]


def _check_points(name: str, x: torch.Tensor, last: int, batch: int | None = None, k: int | None = None) -> None:
    ok = x.dim() == 3 and x.shape[-1] == last
    ok = ok and (batch is None or x.shape[0] == batch) and (k is None or x.shape[1] == k)
    if not ok:
        want = f"({batch if batch is not None else 'B'}, {k if k is not None else 'k'}, {last})"
        raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")


def _check_category(category: torch.Tensor, batch: int, num_categories: int) -> torch.Tensor:
    if not isinstance(category, torch.Tensor) or category.dtype not in (torch.long, torch.int32, torch.int64):
        raise ValueError(f"category must be an integer tensor of shape ({batch},), got {category!r}")
    category = category.reshape(-1) if category.dim() == 2 and category.shape[1] == 1 else category
    if category.shape != (batch,):
        raise ValueError(f"category must have shape ({batch},), got {tuple(category.shape)}")
    if batch:
        lo, hi = int(category.min()), int(category.max())
        if lo < 0 or hi >= num_categories:
            bad = lo if lo < 0 else hi
            raise ValueError(f"category id {bad} out of range [0, {num_categories - 1}] (ids are 0-based)")
    return category.long()


class _SelfAttnLayer(nn.Module):
    """Stack of self-attention + FFN pre-norm blocks; holds them as ``attn_blocks`` like the official."""

    def __init__(self, dim: int, heads: int, ffn_dim: int, blocks: int):
        super().__init__()
        self.attn_blocks = nn.ModuleList(
            AttentionBlock(dim, heads, ffn_dim, cross_attention=False, self_attention=True, ffn=True, norm_first=True)
            for _ in range(blocks)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for block in self.attn_blocks:
            x = block(x)
        return x


class BinnedNOCSHead(nn.Module):
    """Official NOCS predictor (``NOCS_Predictor``): per-category 64-bin soft-argmax per coordinate.

    ``nocs_mlp`` (Conv1d 256-512-512-256 with BN, no final ReLU), ``attn_blocks`` pre-norm
    self-attention + FFN blocks, ``atten_mlp`` (Conv1d 256-512-512 with ReLU, then to
    ``num_categories * 3 * bins``). The output channels are laid out category-major, then coordinate,
    then bin; the sample's own category block is selected, a softmax is taken over the bins and the
    expectation over the bin centres ``-0.5 + (j + 0.5) / bins`` gives a coordinate strictly inside
    (-0.5, 0.5). The centres are a constant (non-persistent buffer, not in the state dict).

    Forward: ``f (B, k, dim)``, ``category (B,)`` 0-based -> ``nocs (B, k, 3)``.
    """

    def __init__(
        self,
        dim: int = 256,
        num_categories: int = 6,
        bins: int = 64,
        heads: int = 4,
        ffn_dim: int = 256,
        attn_blocks: int = 2,
    ):
        super().__init__()
        self.dim, self.num_categories, self.bins = dim, num_categories, bins
        self.nocs_mlp = conv_mlp([dim, 512, 512, dim], bn=True)
        self.self_attn_layer = _SelfAttnLayer(dim, heads, ffn_dim, attn_blocks)
        self.atten_mlp = conv_mlp([dim, 512, 512, num_categories * 3 * bins])
        centres = -0.5 + (torch.arange(bins, dtype=torch.float64) + 0.5) / bins
        self.register_buffer("bin_centres", centres.to(torch.get_default_dtype()), persistent=False)

    def forward(self, f: torch.Tensor, category: torch.Tensor) -> torch.Tensor:
        _check_points("f", f, self.dim)
        b, k, _ = f.shape
        category = _check_category(category, b, self.num_categories)
        x = self.nocs_mlp(f.transpose(1, 2)).transpose(1, 2)
        x = self.self_attn_layer(x)
        logits = self.atten_mlp(x.transpose(1, 2))  # (B, cat*3*bins, k)
        logits = logits.view(b, self.num_categories, 3, self.bins, k)
        logits = logits[torch.arange(b, device=f.device), category]  # (B, 3, bins, k)
        prob = F.softmax(logits, dim=2)
        return torch.einsum("bcjk,j->bkc", prob, self.bin_centres.to(prob.dtype))


class MLPNOCSHead(nn.Module):
    """The paper's NOCS head, ``P_nocs = MLP(Q)`` "following DPDN": a shared point-wise MLP.

    Conv1d ``dim -> hidden[0] -> ... -> 3 * num_categories`` (``per_category``; the sample's own
    3 outputs are selected by its id, layout category-major) or ``-> 3`` shared by all categories.
    ReLU between layers, no BatchNorm, no output activation (plain regression).
    The paper gives no widths; ``hidden=(256, 128)`` is our choice (a funnel from the 256-d keypoint
    feature, about 100k parameters), not a published value.

    Forward: ``f (B, k, dim)``, ``category (B,)`` 0-based -> ``nocs (B, k, 3)``.
    """

    def __init__(
        self, dim: int = 256, hidden: Sequence[int] = (256, 128), num_categories: int = 6, per_category: bool = True
    ):
        super().__init__()
        self.dim, self.num_categories, self.per_category = dim, num_categories, per_category
        out = 3 * num_categories if per_category else 3
        self.mlp = conv_mlp([dim, *hidden, out])

    def forward(self, f: torch.Tensor, category: torch.Tensor) -> torch.Tensor:
        _check_points("f", f, self.dim)
        b, k, _ = f.shape
        category = _check_category(category, b, self.num_categories)
        y: torch.Tensor = self.mlp(f.transpose(1, 2))  # (B, out, k)
        if self.per_category:
            y = y.view(b, self.num_categories, 3, k)[torch.arange(b, device=f.device), category]
        return y.transpose(1, 2)


class PoseSizeEstimator(nn.Module):
    """Official DPDN-style pose/size regressor (``PoseSizeEstimator``, no BatchNorm).

    ``pts_mlp1(P_kpt)`` and ``pts_mlp2(P_nocs)`` (Conv1d 3-32-64, ReLU), concatenated as
    ``[pts_mlp1(P_kpt) | f | pts_mlp2(P_nocs)]`` (64 + dim + 64), ``pose_mlp1`` (-> 512 -> 256),
    concatenation with its mean over keypoints, ``pose_mlp2`` (-> 512 -> 512, then average pool) and
    three Linear heads 512-512-256-{6, 3, 3}. The 6 rotation outputs go through
    :func:`~agpose.models.rotation.ortho6d_to_matrix` (y-first).

    Forward: ``kpts (B, k, 3)`` (centred camera-frame keypoints), ``nocs (B, k, 3)``,
    ``f (B, k, dim)`` -> ``R (B, 3, 3)``, ``t (B, 3)``, ``s (B, 3)``. ``t`` is a residual: the caller
    adds the point-cloud centroid. ``s`` is the metric box size, unconstrained. The caller passes
    ``nocs.detach()`` (as the official model does) so the pose loss does not train the NOCS head;
    the keypoints are passed live.
    """

    def __init__(self, dim: int = 256):
        super().__init__()
        self.dim = dim
        self.pts_mlp1 = conv_mlp([3, 32, 64], last_act=True)
        self.pts_mlp2 = conv_mlp([3, 32, 64], last_act=True)
        self.pose_mlp1 = conv_mlp([64 + dim + 64, 512, 256], last_act=True)
        self.pose_mlp2 = nn.Sequential(*conv_mlp([512, 512, 512], last_act=True), nn.AdaptiveAvgPool1d(1))
        self.rotation_estimator = linear_mlp([512, 512, 256, 6])
        self.translation_estimator = linear_mlp([512, 512, 256, 3])
        self.size_estimator = linear_mlp([512, 512, 256, 3])

    def forward(
        self, kpts: torch.Tensor, nocs: torch.Tensor, f: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        _check_points("kpts", kpts, 3)
        b, k, _ = kpts.shape
        _check_points("nocs", nocs, 3, b, k)
        _check_points("f", f, self.dim, b, k)
        feat = torch.cat(
            [self.pts_mlp1(kpts.transpose(1, 2)), f.transpose(1, 2), self.pts_mlp2(nocs.transpose(1, 2))], dim=1
        )
        feat = self.pose_mlp1(feat)  # (B, 256, k)
        feat = torch.cat([feat, feat.mean(dim=2, keepdim=True).expand_as(feat)], dim=1)
        g = self.pose_mlp2(feat).squeeze(2)  # (B, 512)
        R = ortho6d_to_matrix(self.rotation_estimator(g))
        return R, self.translation_estimator(g), self.size_estimator(g)


class Reconstructor(nn.Module):
    """Official keypoint-based point-cloud reconstructor (extended version; not in the CVPR paper).

    ``pos_enc(P_kpt)`` (Conv1d 3-64-128-dim) plus ``mlp(f)`` (dim-dim-dim) averaged over keypoints give
    a global code ``g``; ``shape_decoder([g | mlp(f)])`` (2dim-512-512-3n) predicts ``n`` offsets per
    keypoint. Outputs are keypoint-major: rows ``n*i .. n*i + n-1`` belong to keypoint ``i``.
    The keypoints are not detached by the caller, so the reconstruction loss also moves them.

    Forward: ``kpts (B, k, 3)``, ``f (B, k, dim)`` -> ``points (B, k*n, 3)`` (= offsets + repeated
    keypoints), ``offsets (B, k*n, 3)``.
    """

    def __init__(self, dim: int = 256, points_per_keypoint: int = 10):
        super().__init__()
        self.dim, self.points_per_keypoint = dim, points_per_keypoint
        self.pos_enc = conv_mlp([3, 64, 128, dim])
        self.mlp = conv_mlp([dim, dim, dim])
        self.shape_decoder = conv_mlp([2 * dim, 512, 512, 3 * points_per_keypoint])

    def forward(self, kpts: torch.Tensor, f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        _check_points("kpts", kpts, 3)
        b, k, _ = kpts.shape
        _check_points("f", f, self.dim, b, k)
        n = self.points_per_keypoint
        pos = self.pos_enc(kpts.transpose(1, 2))
        feat = self.mlp(f.transpose(1, 2))
        g = (pos + feat).mean(dim=2, keepdim=True)
        delta = self.shape_decoder(torch.cat([g.expand(-1, -1, k), feat], dim=1))  # (B, 3n, k)
        offsets = delta.transpose(1, 2).reshape(b, k * n, 3)
        points = offsets + kpts.repeat_interleave(n, dim=1)
        return points, offsets
