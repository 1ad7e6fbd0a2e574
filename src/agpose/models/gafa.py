"""Geometric-Aware Feature Aggregation (GAFA) and the GAFA ablations of Table 6.

Shapes at the boundary: keypoint features ``f`` (B, k, C), keypoints ``p`` (B, k, 3) (the caller
detaches them, as the official ``Net`` does), object features ``F_obj`` (B, N, C), centred points
``pts`` (B, N, 3) -> (B, k, C). Inside, ``fc_in`` and ``fuse_mlp`` are ``Conv1d`` + ``BatchNorm1d`` on
(B, C, k), exactly as in the official ``GAFA_block``, so that official weights load by renaming and
BatchNorm normalises over (B, k) per channel.

One official block (:class:`FullBlock`), with K neighbours of each keypoint in ``pts``:

* local stage: ``q = fc_in(f)``; ``alpha_ij = fc_delta(p_i - x_ij)``;
  ``g_ij = fc_delta_1([F_ij || alpha_ij])``; ``w_ij = softmax_j(cos(q_i, g_ij) / tau)`` with tau = 5;
  ``f <- ReLU(sum_j w_ij g_ij + f)``.
* global stage: ``e_i = fc_delta_abs(p_i) + mean_j fc_delta_l(p_i - p_j)`` (j over all keypoints, i
  included); ``fbar = mean_i f_i``; ``f <- ReLU(fuse_mlp([f || fbar || e]) + f)``;
  ``f <- ReLU(f + out_mlp(f))``.

:class:`GAFA` stacks one block per entry of ``K``: the official module two with K = [16, 32], the paper
one aggregation with K = 16.

**A variant is a block class** (the contract of :class:`GAFABlock`: constructed as ``block(dim=C, K=K,
**options)``, ``forward(f, p, F_obj, pts) -> (B, k, C)``), named by ``block._target_`` in its file of
``conf/model/gafa/``; nothing else needs to know its name. The Table 6 variants keep the parameter count of
``full`` within a few hundred parameters, because each removed stage is replaced by parts sized by
:func:`~agpose.models.layers.hidden_for_budget`:

* :class:`FullBlock` (``full``): local then global stage (the official block).
* :class:`LocalOnlyBlock` (``local``, w/o Global): the local stage, then a residual MLP with the global
  stage's parameter count.
* :class:`GlobalOnlyBlock` (``global``, w/o Local): a residual MLP with the local stage's parameter count,
  then the global stage.
* :class:`VanillaAttentionBlock` (``vanilla``, w/ vanilla attn): standard multi-head attention without
  positional embeddings in place of both geometric aggregations: each keypoint attends to the raw features
  of its K nearest points (pre-norm cross-attention + FFN), then the keypoints attend to each other (pre-norm
  self-attention + FFN). The FFN widths absorb the rest of each stage's parameter budget. The kNN selection
  is kept, so the variant isolates the aggregation operator rather than the neighbourhood.
* :class:`MLPBlock` (``none``, w/o GAFA): "we replace the GAFA with MLPs that have the same number of
  parameters": two residual MLPs (one per stage budget) on the keypoint features; points are not used.

Memory per block: the pairwise keypoint embedding is (B, k, k, 256) (about 377 MB in float32 for B=40,
k=96, per stored activation) and the neighbour features are (B, k, K, 256) (126 MB for B=40, K=32). The
mean over j of ``fc_delta_l`` is taken before its last ``Linear`` (which commutes with the mean), so one
(B, k, k, 256) tensor and k-fold of that layer's work are saved; the result equals the official
computation up to float rounding.

Official state-dict keys map by renaming the prefix ``GAFA.GAFA_blocks.<i>.`` to ``<ours>.blocks.<i>.``;
the sub-module names and Sequential indices are the official ones.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from agpose.models.layers import AttentionBlock, ResidualMLP, conv_mlp, count_parameters, hidden_for_budget, linear_mlp
from agpose.ops.points import gather_points, knn


# --------------------------------------------------------------------------------------------------
# building blocks (official names and Sequential indices)
# --------------------------------------------------------------------------------------------------
def _position_encoder(dim: int) -> nn.Sequential:
    return linear_mlp([3, 64, dim, dim])


def _local_modules(dim: int) -> dict[str, nn.Module]:
    """The official local-stage layers, in the official registration order."""
    return {
        "fc_in": nn.Sequential(nn.Conv1d(dim, dim, 1), nn.BatchNorm1d(dim), nn.ReLU(), nn.Conv1d(dim, dim, 1)),
        "fc_delta": _position_encoder(dim),
        "fc_delta_1": linear_mlp([2 * dim, dim, dim]),
    }


def _global_modules(dim: int) -> dict[str, nn.Module]:
    """The official global-stage layers, in the official registration order."""
    return {
        "fc_delta_l": _position_encoder(dim),
        "fc_delta_abs": _position_encoder(dim),
        "fuse_mlp": conv_mlp([3 * dim, dim, dim], bn=True, last_act=True),
        "out_mlp": linear_mlp([dim, dim, dim]),
    }


def _params_of(modules: dict[str, nn.Module] | nn.Module) -> int:
    mods = modules.values() if isinstance(modules, dict) else [modules]
    return sum(count_parameters(m) for m in mods)


def local_stage_params(dim: int) -> int:
    """Parameters of the official local stage (411,904 at dim 256)."""
    with torch.device("meta"):
        return _params_of(_local_modules(dim))


def global_stage_params(dim: int) -> int:
    """Parameters of the official global stage (560,640 at dim 256)."""
    with torch.device("meta"):
        return _params_of(_global_modules(dim))


def _sized_attention(dim: int, heads: int, budget: int, cross: bool) -> AttentionBlock:
    """Pre-norm attention + FFN block (no positional embedding) whose FFN width fills ``budget``."""
    with torch.device("meta"):
        probe = AttentionBlock(dim, heads, 1, cross_attention=cross, self_attention=not cross, ffn=False)
    fixed = count_parameters(probe) + 2 * dim  # + the FFN's LayerNorm
    ffn_dim = hidden_for_budget(dim, budget, layers=1, fixed=fixed)
    return AttentionBlock(dim, heads, ffn_dim, cross_attention=cross, self_attention=not cross, ffn=True)


# --------------------------------------------------------------------------------------------------
# the stages, registered on and run by a block
# --------------------------------------------------------------------------------------------------
def _add_local_stage(block: nn.Module, dim: int) -> None:
    for name, module in _local_modules(dim).items():
        block.add_module(name, module)


def _add_global_stage(block: nn.Module, dim: int) -> None:
    for name, module in _global_modules(dim).items():
        block.add_module(name, module)


def _local_stage(
    block: Any, f: torch.Tensor, p: torch.Tensor, knn_xyz: torch.Tensor, knn_feat: torch.Tensor, tau: float
) -> torch.Tensor:
    """Local stage: f (B,k,C), p (B,k,3), knn_xyz (B,k,K,3), knn_feat (B,k,K,C) -> (B,k,C)."""
    q = block.fc_in(f.transpose(1, 2)).transpose(1, 2)  # BN over (B, k) per channel
    alpha = block.fc_delta(p.unsqueeze(2) - knn_xyz)  # (B,k,K,C)
    g = block.fc_delta_1(torch.cat([knn_feat, alpha], dim=-1))  # (B,k,K,C)
    w = F.softmax(F.cosine_similarity(q.unsqueeze(2), g, dim=-1) / tau, dim=2)  # (B,k,K)
    return F.relu(torch.matmul(w.unsqueeze(2), g).squeeze(2) + f)


def _global_stage(block: Any, f: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Global stage: f (B,k,C), p (B,k,3) -> (B,k,C)."""
    k = p.shape[1]
    # mean_j fc_delta_l(p_i - p_j): the last Linear commutes with the mean over j.
    hidden = block.fc_delta_l[:-1](p.unsqueeze(2) - p.unsqueeze(1))  # (B,k,k,C)
    e = block.fc_delta_abs(p) + block.fc_delta_l[-1](hidden.mean(dim=2))  # (B,k,C)
    fbar = f.mean(dim=1, keepdim=True).expand(-1, k, -1)
    fused = block.fuse_mlp(torch.cat([f, fbar, e], dim=-1).transpose(1, 2)).transpose(1, 2)
    f = F.relu(fused + f)
    return F.relu(f + block.out_mlp(f))


