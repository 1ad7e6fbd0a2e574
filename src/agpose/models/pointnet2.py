"""PointNet++ MSG point branch of AG-Pose (official ``PointNet2MSG`` in ``model/modules.py``).

Four set-abstraction (SA) levels with multi-scale grouping, then four feature-propagation (FP) levels
back to the input points. Defaults are the official configuration (reference sheet, sec. 2.2):

=====  =======  ============  =======  ===========================  ====
SA     npoint   radii (m)     nsample  MLP per scale                out
=====  =======  ============  =======  ===========================  ====
0      512      0.01, 0.02    16, 32   3 -> 16 -> 16 -> 32            64
1      256      0.02, 0.04    16, 32   67 -> 32 -> 32 -> 64          128
2      128      0.04, 0.08    16, 32   131 -> 64 -> 64 -> 128        256
3      64       0.08, 0.16    16, 32   259 -> 128 -> 128 -> 256      512
=====  =======  ============  =======  ===========================  ====

FP levels are indexed as in the official ``FP_modules``: ``fp[i]`` propagates level ``i + 1`` to level
``i`` (level 0 = the input points), and they run from ``fp[3]`` (64 -> 128 points) down to ``fp[0]``
(512 -> 1024 points). Channels: fp[3] 768 -> 512 -> 512, fp[2] 640 -> 256 -> 256, fp[1] 320 -> 256 ->
256, fp[0] 256 -> 128 -> 128 (the input points carry no features, so fp[0] has no skip).

Every layer is a 1x1 ``Conv2d`` without bias + ``BatchNorm2d`` + ``ReLU``, the last one included, in SA
*and* FP (the official ``SharedMLP`` is built from ``Conv2d`` and FP unsqueezes a trailing axis), so the
weights keep the official shapes ``(out, in, 1, 1)``. Convs use kaiming-normal init; BN weight 1, bias 0.
Parameters: SA 221,856 + FP 1,085,952 = 1,307,808.

Layouts: the module takes and returns ``(B, N, C)`` tensors. Inside, features are batch-folded
``(C, B * points)`` (grouped: ``(C, B * npoint * nsample)``); the official code uses
``(B, C, npoint, nsample)``. The 1x1 convolutions run as one matrix product each with the ``Conv2d``
weights flattened, and BatchNorm2d normalises the same per-channel statistics, so parameters, buffers
and their updates are the official ones (see ``_bn_relu``).

Grouping (official ``QueryAndGroup`` with ``use_xyz=True``): the neighbours' xyz relative to the
centre come first, then their features; the MLP output is max-pooled over the neighbourhood with
``max(dim)`` (whose gradient goes to the first maximum, as ``F.max_pool2d`` in the official code does;
``amax`` would split it between ties, which padded balls produce). Interpolation: ``1 / (d + 1e-8)`` weights over the three
nearest coarse points, ``d`` Euclidean, normalised; the interpolated features come before the skip.

Official state-dict keys map to ours by a systematic rename (see ``official_to_ours``)::

    <prefix>SA_modules.{i}.mlps.{j}.layer{l}.conv.weight         -> sa.{i}.mlps.{j}.{l}.conv.weight
    <prefix>SA_modules.{i}.mlps.{j}.layer{l}.normlayer.bn.{p}    -> sa.{i}.mlps.{j}.{l}.bn.{p}
    <prefix>FP_modules.{i}.mlp.layer{l}.conv.weight              -> fp.{i}.mlp.{l}.conv.weight
    <prefix>FP_modules.{i}.mlp.layer{l}.normlayer.bn.{p}         -> fp.{i}.mlp.{l}.bn.{p}

with ``p`` in weight, bias, running_mean, running_var, num_batches_tracked and the official prefix
``pts_extractor.`` inside ``Net``. Indices ``i``, ``j``, ``l`` and tensor shapes are unchanged.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import cast

import torch
from torch import Tensor, nn

from agpose.ops.points import ball_query_multi, farthest_point_sample, three_nn

__all__ = [
    "ConvBNReLU",
    "SetAbstractionMSG",
    "FeaturePropagation",
    "PointNet2MSG",
    "official_to_ours",
    "official_key_map",
]

DEFAULT_NPOINTS = (512, 256, 128, 64)
DEFAULT_RADII = ((0.01, 0.02), (0.02, 0.04), (0.04, 0.08), (0.08, 0.16))
DEFAULT_NSAMPLES = ((16, 32), (16, 32), (16, 32), (16, 32))
DEFAULT_SA_MLPS = (
    ((16, 16, 32), (16, 16, 32)),
    ((32, 32, 64), (32, 32, 64)),
    ((64, 64, 128), (64, 64, 128)),
    ((128, 128, 256), (128, 128, 256)),
)
DEFAULT_FP_MLPS = ((128, 128), (256, 256), (256, 256), (512, 512))  # fp[0] (finest) ... fp[3]


class ConvBNReLU(nn.Sequential):
    """1x1 ``Conv2d`` (no bias) + ``BatchNorm2d`` + ``ReLU`` on ``(B, C, H, W)``; submodules conv, bn, relu."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size=1, bias=False)
        self.bn = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        nn.init.kaiming_normal_(self.conv.weight)
        nn.init.ones_(self.bn.weight)
        nn.init.zeros_(self.bn.bias)


