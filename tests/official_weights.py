"""Deterministic weights in the layout of the released AG-Pose checkpoints, for the output-parity fixture.

``tests/data/official_outputs/make_official_outputs.py`` loads these weights into the released ``Net`` and
``tests/test_official_outputs.py`` loads the same ones with ``load_official``; both import this module (the
script by its path). Only torch, numpy and the standard library are used here.

Each tensor is drawn from its own generator, seeded with the CRC-32 of its key, so a value depends on its
key and shape only (not on the order of the keys). The scales keep the activations O(1) through the random
network: weights of 2 or more dimensions ``N(0,1) / sqrt(fan_in)``, norm weights ``1 + 0.1 N``, biases and
running means ``0.1 N``, running variances ``U(0.5, 1.5)``, PReLU slopes ``0.25 + 0.05 N``, DINOv2's LayerScale
``0.1 (1 + 0.1 N)`` and its tokens and position embedding ``0.1 N``. Layers fed by coordinates in metres would see
inputs of a few centimetres and pass on almost nothing but their biases, so the geometry would barely reach the
outputs: the columns of the first PointNet++ SA layers that take the offsets inside a ball are divided by the
ball's radius, and other weights of fan-in 3 (GAFA's position encodings, the Reconstructor's and the estimator's
point MLPs, on centred keypoints or NOCS coordinates of about 0.1) are multiplied by 10.

The BatchNorm running statistics drawn here are placeholders. In the image and point backbones, per-channel
offsets would swamp the variation between pixels and points, and the IAKD heatmap would come out flat (every
keypoint at the centroid). A trained network's statistics match its inputs, so the script sets those
BatchNorms' running means and variances to the batch statistics of their inputs on the recorded batch (in the
released network) and stores all BatchNorm statistics with the outputs (:func:`pack_bn_stats`);
:func:`with_bn_stats` puts them back.
"""

from __future__ import annotations

import json
import math
import re
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

DATA = Path(__file__).parent / "data"
#: every key of the released ``Net`` with its shape, per image backbone (``pose_net.rgb_backbone``)
KEY_FILES = {"resnet": DATA / "official_state_keys.json", "dino": DATA / "official_state_keys_dino.json"}
OUTPUTS = DATA / "official_outputs" / "official_outputs.npz"
#: the released data loader's ``transforms.Normalize`` (ImageNet statistics)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
#: ``PointNet2MSG(radii_list=...)`` in the released ``model/Net.py``: per SA level, the radius of each scale
SA_RADII = ((0.01, 0.02), (0.02, 0.04), (0.04, 0.08), (0.08, 0.16))
_SA_FIRST = re.compile(r"pts_extractor\.SA_modules\.(\d+)\.mlps\.(\d+)\.layer0\.conv\.weight")


def deterministic_tensor(name: str, shape: Sequence[int]) -> torch.Tensor:
    """The value of state-dict entry ``name`` with ``shape`` (float32; ``num_batches_tracked``: int64 scalar)."""
    leaf = name.rsplit(".", 1)[-1]
    if leaf == "num_batches_tracked":
        return torch.tensor(1000, dtype=torch.int64)
    shape = tuple(int(s) for s in shape)
    g = torch.Generator().manual_seed(zlib.crc32(name.encode()))
    if leaf == "running_var":
        return 0.5 + torch.rand(shape, generator=g)
    z = torch.randn(shape, generator=g)
    if leaf in ("cls_token", "mask_token", "pos_embed"):
        return 0.1 * z
    if leaf == "gamma":  # DINOv2 LayerScale
        return 0.1 * (1 + 0.1 * z)
    if leaf == "running_mean" or leaf.endswith("bias"):  # also nn.MultiheadAttention's in_proj_bias
        return 0.1 * z
    if len(shape) >= 2:  # Linear / Conv / in_proj weights, IAKD's keypoint queries
        fan_in = math.prod(shape[1:])
        w = z / math.sqrt(fan_in)
        sa = _SA_FIRST.fullmatch(name)
        if sa:  # input channels: the offset to the ball centre (x, y, z), then the features
            w[:, :3] /= SA_RADII[int(sa.group(1))][int(sa.group(2))]
        elif fan_in == 3:  # coordinates in metres
            w *= 10
        return w
    if shape == (1,):  # nn.PReLU of the PSP decoder
        return 0.25 + 0.05 * z
    return 1 + 0.1 * z  # BatchNorm / LayerNorm weights


def official_keys(backbone: str) -> dict[str, list[int]]:
    """The released ``Net``'s keys and shapes for ``backbone`` (``resnet`` or ``dino``)."""
    keys: dict[str, list[int]] = json.loads(KEY_FILES[backbone].read_text())
    return keys


def deterministic_state(keys: Mapping[str, Sequence[int]]) -> dict[str, torch.Tensor]:
    """A state dict with every key of ``keys`` (key -> shape), filled by :func:`deterministic_tensor`."""
    return {name: deterministic_tensor(name, shape) for name, shape in keys.items()}


def state_summary(state: Mapping[str, torch.Tensor]) -> np.ndarray:
    """``(n_tensors, 2)`` float64: the sums of ``|x|`` and of ``x^2`` of every tensor, by sorted key, to spot a
    changed generator (another one moves them by 1e-2 relative or more), while torch's vectorised ``randn``
    differs between SIMD levels only in the last float32 bits (~1e-7 relative; sums of positive terms keep that,
    where a plain sum's cancellation would not). Compare with ``rtol=1e-5``."""
    rows = []
    for name in sorted(state):
        value = state[name].detach().cpu().to(torch.float64)
        rows.append((float(value.abs().sum()), float(value.square().sum())))
    return np.asarray(rows, dtype=np.float64)


def normalise_rgb(image: np.ndarray) -> torch.Tensor:
    """``(B, S, S, 3)`` uint8 crops -> ``(B, 3, S, S)`` float32, ``(x / 255 - mean) / std`` per channel."""
    x = torch.from_numpy(np.ascontiguousarray(image)).permute(0, 3, 1, 2).float() / 255.0
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return ((x - mean) / std).contiguous()


def bn_stat_keys(keys: Mapping[str, object]) -> list[str]:
    """The BatchNorm ``running_mean`` / ``running_var`` keys among ``keys``, sorted."""
    return sorted(k for k in keys if k.endswith((".running_mean", ".running_var")))


def pack_bn_stats(state: Mapping[str, torch.Tensor]) -> np.ndarray:
    """The BatchNorm running statistics of ``state`` as one float32 vector, in :func:`bn_stat_keys` order."""
    return torch.cat([state[k].reshape(-1).float() for k in bn_stat_keys(state)]).numpy()


def with_bn_stats(state: Mapping[str, torch.Tensor], packed: np.ndarray) -> dict[str, torch.Tensor]:
    """``state`` with its BatchNorm running statistics replaced by ``packed`` (from :func:`pack_bn_stats`)."""
    out = dict(state)
    flat = torch.from_numpy(np.asarray(packed, dtype=np.float32))
    offset = 0
    for k in bn_stat_keys(state):
        n = state[k].numel()
        out[k] = flat[offset : offset + n].reshape(state[k].shape).clone()
        offset += n
    if offset != flat.numel():
        raise ValueError(f"{flat.numel()} packed BatchNorm statistics for {offset} entries")
    return out