# --------------------------------------------------------------------------------------------------
# the blocks (Table 6) and the module
# --------------------------------------------------------------------------------------------------
class GAFABlock(nn.Module):
    """The contract of a GAFA block, which a variant subclasses (or just follows).

    Constructed by :class:`GAFA` as ``block(dim=C, K=K)`` (further options come from the block's config
    node, ``block: {_target_: ..., _partial_: true, option: value}``). ``forward(f, p, F_obj, pts)``: keypoint
    features ``f`` (B, k, C), keypoints ``p`` (B, k, 3) (detached), object features ``F_obj`` (B, N, C) and
    centred points ``pts`` (B, N, 3) -> new keypoint features (B, k, C). ``uses_neighbours``: whether the
    block reads ``F_obj`` / ``pts`` (their gradients are checked by the tests); :meth:`neighbours` gives the
    ``K`` nearest points of each keypoint, nearest first, as the official block selects them.
    """

    uses_neighbours = True

    def __init__(self, dim: int, K: int) -> None:
        super().__init__()
        self.dim, self.K = dim, K

    def neighbours(self, p: torch.Tensor, F_obj: torch.Tensor, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``K`` nearest points of each keypoint: their xyz (B, k, K, 3) and features (B, k, K, C)."""
        idx = knn(p, pts, self.K).idx  # (B,k,K)
        return gather_points(pts, idx), gather_points(F_obj, idx)


class FullBlock(GAFABlock):
    """The official ``GAFA_block`` (Table 6 'Full'): the local, then the global stage, under the official layer
    names (``fc_in``, ``fc_delta``, ``fc_delta_1``, ``fc_delta_l``, ``fc_delta_abs``, ``fuse_mlp``,
    ``out_mlp``). ``tau``: temperature dividing the local stage's cosine similarity (official 5.0)."""

    # the official layers, registered under their names by the stages
    fc_in: nn.Sequential
    fc_delta: nn.Sequential
    fc_delta_1: nn.Sequential
    fc_delta_l: nn.Sequential
    fc_delta_abs: nn.Sequential
    fuse_mlp: nn.Sequential
    out_mlp: nn.Sequential

    def __init__(self, dim: int, K: int, tau: float = 5.0) -> None:
        super().__init__(dim, K)
        if tau <= 0:
            raise ValueError(f"tau={tau!r} must be > 0")
        self.tau = tau
        _add_local_stage(self, dim)
        _add_global_stage(self, dim)

    def forward(self, f: torch.Tensor, p: torch.Tensor, F_obj: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
        f = _local_stage(self, f, p, *self.neighbours(p, F_obj, pts), self.tau)
        return _global_stage(self, f, p)


class LocalOnlyBlock(GAFABlock):
    """Table 6 'w/o Global': the local stage, then ``global_mlp``, a residual MLP with the global stage's
    parameter count."""

    def __init__(self, dim: int, K: int, tau: float = 5.0) -> None:
        super().__init__(dim, K)
        self.tau = tau
        _add_local_stage(self, dim)
        self.global_mlp = ResidualMLP.for_budget(dim, global_stage_params(dim), out_relu=True)

    def forward(self, f: torch.Tensor, p: torch.Tensor, F_obj: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
        f = _local_stage(self, f, p, *self.neighbours(p, F_obj, pts), self.tau)
        out: torch.Tensor = self.global_mlp(f)
        return out


class GlobalOnlyBlock(GAFABlock):
    """Table 6 'w/o Local': ``local_mlp``, a residual MLP with the local stage's parameter count, then the
    global stage (the points are not read)."""

    uses_neighbours = False

    def __init__(self, dim: int, K: int) -> None:
        super().__init__(dim, K)
        self.local_mlp = ResidualMLP.for_budget(dim, local_stage_params(dim), out_relu=True)
        _add_global_stage(self, dim)

    def forward(self, f: torch.Tensor, p: torch.Tensor, F_obj: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
        return _global_stage(self, self.local_mlp(f), p)


class VanillaAttentionBlock(GAFABlock):
    """Table 6 'w/ vanilla attn': ``local_attn`` (each keypoint attends to its K neighbours' raw features),
    then ``global_attn`` (the keypoints attend to each other); pre-norm attention + FFN blocks without
    positional embeddings, the FFN widths filling each stage's parameter count. ``heads`` must divide ``dim``."""

    def __init__(self, dim: int, K: int, heads: int = 4) -> None:
        super().__init__(dim, K)
        if dim % heads != 0:
            raise ValueError(f"dim={dim} must be divisible by heads={heads} for the vanilla attention block")
        self.local_attn = _sized_attention(dim, heads, local_stage_params(dim), cross=True)
        self.global_attn = _sized_attention(dim, heads, global_stage_params(dim), cross=False)

    def forward(self, f: torch.Tensor, p: torch.Tensor, F_obj: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
        B, k, C = f.shape
        knn_feat = self.neighbours(p, F_obj, pts)[1]
        f = self.local_attn(f.reshape(B * k, 1, C), knn_feat.reshape(B * k, self.K, C)).reshape(B, k, C)
        out: torch.Tensor = self.global_attn(f)
        return out


class MLPBlock(GAFABlock):
    """Table 6 'w/o GAFA': ``local_mlp`` and ``global_mlp``, residual MLPs with the two stages' parameter
    counts, on the keypoint features alone."""

    uses_neighbours = False

    def __init__(self, dim: int, K: int) -> None:
        super().__init__(dim, K)
        self.local_mlp = ResidualMLP.for_budget(dim, local_stage_params(dim), out_relu=True)
        self.global_mlp = ResidualMLP.for_budget(dim, global_stage_params(dim), out_relu=True)

    def forward(self, f: torch.Tensor, p: torch.Tensor, F_obj: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.global_mlp(self.local_mlp(f))
        return out


def _check_K(K: object, num_points: int | None = None) -> list[int]:
    """``K`` (an int or a non-empty sequence of ints >= 1) as a list of neighbour counts; with
    ``num_points`` (N) also checks that none exceeds it. The models' only check of ``K``: the GAFA
    constructor calls it on the config, its forward with N."""
    if isinstance(K, int) and not isinstance(K, bool):
        values: list[object] = [K]
    elif isinstance(K, Iterable) and not isinstance(K, (str, bytes, dict)):
        values = list(K)  # list, tuple, omegaconf ListConfig
    else:
        values = []
    counts = [int(v) for v in values if isinstance(v, int) and not isinstance(v, bool)]
    if not values or len(counts) != len(values):
        raise ValueError(f"K={K!r}: expected a positive int or a non-empty list of positive ints")
    if min(counts) < 1:
        raise ValueError(f"K={K!r}: every neighbour count must be >= 1")
    if num_points is not None and max(counts) > num_points:
        raise ValueError(f"K={K!r} is larger than the number of points N={num_points}")
    return counts


class GAFA(nn.Module):
    """Geometric-Aware Feature Aggregation: one block per entry of ``K``.

    Args:
        block: the block class (or a partial with its options): :class:`FullBlock` (default) or a Table 6
            variant, any class with :class:`GAFABlock`'s contract.
        dim: feature width C (256).
        K: neighbours per keypoint; an int gives one block (the paper, K=16), a list one block per entry
            (the official code, [16, 32]).

    Forward: ``f`` (B, k, C), ``p`` (B, k, 3) (detached by the caller), ``F_obj`` (B, N, C),
    ``pts`` (B, N, 3) -> (B, k, C). ``K`` is checked against ``N`` on every forward, whatever the block,
    so an ablation fails on exactly the configs the full model fails on.

    Example:
        >>> gafa = GAFA(FullBlock, dim=256, K=[16, 32])
        >>> sum(p.numel() for p in gafa.parameters())
        1945088
    """

    def __init__(
        self, block: Callable[..., nn.Module] = FullBlock, dim: int = 256, K: int | Sequence[int] = 16
    ) -> None:
        super().__init__()
        if not isinstance(dim, int) or dim < 1:
            raise ValueError(f"dim={dim!r} must be a positive int")
        self.dim = dim
        self.K = _check_K(K)
        self.blocks = nn.ModuleList(block(dim=dim, K=k) for k in self.K)

    def forward(self, f: torch.Tensor, p: torch.Tensor, F_obj: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
        _check_inputs(f, p, F_obj, pts, self.dim)
        _check_K(self.K, num_points=pts.shape[1])
        for block in self.blocks:
            f = block(f, p, F_obj, pts)
        return f


def _check_inputs(f: torch.Tensor, p: torch.Tensor, F_obj: torch.Tensor, pts: torch.Tensor, dim: int) -> None:
    if f.dim() != 3 or f.shape[-1] != dim:
        raise ValueError(f"f: expected (B, k, {dim}), got {tuple(f.shape)}")
    B, k, _ = f.shape
    if p.shape != (B, k, 3):
        raise ValueError(f"p: expected {(B, k, 3)}, got {tuple(p.shape)}")
    if F_obj.dim() != 3 or F_obj.shape[0] != B or F_obj.shape[-1] != dim:
        raise ValueError(f"F_obj: expected (B={B}, N, {dim}), got {tuple(F_obj.shape)}")
    if pts.shape != (B, F_obj.shape[1], 3):
        raise ValueError(f"pts: expected {(B, F_obj.shape[1], 3)}, got {tuple(pts.shape)}")