def _shared_mlp(channels: Sequence[int]) -> nn.Sequential:
    return nn.Sequential(*(ConvBNReLU(a, b) for a, b in zip(channels[:-1], channels[1:])))


# ------------------------------------------------------------------------------ batch-folded compute
# The layers keep the official modules (1x1 ``Conv2d`` weights ``(out, in, 1, 1)``, ``BatchNorm2d``), but
# run on features laid out ``(C, B * points)``: all batch items and neighbourhoods side by side in one
# matrix, so a 1x1 convolution is one matrix product ``weight.flatten(1) @ x`` (no convolution path, no
# per-sample loop), and BatchNorm2d sees a contiguous ``(1, C, B * points, 1)`` batch: the same
# per-channel statistics as the official ``(B, C, npoint, nsample)`` layout, computed by the same
# (double-accumulating) contiguous kernel. A channels-last ``(rows, C)`` layout would make the matrix
# products slightly faster, but PyTorch's channels-last BatchNorm accumulates its statistics in float32
# and is about ten times less accurate in training mode.
def _bn_relu(layer: ConvBNReLU, h: Tensor) -> Tensor:
    """BatchNorm2d + ReLU of ``layer`` on ``h`` (C, P)."""
    c, p = h.shape
    out: Tensor = layer.relu(layer.bn(h.view(1, c, p, 1)))
    return out.view(c, p)


def _layers(mlp: nn.Module) -> list[ConvBNReLU]:
    """The layers of a ``_shared_mlp`` Sequential (ConvBNReLU only, by construction)."""
    return cast(list[ConvBNReLU], list(mlp.children()))


def _mlp_cols(layers: Sequence[ConvBNReLU], h: Tensor) -> Tensor:
    """Apply ``layers`` (each conv as a matrix product, then BN + ReLU) to ``h`` (C, P)."""
    for layer in layers:
        h = _bn_relu(layer, torch.mm(layer.conv.weight.flatten(1), h))
    return h


def _batch_offsets(idx: Tensor, n: int) -> Tensor:
    """Flat column indices ``idx + b * n`` into a ``(C, B * n)`` table, flattened to 1-D."""
    b = idx.shape[0]
    offset = torch.arange(b, device=idx.device, dtype=idx.dtype).mul_(n).view(b, *([1] * (idx.dim() - 1)))
    return (idx + offset).reshape(-1)


