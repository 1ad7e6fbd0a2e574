"""Building blocks shared by several model files.

* :func:`count_parameters`, :func:`hidden_for_budget`: parameter counting and the width that fills a
  parameter budget (the parameter-matched FPS detector and GAFA ablations).
* :func:`linear_mlp`, :func:`conv_mlp`: plain MLPs on (..., C) and (B, C, k), laid out as the official
  ``nn.Sequential`` s (layer, [BatchNorm1d], ReLU, layer, ...), so that official state-dict indices map.
* :class:`ResidualMLP`: stacked residual MLPs (FPS detector, GAFA ablations).
* :class:`AttentionBlock`: the transformer block of IAKD, the binned NOCS head and the vanilla GAFA.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn


# --------------------------------------------------------------------------------------------------
# parameter counting
# --------------------------------------------------------------------------------------------------
def count_parameters(module: nn.Module) -> int:
    """Number of parameter elements of ``module`` (shared parameters counted once)."""
    return sum(p.numel() for p in module.parameters())


def hidden_for_budget(dim: int, budget: int, layers: int = 1, fixed: int = 0) -> int:
    """Hidden width ``h`` so that ``layers`` residual MLPs ``Linear(dim,h), ReLU, Linear(h,dim)`` plus
    ``fixed`` other parameters come closest to ``budget`` parameters.

    One such MLP has ``h * (2 * dim + 1) + dim`` parameters, so the rounding error is at most
    ``layers * (dim + 0.5)`` parameters. Raises ``ValueError`` when the budget cannot hold ``h >= 1``.
    """
    per_unit = layers * (2 * dim + 1)
    free = budget - fixed - layers * dim
    hidden = round(free / per_unit)
    if hidden < 1:
        raise ValueError(
            f"parameter budget {budget} (fixed part {fixed}) is too small for {layers} residual MLP(s) of dim {dim}"
        )
    return int(hidden)


# --------------------------------------------------------------------------------------------------
# MLPs
# --------------------------------------------------------------------------------------------------
def linear_mlp(widths: Sequence[int]) -> nn.Sequential:
    """``Linear(w0, w1), ReLU, Linear(w1, w2), ...`` on (..., w0) -> (..., w[-1]); no final ReLU."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(widths) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def conv_mlp(widths: Sequence[int], bn: bool = False, last_act: bool = False) -> nn.Sequential:
    """Point-wise ``Conv1d(w0, w1, 1), [BatchNorm1d], ReLU, ...`` on (B, w0, k) -> (B, w[-1], k).

    With ``bn`` every conv (the last included) is followed by a BatchNorm1d; the last ReLU only with
    ``last_act``.
    """
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        layers.append(nn.Conv1d(a, b, 1))
        is_last = i == len(widths) - 2
        if bn:
            layers.append(nn.BatchNorm1d(b))
        if not is_last or last_act:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class ResidualMLP(nn.Module):
    """``layers`` residual MLPs ``x <- x + Linear(h, dim)(ReLU(Linear(dim, h)(x)))`` on (..., dim).

    With ``out_relu`` each residual sum is followed by a ReLU, the form of the official ``out_mlp``
    step ``f <- ReLU(f + out_mlp(f))``.
    """

    def __init__(self, dim: int, hidden: int, layers: int = 1, out_relu: bool = False) -> None:
        super().__init__()
        if layers < 1 or hidden < 1:
            raise ValueError(f"ResidualMLP needs layers >= 1 and hidden >= 1, got {layers}, {hidden}")
        self.out_relu = out_relu
        self.layers = nn.ModuleList(linear_mlp([dim, hidden, dim]) for _ in range(layers))

    @classmethod
    def for_budget(cls, dim: int, budget: int, layers: int = 1, out_relu: bool = False) -> ResidualMLP:
        """The ResidualMLP whose parameter count is closest to ``budget``."""
        return cls(dim, hidden_for_budget(dim, budget, layers), layers, out_relu)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            x = x + layer(x)
            if self.out_relu:
                x = F.relu(x)
        return x


# --------------------------------------------------------------------------------------------------
# attention
# --------------------------------------------------------------------------------------------------
class AttentionBlock(nn.Module):
    """One transformer block on a set of queries: IAKD (cross + self + FFN), the binned NOCS head
    (self + FFN) and the ``vanilla`` GAFA ablation.

    Order: cross-attention to ``context`` (if ``cross_attention``), self-attention (if
    ``self_attention``), feed-forward ``Linear(dim, ffn_dim), ReLU, Linear(ffn_dim, dim)`` (if ``ffn``).
    Each sub-layer is residual. With ``norm_first`` the LayerNorm is applied to the sub-layer input
    (keys and values of the cross-attention are the raw ``context``); otherwise after the residual sum.

    Official code: ``AttnBlock`` / ``SelfAttnBlock`` in ``model/Net_modules.py`` are *pre-norm* blocks
    (``q <- q + Attn(LN(q), ...)``) with dropout 0 and no final LayerNorm. The CVPR text writes one
    *post-norm* cross-attention step, ``Q_ins = Norm(Q_cat + softmax(QK^T) V)``; ``norm_first=False`` with
    ``self_attention=False, ffn=False`` gives exactly that form.

    Shapes: ``query`` (B, M, dim), ``context`` (B, N, dim) -> (B, M, dim).
    """

    def __init__(
        self,
        dim: int = 256,
        heads: int = 4,
        ffn_dim: int = 256,
        cross_attention: bool = True,
        self_attention: bool = True,
        ffn: bool = True,
        norm_first: bool = True,
    ) -> None:
        super().__init__()
        if not (cross_attention or self_attention or ffn):
            raise ValueError("AttentionBlock needs at least one of cross_attention, self_attention, ffn")
        if dim % heads != 0:
            raise ValueError(f"dim={dim} must be divisible by heads={heads}")
        self.norm_first = norm_first
        self.cross_attn = nn.MultiheadAttention(dim, heads, batch_first=True) if cross_attention else None
        self.norm_cross = nn.LayerNorm(dim) if cross_attention else None
        self.self_attn = nn.MultiheadAttention(dim, heads, batch_first=True) if self_attention else None
        self.norm_self = nn.LayerNorm(dim) if self_attention else None
        self.ffn = linear_mlp([dim, ffn_dim, dim]) if ffn else None
        self.norm_ffn = nn.LayerNorm(dim) if ffn else None

    def _residual(
        self, x: torch.Tensor, norm: nn.LayerNorm, fn: Callable[[torch.Tensor], torch.Tensor]
    ) -> torch.Tensor:
        if self.norm_first:
            return x + fn(norm(x))
        out: torch.Tensor = norm(x + fn(x))
        return out

    def forward(self, query: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        x = query
        cross_attn, self_attn = self.cross_attn, self.self_attn
        if cross_attn is not None and self.norm_cross is not None:
            if context is None:
                raise ValueError("this AttentionBlock has cross-attention: pass context (B, N, dim)")
            x = self._residual(x, self.norm_cross, lambda q: cross_attn(q, context, context, need_weights=False)[0])
        if self_attn is not None and self.norm_self is not None:
            x = self._residual(x, self.norm_self, lambda q: self_attn(q, q, q, need_weights=False)[0])
        if self.ffn is not None and self.norm_ffn is not None:
            x = self._residual(x, self.norm_ffn, self.ffn)
        return x
