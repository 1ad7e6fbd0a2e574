"""RGB feature extractor: ResNet-18 trunk + PSP module + three x2 up-sampling stages (DenseFusion style).

Layout follows the official ``Modified_PSPNet`` (``model/modules.py``) and ``ResNet``
(``model/resnet.py``), including its quirk: layer3 and layer4 are built with stride 1 and dilation 1
(the requested dilations 2 and 4 are never applied), so the trunk has **output stride 8**. The
``(B, 512, S/8, S/8)`` map goes through the PSP module (pools 1, 2, 3, 6), then three
``Upsample(x2) + conv3x3 + BN + PReLU`` stages back to ``S`` and a final ``conv1x1 + BN + PReLU``.

Submodule names equal the official ones below ``rgb_extractor.model.``, so an official checkpoint maps
by stripping that prefix (and dropping the unused ``feats.fc.*``). The trunk carries no ``fc`` layer.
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
from agpose.weights import CHECKPOINT, REGISTRY, cache_dir, find_weights

__all__ = [
    "BasicBlock",
    "ResNet18Trunk",
    "PSPModule",
    "PSPUpsample",
    "PSPResNet18",
    "load_resnet18_weights",
    "gather_pixel_features",
]

log = logging.getLogger(__name__)


def _conv3x3(in_ch: int, out_ch: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_ch, out_ch, kernel_size=3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """ResNet basic block (two conv3x3 + BN, identity or 1x1-projection shortcut)."""

    def __init__(self, in_ch: int, planes: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = _conv3x3(in_ch, planes, stride)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = _conv3x3(planes, planes)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        shortcut = x if self.downsample is None else self.downsample(x)
        y: torch.Tensor = self.relu(out + shortcut)
        return y


class ResNet18Trunk(nn.Module):
    """ResNet-18 without avgpool/fc; layer strides (1, 2, 1, 1): output stride 8, 512 channels.

    Parameter names are those of torchvision's ``resnet18`` minus ``fc.*``.
    """

    def __init__(self) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self._in_ch = 64
        self.layer1 = self._make_layer(64, stride=1)
        self.layer2 = self._make_layer(128, stride=2)
        # Official quirk: dilation 2/4 is requested but ignored, so stride 1 and dilation 1.
        self.layer3 = self._make_layer(256, stride=1)
        self.layer4 = self._make_layer(512, stride=1)
        del self._in_ch
        for m in self.modules():  # same initialisation as the official ResNet
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def _make_layer(self, planes: int, stride: int, blocks: int = 2) -> nn.Sequential:
        downsample = None
        if stride != 1 or self._in_ch != planes:
            downsample = nn.Sequential(
                nn.Conv2d(self._in_ch, planes, kernel_size=1, stride=stride, bias=False),
                nn.BatchNorm2d(planes),
            )
        layers = [BasicBlock(self._in_ch, planes, stride, downsample)]
        self._in_ch = planes
        layers += [BasicBlock(planes, planes) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 3, H, W) -> (B, 512, H/8, W/8)`` (layer3's output is not needed downstream)."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        y: torch.Tensor = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return y


class PSPModule(nn.Module):
    """Pyramid pooling: pools to ``sizes`` + conv1x1 (no bias), bilinear back (align_corners=False),
    concatenated after the stages with the input, then conv1x1 to ``out_ch`` + ReLU."""

    def __init__(self, in_ch: int = 512, out_ch: int = 1024, sizes: tuple[int, ...] = (1, 2, 3, 6)):
        super().__init__()
        self.stages = nn.ModuleList(
            nn.Sequential(nn.AdaptiveAvgPool2d((s, s)), nn.Conv2d(in_ch, in_ch, kernel_size=1, bias=False))
            for s in sizes
        )
        self.bottleneck = nn.Conv2d(in_ch * (len(sizes) + 1), out_ch, kernel_size=1)
        self.relu = nn.ReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        priors = [F.interpolate(stage(x), size=(h, w), mode="bilinear", align_corners=False) for stage in self.stages]
        y: torch.Tensor = self.relu(self.bottleneck(torch.cat(priors + [x], dim=1)))
        return y


class PSPUpsample(nn.Module):
    """x2 bilinear up-sampling (align_corners=True) + conv3x3 + BN + PReLU, as ``self.conv`` Sequential."""

    def __init__(self, in_ch: int, out_ch: int):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True),
            nn.Conv2d(in_ch, out_ch, kernel_size=3, padding=1),
            nn.BatchNorm2d(out_ch),
            nn.PReLU(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y: torch.Tensor = self.conv(x)
        return y


class PSPResNet18(nn.Module):
    """Per-pixel RGB features: ``rgb (B, 3, S, S) -> (B, out_dim, S, S)``; ``S`` a multiple of 8.

    Input is expected normalised as for ImageNet-trained ResNets. ``pretrained`` names the trunk's start:
    ``"imagenet"`` (torchvision's ``resnet18-5c106cde.pth``, which the released code loads, resolved through
    torch.hub's cache by :func:`agpose.weights.find_weights`), the path of a torchvision-format ResNet-18 file,
    None (random weights), or ``"checkpoint"`` when a checkpoint loaded next fills it. ``if_missing="random"`` starts from random weights when the ImageNet file is
    not in the cache (the CPU demo; nothing is downloaded then); ``"error"`` downloads it or stops with one
    line naming the file. The log says which start was used. With ``out_dim=128`` the module has 17,400,900
    parameters (the official extractor's 17,913,900 less the unused fc layer).

    ``channels_last`` (default) keeps weights and activations in NHWC memory order, which the CPU (oneDNN)
    and GPU (cuDNN) convolutions run without reordering: the same numbers (to float rounding), about 16%
    less time for the extractor's forward and backward on a CPU (B=8, S=192). The output is then
    channels_last too, which :func:`gather_pixel_features` reads without a copy.
    """

    def __init__(
        self,
        out_dim: int = 128,
        pretrained: str | os.PathLike[str] | None = None,
        if_missing: Literal["error", "random"] = "error",
        channels_last: bool = True,
    ):
        super().__init__()
        self.out_dim = out_dim
        self.feats = ResNet18Trunk()
        self.psp = PSPModule(512, 1024, (1, 2, 3, 6))
        self.drop_1 = nn.Dropout2d(p=0.3)
        self.up_1 = PSPUpsample(1024, 256)
        self.up_2 = PSPUpsample(256, 64)
        self.up_3 = PSPUpsample(64, 64)
        self.drop_2 = nn.Dropout2d(p=0.15)
        self.final = nn.Sequential(nn.Conv2d(64, out_dim, kernel_size=1), nn.BatchNorm2d(out_dim), nn.PReLU())
        self._load_pretrained(pretrained, if_missing)
        self.channels_last = channels_last
        if channels_last:
            self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # Module.to takes it; the stubs omit it

    def _load_pretrained(
        self, pretrained: str | os.PathLike[str] | None, if_missing: Literal["error", "random"]
    ) -> None:
        if pretrained == CHECKPOINT:
            log.info("rgb_backbone: ResNet-18 trunk from the checkpoint being loaded")
            return
        if pretrained is None:
            log.info("rgb_backbone: ResNet-18 trunk from random weights (pretrained=null)")
            return
        try:
            path = find_weights(pretrained, if_missing)
        except InputError as err:
            raise InputError(
                f"{err} (model.net.rgb_backbone.pretrained=FILE); or pretrained_if_missing=random to start from "
                "random weights (a smoke run, trainer.fast_dev_run=true, does so by itself)"
            ) from None
        if path is None:
            log.warning(
                "rgb_backbone: ResNet-18 trunk from random weights: %s is not in %s (put it there, or set "
                "pretrained_if_missing=error to download it)",
                REGISTRY[str(pretrained)].filename,
                cache_dir(),
            )
            return
        load_resnet18_weights(self, path)
        log.info("rgb_backbone: ResNet-18 trunk from %s", path)

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        if rgb.dim() != 4 or rgb.shape[1] != 3:
            raise ValueError(f"rgb must have shape (B, 3, S, S), got {tuple(rgb.shape)}")
        h, w = rgb.shape[-2:]
        if h % 8 or w % 8:
            raise ValueError(f"rgb crop size must be a multiple of 8 (output stride 8), got {h}x{w}")
        if self.channels_last:
            rgb = rgb.contiguous(memory_format=torch.channels_last)
        p = self.drop_1(self.psp(self.feats(rgb)))
        p = self.drop_2(self.up_1(p))
        p = self.drop_2(self.up_2(p))
        y: torch.Tensor = self.final(self.up_3(p))
        return y


def load_resnet18_weights(module: nn.Module, path: str | os.PathLike[str]) -> None:
    """Load a torchvision-format ResNet-18 state dict file into ``module``'s trunk.

    ``module`` is a :class:`PSPResNet18` (loaded into ``module.feats``) or a :class:`ResNet18Trunk`.
    The file holds keys ``conv1.weight, bn1.*, layer1.0.conv1.weight, ..., fc.weight, fc.bias``
    (e.g. ``resnet18-5c106cde.pth``). ``fc.*`` is ignored (the model has no fc layer); missing
    ``*.num_batches_tracked`` entries (old files) are allowed. Any other missing or unexpected key, or a
    shape mismatch, raises a ``ValueError`` naming the file and the keys.
    """
    trunk = module.feats if isinstance(module, PSPResNet18) else module
    if not isinstance(trunk, ResNet18Trunk):
        raise TypeError(f"expected a PSPResNet18 or ResNet18Trunk, got {type(module).__name__}")
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"ResNet-18 weights file not found: {path}")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, Mapping):
        raise ValueError(f"{path}: expected a state dict (mapping of tensors), got {type(state).__name__}")
    fc_keys = [k for k in state if k.startswith("fc.")]
    if fc_keys:
        log.info("%s: ignoring %s (the RGB extractor has no fc layer)", path, ", ".join(fc_keys))
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    own = trunk.state_dict()
    missing = [k for k in own if k not in state and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        raise ValueError(
            f"{path} is not a torchvision-format ResNet-18 state dict: "
            f"missing keys {missing}, unexpected keys {unexpected}"
        )
    bad = [
        f"{k}: file {tuple(v.shape)} vs model {tuple(own[k].shape)}"
        for k, v in state.items()
        if tuple(v.shape) != tuple(own[k].shape)
    ]
    if bad:
        raise ValueError(f"{path}: shape mismatch for {bad}")
    full = dict(own)
    full.update(state)
    trunk.load_state_dict(full, strict=True)


def gather_pixel_features(feat: torch.Tensor, choose: torch.Tensor) -> torch.Tensor:
    """Pick per-point features from a feature map by flat pixel index.

    Args:
        feat: ``(B, C, H, W)`` feature map (``H = W = S`` for the crops).
        choose: ``(B, N)`` long indices into the row-major flattened ``H*W`` crop.

    Returns:
        ``(B, N, C)``.
    """
    if feat.dim() != 4:
        raise ValueError(f"feat must have shape (B, C, S, S), got {tuple(feat.shape)}")
    b, c, h, w = feat.shape
    if choose.dim() != 2 or choose.shape[0] != b:
        raise ValueError(f"choose must have shape ({b}, N), got {tuple(choose.shape)}")
    if choose.dtype != torch.long:
        raise ValueError(f"choose must be a long tensor, got {choose.dtype}")
    if choose.numel():
        lo, hi = int(choose.min()), int(choose.max())
        if lo < 0 or hi >= h * w:
            raise ValueError(f"choose indices must lie in [0, {h * w - 1}] for a {h}x{w} map; got min {lo}, max {hi}")
    flat = feat.permute(0, 2, 3, 1).reshape(b, h * w, c)  # a view when feat is channels_last
    return torch.gather(flat, 1, choose[:, :, None].expand(b, choose.shape[1], c))