class SetAbstractionMSG(nn.Module):
    """One multi-scale set-abstraction level (official ``PointnetSAModuleMSG``, ``use_xyz=True``).

    Args:
        npoint: number of centres picked by farthest point sampling.
        radii, nsamples: ball radius and neighbour count per scale.
        mlps: per scale, the MLP output channels (the input size is ``in_channels + 3``).
        in_channels: feature channels of the incoming points (0 for raw xyz).

    Forward: ``xyz`` (B, N, 3), ``features`` (C, B * N) (batch-folded, see ``_bn_relu``) or None ->
    ``new_xyz`` (B, npoint, 3), ``new_features`` (sum of the scales' last channels, B * npoint).

    The first layer of each scale acts on ``[relative xyz | features]``. Its weight is split by columns:
    the feature part is a per-point linear map, so it is applied to the ``N`` input points *before*
    grouping (``gather(F) W_f^T = gather(F W_f^T)``), and only the projected ``C1`` channels are grouped,
    not ``C + 3``; the relative-xyz part is added to the grouped columns in the same ``addmm``. The
    result equals the official layer up to float rounding (a different summation order).
    """

    def __init__(
        self,
        npoint: int,
        radii: Sequence[float],
        nsamples: Sequence[int],
        mlps: Sequence[Sequence[int]],
        in_channels: int = 0,
    ) -> None:
        super().__init__()
        if not (len(radii) == len(nsamples) == len(mlps)) or len(radii) == 0:
            raise ValueError(
                f"radii, nsamples and mlps need one entry per scale, got {len(radii)}, {len(nsamples)}, {len(mlps)}"
            )
        self.npoint = int(npoint)
        self.radii = tuple(float(r) for r in radii)
        self.nsamples = tuple(int(s) for s in nsamples)
        self.mlps = nn.ModuleList(_shared_mlp([in_channels + 3, *map(int, mlp)]) for mlp in mlps)
        self.out_channels = sum(int(mlp[-1]) for mlp in mlps)

    def forward(self, xyz: Tensor, features: Tensor | None = None) -> tuple[Tensor, Tensor]:
        b, n, _ = xyz.shape
        m = self.npoint
        fps_idx = farthest_point_sample(xyz, m)  # (B, M)
        new_xyz = xyz.reshape(b * n, 3).index_select(0, _batch_offsets(fps_idx, n)).view(b, m, 3)
        xyz_cols = xyz.reshape(b * n, 3).t().contiguous()  # (3, B*N)
        centres = new_xyz.reshape(b * m, 3).t().unsqueeze(-1)  # (3, B*M, 1)
        all_idx = ball_query_multi(xyz, new_xyz, self.radii, self.nsamples)  # one distance matrix
        outs = []
        for idx, mlp in zip(all_idx, self.mlps):
            k = idx.shape[-1]
            flat = _batch_offsets(idx, n)  # (B*M*K,)
            rel = (xyz_cols.index_select(1, flat).view(3, b * m, k) - centres).view(3, -1)  # (3, P)
            first, *rest = _layers(mlp)
            w = first.conv.weight.flatten(1)  # (C1, 3 + C): xyz columns first, as in the official grouping
            if features is None:
                h = torch.mm(w, rel)
            else:
                projected = torch.mm(w[:, 3:], features)  # (C1, B*N): per point, before grouping
                h = torch.addmm(projected.index_select(1, flat), w[:, :3], rel)
            h = _mlp_cols(rest, _bn_relu(first, h))  # (C', P)
            # max over the neighbourhood; like the official F.max_pool2d, the gradient goes to one
            # maximum (the first), which matters for padded balls (repeated points).
            outs.append(h.view(h.shape[0], b * m, k).max(dim=-1).values)
        return new_xyz, torch.cat(outs, dim=0)


class FeaturePropagation(nn.Module):
    """One feature-propagation level (official ``PointnetFPModule``).

    Forward: ``unknown`` (B, n, 3), ``known`` (B, m, 3), ``unknown_feats`` (C1, B * n) or None,
    ``known_feats`` (C2, B * m) -> (mlp[-1], B * n) (batch-folded, see ``_bn_relu``). The MLP input is
    ``[interpolated, unknown_feats]``.

    The first layer's weight is split by columns as in :class:`SetAbstractionMSG`: its interpolated part
    is applied to the ``m`` known points before the (linear) 3-NN interpolation, since
    ``sum_j w_j (W f_j) = W (sum_j w_j f_j)``, so ``C'`` channels are interpolated instead of ``C2``
    (and the matrix product runs on the ``m`` coarse points). Equal to the official order up to rounding.
    """

    def __init__(self, in_channels: int, mlp: Sequence[int]) -> None:
        super().__init__()
        self.mlp = _shared_mlp([int(in_channels), *map(int, mlp)])
        self.out_channels = int(mlp[-1])

    def forward(self, unknown: Tensor, known: Tensor, unknown_feats: Tensor | None, known_feats: Tensor) -> Tensor:
        m = known.shape[1]
        dist, idx = three_nn(unknown, known)  # (B, n, 3)
        recip = 1.0 / (dist + 1e-8)
        weight = (recip / torch.sum(recip, dim=2, keepdim=True)).reshape(-1, 3).t()  # (3, B*n)
        first, *rest = _layers(self.mlp)
        w = first.conv.weight.flatten(1)  # (C', C2 + C1): interpolated columns first
        c2 = known_feats.shape[0]
        projected = torch.mm(w[:, :c2], known_feats)  # (C', B*m)
        flat = _batch_offsets(idx, m).view(-1, 3).t()  # (3, B*n)
        terms = [projected.index_select(1, flat[j]) * weight[j] for j in range(3)]
        h = (terms[0] + terms[1]) + terms[2]  # f[i0] * w0 + f[i1] * w1 + f[i2] * w2, the kernel's order
        if unknown_feats is not None:
            h = torch.addmm(h, w[:, c2:], unknown_feats)
        return _mlp_cols(rest, _bn_relu(first, h))


