"""Transformer block shared by IAKD (cross + self + FFN) and the binned NOCS head (self + FFN).

Official code: ``AttnBlock`` / ``SelfAttnBlock`` in ``model/Net_modules.py`` are *pre-norm* blocks
(``q <- q + Attn(LN(q), ...)``) with dropout 0 and no final LayerNorm. The CVPR text writes one
*post-norm* cross-attention step, ``Q_ins = Norm(Q_cat + softmax(QK^T) V)``; ``norm_first=False`` with
``self_attention=False, ffn=False`` gives exactly that form.
"""

from __future__ import annotations

import torch
from torch import nn

from agpose.models.layers import linear_mlp


class AttentionBlock(nn.Module):
    """One attention block on a set of queries.

    Order: cross-attention to ``context`` (if ``cross_attention``), self-attention (if
    ``self_attention``), feed-forward ``Linear(dim, ffn_dim), ReLU, Linear(ffn_dim, dim)`` (if ``ffn``).
    Each sub-layer is residual. With ``norm_first`` the LayerNorm is applied to the sub-layer input
    (keys and values of the cross-attention are the raw ``context``); otherwise after the residual sum.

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

    def _residual(self, x: torch.Tensor, norm: nn.LayerNorm, fn) -> torch.Tensor:
        if self.norm_first:
            return x + fn(norm(x))
        return norm(x + fn(x))

    def forward(self, query: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        x = query
        if self.cross_attn is not None:
            if context is None:
                raise ValueError("this AttentionBlock has cross-attention: pass context (B, N, dim)")
            x = self._residual(
                x, self.norm_cross, lambda q: self.cross_attn(q, context, context, need_weights=False)[0]
            )
        if self.self_attn is not None:
            x = self._residual(x, self.norm_self, lambda q: self.self_attn(q, q, q, need_weights=False)[0])
        if self.ffn is not None:
            x = self._residual(x, self.norm_ffn, self.ffn)
        return x
