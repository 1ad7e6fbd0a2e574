"""Geometric-Aware Feature Aggregation (GAFA) and the GAFA ablations of Table 6.

Shapes at the boundary: keypoint features ``f`` (B, k, C), keypoints ``p`` (B, k, 3) (the caller
detaches them, as the official ``Net`` does), object features ``F_obj`` (B, N, C), centred points
``pts`` (B, N, 3) -> (B, k, C). Inside, ``fc_in`` and ``fuse_mlp`` are ``Conv1d`` + ``BatchNorm1d`` on
(B, C, k), exactly as in the official ``GAFA_block``, so that official weights load by renaming and
BatchNorm normalises over (B, k) per channel.

One official block (``variant="full"``), with K neighbours of each keypoint in ``pts``:

* local stage: ``q = fc_in(f)``; ``alpha_ij = fc_delta(p_i - x_ij)``;
  ``g_ij = fc_delta_1([F_ij || alpha_ij])``; ``w_ij = softmax_j(cos(q_i, g_ij) / tau)`` with tau = 5;
  ``f <- ReLU(sum_j w_ij g_ij + f)``.
* global stage: ``e_i = fc_delta_abs(p_i) + mean_j fc_delta_l(p_i - p_j)`` (j over all keypoints, i
  included); ``fbar = mean_i f_i``; ``f <- ReLU(fuse_mlp([f || fbar || e]) + f)``;
  ``f <- ReLU(f + out_mlp(f))``.

The official module stacks two blocks with K = [16, 32]; the paper reports one aggregation with K = 16.
``K`` here is an int (one block) or a list (one block per entry).

Variants (Table 6; every one keeps the parameter count of ``full`` within a few hundred parameters,
because each removed stage is replaced by parts sized by :func:`~agpose.models.layers.hidden_for_budget`):

* ``full``: local then global stage (the official block).
* ``local`` (w/o Global): the local stage, then a residual MLP with the global stage's parameter count.
* ``global`` (w/o Local): a residual MLP with the local stage's parameter count, then the global stage.
* ``vanilla`` (w/ vanilla attn): standard multi-head attention without positional embeddings in place
  of both geometric aggregations: each keypoint attends to the raw features of its K nearest points
  (pre-norm cross-attention + FFN), then the keypoints attend to each other (pre-norm self-attention +
  FFN). The FFN widths absorb the rest of each stage's parameter budget. The kNN selection is kept, so
  the variant isolates the aggregation operator rather than the neighbourhood.
* ``none`` (w/o GAFA): "we replace the GAFA with MLPs that have the same number of parameters": per
  block two residual MLPs (one per stage budget) on the keypoint features; points are not used.

Memory per block: the pairwise keypoint embedding is (B, k, k, 256) (about 377 MB in float32 for B=40,
k=96, per stored activation) and the neighbour features are (B, k, K, 256) (126 MB for B=40, K=32). The
mean over j of ``fc_delta_l`` is taken before its last ``Linear`` (which commutes with the mean), so one
(B, k, k, 256) tensor and k-fold of that layer's work are saved; the result equals the official
computation up to float rounding.

Official state-dict keys map by renaming the prefix ``GAFA.GAFA_blocks.<i>.`` to ``<ours>.blocks.<i>.``;
the sub-module names and Sequential indices are the official ones.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from agpose.models.layers import AttentionBlock, ResidualMLP, conv_mlp, count_parameters, hidden_for_budget, linear_mlp
from agpose.ops.points import gather_points, knn

VARIANTS = ("full", "local", "global", "vanilla", "none")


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
# one block and the module
# --------------------------------------------------------------------------------------------------
class GAFABlock(nn.Module):
    """One GAFA block (or its ablation) with ``K`` neighbours; see the module docstring.

    ``full`` holds the official layers under the official names (``fc_in``, ``fc_delta``,
    ``fc_delta_1``, ``fc_delta_l``, ``fc_delta_abs``, ``fuse_mlp``, ``out_mlp``). A stage an ablation
    removes is replaced by ``local_mlp`` / ``global_mlp`` (residual MLPs) or ``local_attn`` /
    ``global_attn`` (vanilla attention), each sized to the removed stage's parameter count.
    """

    # the official layers, registered under their names by __init__ (those of the variant's stages)
    fc_in: nn.Sequential
    fc_delta: nn.Sequential
    fc_delta_1: nn.Sequential
    fc_delta_l: nn.Sequential
    fc_delta_abs: nn.Sequential
    fuse_mlp: nn.Sequential
    out_mlp: nn.Sequential

    def __init__(self, variant: str, dim: int, K: int, heads: int = 4, tau: float = 5.0) -> None:
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError(f"variant={variant!r}; allowed: {VARIANTS}")
        self.variant, self.K, self.tau = variant, K, tau
        if variant in ("full", "local"):
            for name, module in _local_modules(dim).items():
                self.add_module(name, module)
        elif variant in ("global", "none"):
            self.local_mlp = ResidualMLP.for_budget(dim, local_stage_params(dim), out_relu=True)
        else:
            self.local_attn = _sized_attention(dim, heads, local_stage_params(dim), cross=True)
        if variant in ("full", "global"):
            for name, module in _global_modules(dim).items():
                self.add_module(name, module)
        elif variant in ("local", "none"):
            self.global_mlp = ResidualMLP.for_budget(dim, global_stage_params(dim), out_relu=True)
        else:
            self.global_attn = _sized_attention(dim, heads, global_stage_params(dim), cross=False)

    @property
    def uses_neighbours(self) -> bool:
        return self.variant in ("full", "local", "vanilla")

    def _local(self, f: torch.Tensor, p: torch.Tensor, knn_xyz: torch.Tensor, knn_feat: torch.Tensor) -> torch.Tensor:
        """Local stage: f (B,k,C), p (B,k,3), knn_xyz (B,k,K,3), knn_feat (B,k,K,C) -> (B,k,C)."""
        q = self.fc_in(f.transpose(1, 2)).transpose(1, 2)  # BN over (B, k) per channel
        alpha = self.fc_delta(p.unsqueeze(2) - knn_xyz)  # (B,k,K,C)
        g = self.fc_delta_1(torch.cat([knn_feat, alpha], dim=-1))  # (B,k,K,C)
        w = F.softmax(F.cosine_similarity(q.unsqueeze(2), g, dim=-1) / self.tau, dim=2)  # (B,k,K)
        return F.relu(torch.matmul(w.unsqueeze(2), g).squeeze(2) + f)

    def _global(self, f: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """Global stage: f (B,k,C), p (B,k,3) -> (B,k,C)."""
        k = p.shape[1]
        # mean_j fc_delta_l(p_i - p_j): the last Linear commutes with the mean over j.
        hidden = self.fc_delta_l[:-1](p.unsqueeze(2) - p.unsqueeze(1))  # (B,k,k,C)
        e = self.fc_delta_abs(p) + self.fc_delta_l[-1](hidden.mean(dim=2))  # (B,k,C)
        fbar = f.mean(dim=1, keepdim=True).expand(-1, k, -1)
        fused = self.fuse_mlp(torch.cat([f, fbar, e], dim=-1).transpose(1, 2)).transpose(1, 2)
        f = F.relu(fused + f)
        return F.relu(f + self.out_mlp(f))

    def forward(self, f: torch.Tensor, p: torch.Tensor, F_obj: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
        """f (B,k,C), p (B,k,3), F_obj (B,N,C), pts (B,N,3) -> (B,k,C)."""
        if self.uses_neighbours:
            idx = knn(p, pts, self.K)[1]  # (B,k,K), nearest first, as the official block selects them
            knn_feat = gather_points(F_obj, idx)
        if self.variant in ("full", "local"):
            f = self._local(f, p, gather_points(pts, idx), knn_feat)
        elif self.variant == "vanilla":  # each keypoint attends to its K neighbours' raw features
            B, k, C = f.shape
            f = self.local_attn(f.reshape(B * k, 1, C), knn_feat.reshape(B * k, self.K, C)).reshape(B, k, C)
        else:
            f = self.local_mlp(f)
        if self.variant in ("full", "global"):
            f = self._global(f, p)
        elif self.variant == "vanilla":  # keypoints attend to each other
            f = self.global_attn(f)
        else:
            f = self.global_mlp(f)
        return f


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
    """Geometric-Aware Feature Aggregation: one :class:`GAFABlock` per entry of ``K``.

    Args:
        variant: one of ``full``, ``local``, ``global``, ``vanilla``, ``none`` (Table 6).
        dim: feature width C (256).
        K: neighbours per keypoint; an int gives one block (the paper, K=16), a list one block per entry
            (the official code, [16, 32]).
        heads: attention heads of the ``vanilla`` variant.
        tau: temperature dividing the cosine similarity of the local stage (official 5.0).

    Forward: ``f`` (B, k, C), ``p`` (B, k, 3) (detached by the caller), ``F_obj`` (B, N, C),
    ``pts`` (B, N, 3) -> (B, k, C). ``K`` is checked against ``N`` on every forward, whatever the variant,
    so an ablation fails on exactly the configs the full model fails on.

    Example:
        >>> gafa = GAFA("full", dim=256, K=[16, 32])
        >>> sum(p.numel() for p in gafa.parameters())
        1945088
    """

    def __init__(
        self, variant: str = "full", dim: int = 256, K: int | Sequence[int] = 16, heads: int = 4, tau: float = 5.0
    ) -> None:
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError(f"variant={variant!r}; allowed: {', '.join(VARIANTS)}")
        if not isinstance(dim, int) or dim < 1:
            raise ValueError(f"dim={dim!r} must be a positive int")
        if tau <= 0:
            raise ValueError(f"tau={tau!r} must be > 0")
        if variant == "vanilla" and dim % heads != 0:
            raise ValueError(f"dim={dim} must be divisible by heads={heads} for variant='vanilla'")
        self.variant, self.dim = variant, dim
        self.K = _check_K(K)
        self.blocks = nn.ModuleList(GAFABlock(variant, dim, k, heads, tau) for k in self.K)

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