class PointNet2MSG(nn.Module):
    """PointNet++ MSG feature extractor: ``pts`` (B, N, 3) -> per-point features (B, N, 128).

    Args (defaults = official AG-Pose configuration; a Hydra node may override any of them):
        npoints: centres per SA level (must decrease; ``N`` must be at least ``npoints[0]``).
        radii: per level, the ball radius of each scale, in metres on the centred cloud.
        nsamples: per level, the neighbour count of each scale.
        sa_mlps: per level, per scale, the MLP output channels.
        fp_mlps: per FP level, finest first (``fp[0]`` outputs the final features), output channels.
        use_xyz: concatenate relative neighbour xyz to grouped features. The point branch has no
            other input, so only ``True`` is supported (the official module asserts the same).

    Internally features are batch-folded ``(C, B * N)``; the returned tensor is a ``(B, N, C)`` view.
    """

    def __init__(
        self,
        npoints: Sequence[int] = DEFAULT_NPOINTS,
        radii: Sequence[Sequence[float]] = DEFAULT_RADII,
        nsamples: Sequence[Sequence[int]] = DEFAULT_NSAMPLES,
        sa_mlps: Sequence[Sequence[Sequence[int]]] = DEFAULT_SA_MLPS,
        fp_mlps: Sequence[Sequence[int]] = DEFAULT_FP_MLPS,
        use_xyz: bool = True,
    ) -> None:
        super().__init__()
        if not use_xyz:
            raise ValueError("use_xyz=False is not supported: the point branch has no features besides xyz")
        levels = len(npoints)
        if levels == 0 or not (len(radii) == len(nsamples) == len(sa_mlps) == len(fp_mlps) == levels):
            raise ValueError(
                "npoints, radii, nsamples, sa_mlps and fp_mlps need one entry per level, got "
                f"{len(npoints)}, {len(radii)}, {len(nsamples)}, {len(sa_mlps)}, {len(fp_mlps)}"
            )
        self.npoints = tuple(int(p) for p in npoints)
        if any(p < 1 for p in self.npoints) or any(a < b for a, b in zip(self.npoints, self.npoints[1:])):
            raise ValueError(f"npoints must be positive and non-increasing, got npoints={list(self.npoints)}")
        self.sa = nn.ModuleList()
        channels = [0]  # feature channels per level; level 0 = the input points, no features
        for i in range(levels):
            sa = SetAbstractionMSG(self.npoints[i], radii[i], nsamples[i], sa_mlps[i], in_channels=channels[-1])
            self.sa.append(sa)
            channels.append(sa.out_channels)
        fps: dict[int, FeaturePropagation] = {}  # built coarsest first, stored finest first
        below = channels[-1]  # channels arriving from the coarser level
        for i in reversed(range(levels)):
            fps[i] = FeaturePropagation(below + channels[i], fp_mlps[i])
            below = fps[i].out_channels
        self.fp = nn.ModuleList(fps[i] for i in range(levels))
        self.out_channels = fps[0].out_channels

    def forward(self, pts: Tensor) -> Tensor:
        if not isinstance(pts, Tensor) or pts.dim() != 3 or pts.shape[-1] != 3:
            raise ValueError(f"pts must have shape (B, N, 3), got {tuple(getattr(pts, 'shape', ()))}")
        if pts.shape[1] < self.npoints[0]:
            raise ValueError(f"PointNet2MSG needs at least npoints[0]={self.npoints[0]} points, got N={pts.shape[1]}")
        b, n, _ = pts.shape
        xyz = [pts.contiguous()]
        feats: list[Tensor | None] = [None]  # batch-folded (C, B * points)
        for sa in self.sa:
            new_xyz, new_feats = sa(xyz[-1], feats[-1])
            xyz.append(new_xyz)
            feats.append(new_feats)
        up: Tensor = new_feats  # the features propagated down, level by level
        for i in reversed(range(len(self.fp))):
            up = self.fp[i](xyz[i], xyz[i + 1], feats[i], up)
        return up.t().view(b, n, -1)  # (B, N, C), a transposed view

    def official_key_map(self, official_prefix: str = "pts_extractor.", prefix: str = "") -> dict[str, str]:
        """Map every official state-dict key of this configuration to ours (``prefix`` + our key)."""
        out = {}
        for key in self.state_dict():
            official = _ours_to_official(key)
            if official_to_ours(official) != key:  # the rename must round-trip
                raise AssertionError(f"key rename does not round-trip for {key}")
            out[official_prefix + official] = prefix + key
        return out


