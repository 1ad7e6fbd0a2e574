"""The frozen DINOv2 ViT-S/14 image branch of the released AG-Pose code, in pure PyTorch.

What follows DINOv2 (facebookresearch/dinov2: ``dinov2/models/vision_transformer.py``, ``dinov2/layers/``,
``dinov2/hub/backbones.py``): :class:`DinoV2ViT` is ``dinov2_vits14`` as ``torch.hub.load`` builds it:
patch 14, width 384, 12 blocks of 6 heads, MLP ratio 4 with exact GELU, qkv/proj/MLP biases, LayerScale
(``init_values=1.0``), pre-norm LayerNorm with eps 1e-6, a cls token, a ``mask_token``, no register tokens,
and the position embedding of the 518 px model (1 + 37*37 tokens). For another input grid the patch part of
that embedding is resized as DINOv2 does it: ``F.interpolate(..., mode="bicubic", antialias=False,
scale_factor=((h0 + 0.1) / 37, (w0 + 0.1) / 37))`` (``interpolate_offset=0.1``, the hub default; every
released version of that function computes these numbers), in float32, and left as it is for a 37x37 grid.
The state dict keys are those of the release (``cls_token``, ``pos_embed``, ``mask_token``,
``patch_embed.proj.*``, ``blocks.{i}.norm1 / attn.qkv / attn.proj / ls1.gamma / norm2 / mlp.fc1 / mlp.fc2
/ ls2.gamma``, ``norm.*``), so ``dinov2_vits14_pretrain.pth`` loads with ``strict=True``: 22,056,576
parameters. Stochastic depth, dropout and the xFormers paths of DINOv2 are not needed here (all are off for
``dinov2_vits14`` at inference) and are left out.

What follows the released AG-Pose ``Net`` (``model/Net.py``, ``rgb_backbone: dino`` in
``config/REAL/camera_real.yaml``): :class:`DinoV2Backbone` runs the frozen ViT, takes
``forward_features(rgb)["x_prenorm"][:, 1:]`` (the patch tokens before the final norm), reshapes them to
the patch grid, resizes that bilinearly (``align_corners=False``) to ``(14 * S/14)^2 = S^2`` and applies
``feature_mlp = Sequential(Conv1d(384, 128, 1))`` to the flattened map, before the pixel gather at
``choose`` (which :func:`agpose.models.psp_resnet.gather_pixel_features` does, as for the ResNet branch).
Only the projection trains (49,280 parameters). The released code resizes to ``14 * floor(S/14)``, which
lines up with ``choose`` only when S is a multiple of 14 (224). Here another S (a CPU demo's 32) is resized
to the nearest multiple of 14 for the ViT and its features back to S x S, so they line up with ``choose``;
at a multiple of 14 nothing is resized and the numbers are the released code's. The images are
normalised with the ImageNet mean and std, as the released data loader does for both backbones (the same
normalisation DINOv2 was trained with).

Official checkpoint keys map as ``rgb_extractor.<key>`` -> ``rgb_backbone.vit.<key>`` and
``feature_mlp.0.*`` -> ``rgb_backbone.feature_mlp.0.*``.

timm would be the library for this ViT (``vit_small_patch14_dinov2``), but timm needs torchvision, and the
torchvision wheel from the registry does not import beside the CPU build of torch used here; the model is
small enough to write out.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from agpose.errors import InputError
from agpose.weights import CHECKPOINT, REGISTRY, cached_path, find_weights

__all__ = ["DinoV2ViT", "DinoV2Backbone", "dinov2_vit_from_file", "read_dinov2_state"]

log = logging.getLogger(__name__)


class LayerScale(nn.Module):
    """Per-channel scale ``x * gamma`` (DINOv2 ``LayerScale``; parameter ``gamma``)."""

    def __init__(self, dim: int, init_value: float = 1.0) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), init_value))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class Attention(nn.Module):
    """Multi-head self-attention with a fused ``qkv`` projection and an output ``proj`` (both with bias)."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"width {dim} is not divisible by {num_heads} heads")
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, 3 * dim, bias=True)
        self.proj = nn.Linear(dim, dim, bias=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.num_heads, c // self.num_heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])  # scale 1/sqrt(head_dim)
        projected: torch.Tensor = self.proj(out.transpose(1, 2).reshape(b, n, c))
        return projected


class Mlp(nn.Module):
    """``fc2(GELU(fc1(x)))`` (exact GELU, as ``nn.GELU()``)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        hidden: torch.Tensor = self.act(self.fc1(x))
        out: torch.Tensor = self.fc2(hidden)
        return out


class Block(nn.Module):
    """Pre-norm transformer block: ``x + ls1(attn(norm1(x)))``, then ``x + ls2(mlp(norm2(x)))``."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, eps: float = 1e-6) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=eps)
        self.attn = Attention(dim, num_heads)
        self.ls1 = LayerScale(dim)
        self.norm2 = nn.LayerNorm(dim, eps=eps)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.ls2 = LayerScale(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        attn: torch.Tensor = self.ls1(self.attn(self.norm1(x)))
        x = x + attn
        mlp: torch.Tensor = self.ls2(self.mlp(self.norm2(x)))
        return x + mlp


class PatchEmbed(nn.Module):
    """Non-overlapping ``patch x patch`` convolution: ``(B, 3, H, W) -> (B, H/p * W/p, dim)``."""

    def __init__(self, patch_size: int, dim: int, in_chans: int = 3) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_chans, dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        patches: torch.Tensor = self.proj(x)
        return patches.flatten(2).transpose(1, 2)


class DinoV2ViT(nn.Module):
    """DINOv2 vision transformer; the defaults are ``dinov2_vits14`` (ViT-S/14, 22,056,576 parameters).

    Args:
        img_size: the image side the position embedding was trained for (518: 37x37 patches).
        patch_size, embed_dim, depth, num_heads, mlp_ratio: the architecture.
        interpolate_offset: DINOv2's offset in the scale factor of the position-embedding resize (0.1).
    """

    def __init__(
        self,
        img_size: int = 518,
        patch_size: int = 14,
        embed_dim: int = 384,
        depth: int = 12,
        num_heads: int = 6,
        mlp_ratio: float = 4.0,
        interpolate_offset: float = 0.1,
    ) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.embed_dim = embed_dim
        self.interpolate_offset = interpolate_offset
        self.pos_grid = img_size // patch_size
        self.patch_embed = PatchEmbed(patch_size, embed_dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + self.pos_grid**2, embed_dim))
        self.blocks = nn.ModuleList(Block(embed_dim, num_heads, mlp_ratio) for _ in range(depth))
        self.norm = nn.LayerNorm(embed_dim, eps=1e-6)
        self.mask_token = nn.Parameter(torch.zeros(1, embed_dim))
        self._init_weights()

    def _init_weights(self) -> None:
        """DINOv2's initialisation (used only for smoke tests: real runs load the released weights)."""
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.cls_token, std=1e-6)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)

    def interpolate_pos_encoding(self, grid_h: int, grid_w: int, dtype: torch.dtype | None = None) -> torch.Tensor:
        """The position embedding for a ``grid_h x grid_w`` patch grid, ``(1, 1 + grid_h*grid_w, dim)``.

        As in DINOv2 the stored embedding is returned as it is for the 37x37 grid; a resized one is computed
        in float32 and cast to ``dtype`` (the tokens' dtype, e.g. under autocast; default: the parameter's).
        """
        m = self.pos_grid
        if grid_h == m and grid_w == m:
            return self.pos_embed
        pos = self.pos_embed.float()
        patch = pos[:, 1:].reshape(1, m, m, self.embed_dim).permute(0, 3, 1, 2)
        if self.interpolate_offset:
            scale = ((grid_h + self.interpolate_offset) / m, (grid_w + self.interpolate_offset) / m)
            patch = F.interpolate(patch, scale_factor=scale, mode="bicubic", antialias=False)
        else:
            patch = F.interpolate(patch, size=(grid_h, grid_w), mode="bicubic", antialias=False)
        if tuple(patch.shape[-2:]) != (grid_h, grid_w):
            raise RuntimeError(f"position embedding resized to {tuple(patch.shape[-2:])}, not {(grid_h, grid_w)}")
        patch = patch.permute(0, 2, 3, 1).reshape(1, grid_h * grid_w, self.embed_dim)
        return torch.cat([pos[:, :1], patch], dim=1).to(dtype or self.pos_embed.dtype)

    def prepare_tokens(self, x: torch.Tensor, masks: torch.Tensor | None = None) -> torch.Tensor:
        """Patch tokens (``masks`` (B, n) True -> ``mask_token``), cls token prepended, position added."""
        if x.dim() != 4 or x.shape[1] != 3:
            raise ValueError(f"images must have shape (B, 3, H, W), got {tuple(x.shape)}")
        h, w = x.shape[-2:]
        p = self.patch_size
        if h % p or w % p:
            raise ValueError(f"image size {h}x{w} is not a multiple of the patch size {p}")
        tokens = self.patch_embed(x)
        if masks is not None:
            tokens = torch.where(masks[..., None], self.mask_token.to(tokens.dtype)[None], tokens)
        tokens = torch.cat([self.cls_token.expand(tokens.shape[0], -1, -1), tokens], dim=1)
        return tokens + self.interpolate_pos_encoding(h // p, w // p, tokens.dtype)

    def forward_features(self, x: torch.Tensor, masks: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """DINOv2's ``forward_features``: ``x_prenorm`` (B, 1+n, dim), ``x_norm_clstoken`` (B, dim),
        ``x_norm_patchtokens`` (B, n, dim), n = (H/14)*(W/14)."""
        tokens = self.prepare_tokens(x, masks)
        for block in self.blocks:
            tokens = block(tokens)
        normed = self.norm(tokens)
        return {"x_prenorm": tokens, "x_norm_clstoken": normed[:, 0], "x_norm_patchtokens": normed[:, 1:]}

    def prenorm_patch_tokens(self, x: torch.Tensor) -> torch.Tensor:
        """``forward_features(x)["x_prenorm"][:, 1:]`` without the final norm: (B, (H/14)*(W/14), dim)."""
        tokens = self.prepare_tokens(x)
        for block in self.blocks:
            tokens = block(tokens)
        return tokens[:, 1:]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The pre-norm patch tokens (what AG-Pose uses), see :meth:`prenorm_patch_tokens`."""
        return self.prenorm_patch_tokens(x)


def read_dinov2_state(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """The state dict in a DINOv2 release file, floating tensors as float32 (the release is float32).

    Raises :class:`~agpose.errors.InputError` naming the file when it is missing or holds no state dict.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(f"DINOv2 weights file not found: {path}")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise InputError(f"{path}: expected a DINOv2 state dict (mapping of tensors), got {type(state).__name__}")
    return {str(k): v.float() if v.is_floating_point() else v for k, v in state.items()}


def _check_state(vit: DinoV2ViT, state: Mapping[str, torch.Tensor], path: str | os.PathLike[str]) -> None:
    own = vit.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    bad = [
        f"{k} {tuple(state[k].shape)} vs {tuple(v.shape)}"
        for k, v in own.items()
        if k in state and state[k].shape != v.shape
    ]
    if missing or unexpected or bad:
        raise InputError(
            f"{os.fspath(path)} is not a DINOv2 ViT-S/14 state dict: missing keys {missing[:5]}, unexpected keys "
            f"{unexpected[:5]}, shape mismatches {bad[:5]} (file vs model)"
        )


def dinov2_vit_from_file(path: str | os.PathLike[str]) -> DinoV2ViT:
    """A :class:`DinoV2ViT` holding the weights of a release file (built on the meta device and given the
    file's tensors, so no time goes into a random initialisation)."""
    state = read_dinov2_state(path)
    with torch.device("meta"):
        vit = DinoV2ViT()
    _check_state(vit, state, path)
    vit.load_state_dict(state, strict=True, assign=True)
    return vit


class DinoV2Backbone(nn.Module):
    """AG-Pose's DINO image branch: ``rgb (B, 3, S, S) -> (B, out_dim, S, S)`` (S a multiple of 14 as released).

    The ViT (``self.vit``) is frozen: its parameters do not require grad, it runs under ``torch.no_grad()``
    and stays in eval mode whatever ``train()`` is called with. Only ``feature_mlp`` trains.

    Args:
        weights: ``"dinov2"`` (the release file through torch.hub's cache, :func:`agpose.weights.resolve_weights`),
            the path of ``dinov2_vits14_pretrain.pth``, or ``"checkpoint"`` when a checkpoint that holds the ViT
            is loaded next (``load_official``, a trained agpose checkpoint).
        allow_random: without ``weights``, build a random frozen ViT (smoke tests only; a warning is logged)
            instead of raising.
        if_missing: ``"random"``: a registry name whose file is not in the cache gives a random frozen ViT (a
            warning is logged; what ``trainer.fast_dev_run`` smoke runs set); ``"error"``: download it or stop.
        out_dim: channels of the projection (128).
        project_before_upsample: apply the 1x1 projection on the patch grid and then resize (False: resize the
            384-channel map, then project, as the released code). Bilinear resizing is a convex combination
            of grid values per pixel and the projection is affine, so both orders give the same numbers up to
            float rounding; projecting first keeps a 128- instead of a 384-channel full-size map for backward.
    """

    def __init__(
        self,
        weights: str | os.PathLike[str] | None = None,
        allow_random: bool = False,
        if_missing: Literal["error", "random"] = "error",
        out_dim: int = 128,
        project_before_upsample: bool = False,
    ) -> None:
        super().__init__()
        if weights == CHECKPOINT:
            log.info("DinoV2Backbone: ViT weights from the checkpoint being loaded")
            self.vit = DinoV2ViT()
        elif weights is not None:
            try:
                path = find_weights(weights, if_missing)
            except InputError as err:
                raise InputError(
                    f"{err} (model.net.rgb_backbone.weights=FILE); a smoke run, trainer.fast_dev_run=true, needs "
                    "no file"
                ) from None
            if path is None:
                log.warning(
                    "DinoV2Backbone: random ViT weights: %s is not in the cache (if_missing=random: a smoke run)",
                    cached_path("dinov2").name,
                )
                self.vit = DinoV2ViT()
            else:
                self.vit = dinov2_vit_from_file(path)
        elif allow_random:
            log.warning("DinoV2Backbone: random ViT weights (smoke test only; the frozen features are meaningless)")
            self.vit = DinoV2ViT()
        else:
            entry = REGISTRY["dinov2"]
            raise InputError(
                f"DinoV2Backbone needs the DINOv2 ViT-S/14 weights: weights=dinov2 takes {entry.filename} from "
                f"{cached_path('dinov2')} (downloaded from {entry.url} when online), or give the file's path "
                f"(allow_random=True builds a random frozen ViT for smoke tests)"
            )
        self.vit.requires_grad_(False)
        self.vit.eval()
        self.out_dim = out_dim
        self.project_before_upsample = project_before_upsample
        self.feature_mlp = nn.Sequential(nn.Conv1d(self.vit.embed_dim, out_dim, kernel_size=1))

    def train(self, mode: bool = True) -> DinoV2Backbone:
        """Set ``mode`` on the projection; the frozen ViT stays in eval mode."""
        super().train(mode)
        self.vit.eval()
        return self

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        if rgb.dim() != 4 or rgb.shape[1] != 3:
            raise ValueError(f"rgb must have shape (B, 3, S, S), got {tuple(rgb.shape)}")
        b, _, h, w = rgb.shape
        p = self.vit.patch_size
        gh, gw = max(1, round(h / p)), max(1, round(w / p))
        if (gh * p, gw * p) != (h, w):
            # The released code needs S a multiple of 14 (224). Other crops are resized to the nearest multiple
            # for the ViT; its features are resized to S x S below, so they still line up with `choose`.
            rgb = F.interpolate(rgb, size=(gh * p, gw * p), mode="bilinear", align_corners=False)
        with torch.no_grad():
            tokens = self.vit.prenorm_patch_tokens(rgb)  # (B, n, 384)
        grid = tokens.transpose(1, 2).reshape(b, -1, gh, gw)
        if self.project_before_upsample:
            grid = self.feature_mlp(grid.flatten(2)).reshape(b, self.out_dim, gh, gw)
            return F.interpolate(grid, size=(h, w), mode="bilinear", align_corners=False)
        full = F.interpolate(grid, size=(h, w), mode="bilinear", align_corners=False)
        projected: torch.Tensor = self.feature_mlp(full.flatten(2))
        return projected.reshape(b, self.out_dim, h, w)