_OFFICIAL_RULES = (
    (re.compile(r"^SA_modules\.(\d+)\.mlps\.(\d+)\.layer(\d+)\.conv\.(\w+)$"), r"sa.\1.mlps.\2.\3.conv.\4"),
    (re.compile(r"^SA_modules\.(\d+)\.mlps\.(\d+)\.layer(\d+)\.normlayer\.bn\.(\w+)$"), r"sa.\1.mlps.\2.\3.bn.\4"),
    (re.compile(r"^FP_modules\.(\d+)\.mlp\.layer(\d+)\.conv\.(\w+)$"), r"fp.\1.mlp.\2.conv.\3"),
    (re.compile(r"^FP_modules\.(\d+)\.mlp\.layer(\d+)\.normlayer\.bn\.(\w+)$"), r"fp.\1.mlp.\2.bn.\3"),
)
_OURS_RULES = (
    (re.compile(r"^sa\.(\d+)\.mlps\.(\d+)\.(\d+)\.conv\.(\w+)$"), r"SA_modules.\1.mlps.\2.layer\3.conv.\4"),
    (re.compile(r"^sa\.(\d+)\.mlps\.(\d+)\.(\d+)\.bn\.(\w+)$"), r"SA_modules.\1.mlps.\2.layer\3.normlayer.bn.\4"),
    (re.compile(r"^fp\.(\d+)\.mlp\.(\d+)\.conv\.(\w+)$"), r"FP_modules.\1.mlp.layer\2.conv.\3"),
    (re.compile(r"^fp\.(\d+)\.mlp\.(\d+)\.bn\.(\w+)$"), r"FP_modules.\1.mlp.layer\2.normlayer.bn.\3"),
)


def _apply(rules: Sequence[tuple[re.Pattern[str], str]], key: str) -> str | None:
    for pattern, repl in rules:
        if pattern.match(key):
            return pattern.sub(repl, key)
    return None


def _ours_to_official(key: str) -> str:
    out = _apply(_OURS_RULES, key)
    if out is None:
        raise KeyError(f"not a PointNet2MSG state-dict key: {key!r}")
    return out


def official_to_ours(key: str, official_prefix: str = "pts_extractor.", prefix: str = "") -> str:
    """Rename one official PointNet++ state-dict key to ours (tensor shapes are identical).

    ``pts_extractor.SA_modules.0.mlps.1.layer2.normlayer.bn.running_var`` ->
    ``sa.0.mlps.1.2.bn.running_var``; ``pts_extractor.FP_modules.3.mlp.layer0.conv.weight`` ->
    ``fp.3.mlp.0.conv.weight``. Raises ``KeyError`` for keys outside the PointNet++ branch.
    """
    if official_prefix and key.startswith(official_prefix):
        key = key[len(official_prefix) :]
    out = _apply(_OFFICIAL_RULES, key)
    if out is None:
        raise KeyError(f"not an official PointNet2MSG state-dict key: {key!r}")
    return prefix + out


def official_key_map(official_prefix: str = "pts_extractor.", prefix: str = "") -> dict[str, str]:
    """Official key -> our key for the default configuration (all 192 state-dict entries)."""
    with torch.device("meta"):
        model = PointNet2MSG()
    return model.official_key_map(official_prefix, prefix)
