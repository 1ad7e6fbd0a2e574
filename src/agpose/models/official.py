"""Load a checkpoint of the official AG-Pose code into the ``official`` preset.

The official checkpoints are plain ``torch.save(Net.state_dict())`` files, with either RGB backbone: the
PSP-ResNet-18 (``rgb_backbone: resnet``) or the frozen DINOv2 ViT-S/14 (``rgb_backbone: dino``, the released
config's default; its checkpoints hold the ViT's weights too). The backbone is read off the keys, and the
keys map onto ``AGPose.from_preset("agpose_official")`` (with ``model/rgb_backbone=dino`` for DINO) by a
fixed renaming:

| official prefix | ours |
|---|---|
| ``rgb_extractor.model.`` (ResNet) | ``rgb_backbone.`` (the unused ``feats.fc.*`` is dropped) |
| ``rgb_extractor.`` (DINOv2: ``cls_token``, ``blocks.i.*``, ...) | ``rgb_backbone.vit.`` (the DINOv2 names) |
| ``feature_mlp.0.`` (DINOv2's 384 -> 128 projection) | ``rgb_backbone.feature_mlp.0.`` |
| ``pts_extractor.SA_modules.i.mlps.j.layerL.conv`` / ``.normlayer.bn`` | ``point_backbone.sa.i.mlps.j.L.conv`` / ``.bn`` |
| ``pts_extractor.FP_modules.i.mlp.layerL.*`` | ``point_backbone.fp.i.mlp.L.*`` |
| ``IAKD.kpt_query`` | ``detector.queries`` |
| ``IAKD.attn_layer.attn_blocks.i.`` | ``detector.blocks.i.`` |
| ``GAFA.GAFA_blocks.i.`` | ``gafa.blocks.i.`` |
| ``nocs_predictor.`` / ``estimator.`` / ``reconstructor.`` | ``nocs_head.`` / ``estimator.`` / ``reconstructor.`` |

Inside the attention blocks the official names ``multihead_attn, norm1, norm2, norm3`` (IAKD) and
``norm1, norm2`` (NOCS head) become ``cross_attn, norm_cross, norm_self, norm_ffn`` and
``norm_self, norm_ffn``; the official FFN has a Dropout at index 2, so its ``ffn.3`` is our ``ffn.2``.
The NOCS bin centres are a constant (not in either state dict).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from os import PathLike

import torch

from agpose.config import compose
from agpose.models.agpose import AGPose

_IAKD_BLOCK = {"multihead_attn": "cross_attn", "norm1": "norm_cross", "norm2": "norm_self", "norm3": "norm_ffn"}
_SELF_BLOCK = {"norm1": "norm_self", "norm2": "norm_ffn"}


def _rename_block(rest: str, names: dict[str, str]) -> str:
    head, _, tail = rest.partition(".")
    if head == "ffn" and tail.startswith("3."):
        return "ffn.2." + tail[2:]
    return f"{names.get(head, head)}.{tail}"


def official_to_ours(key: str) -> str | None:
    """Our state-dict key for an official key; ``None`` for keys that are dropped (the ResNet fc).

    Raises ``KeyError`` for a key that no rule covers.
    """
    if key.startswith("rgb_extractor.model.feats.fc."):
        return None
    if key.startswith("rgb_extractor.model."):
        return "rgb_backbone." + key[len("rgb_extractor.model.") :]
    if key.startswith("rgb_extractor."):  # the DINOv2 ViT, under its release's key names
        return "rgb_backbone.vit." + key[len("rgb_extractor.") :]
    if key.startswith("feature_mlp."):
        return "rgb_backbone." + key
    m = re.fullmatch(r"pts_extractor\.SA_modules\.(\d+)\.mlps\.(\d+)\.layer(\d+)\.(conv|normlayer\.bn)\.(\w+)", key)
    if m:
        i, j, layer, kind, p = m.groups()
        return f"point_backbone.sa.{i}.mlps.{j}.{layer}.{'conv' if kind == 'conv' else 'bn'}.{p}"
    m = re.fullmatch(r"pts_extractor\.FP_modules\.(\d+)\.mlp\.layer(\d+)\.(conv|normlayer\.bn)\.(\w+)", key)
    if m:
        i, layer, kind, p = m.groups()
        return f"point_backbone.fp.{i}.mlp.{layer}.{'conv' if kind == 'conv' else 'bn'}.{p}"
    if key == "IAKD.kpt_query":
        return "detector.queries"
    m = re.fullmatch(r"IAKD\.attn_layer\.attn_blocks\.(\d+)\.(.+)", key)
    if m:
        return f"detector.blocks.{m.group(1)}.{_rename_block(m.group(2), _IAKD_BLOCK)}"
    m = re.fullmatch(r"GAFA\.GAFA_blocks\.(\d+)\.(.+)", key)
    if m:
        return f"gafa.blocks.{m.group(1)}.{m.group(2)}"
    m = re.fullmatch(r"nocs_predictor\.self_attn_layer\.attn_blocks\.(\d+)\.(.+)", key)
    if m:
        return f"nocs_head.self_attn_layer.attn_blocks.{m.group(1)}.{_rename_block(m.group(2), _SELF_BLOCK)}"
    for official, ours in (
        ("nocs_predictor.", "nocs_head."),
        ("estimator.", "estimator."),
        ("reconstructor.", "reconstructor."),
    ):
        if key.startswith(official):
            return ours + key[len(official) :]
    raise KeyError(key)


def convert_official_state_dict(official: dict[str, torch.Tensor], model: AGPose) -> dict[str, torch.Tensor]:
    """Rename an official state dict to ``model``'s keys, checking that every key on both sides is matched
    and every shape agrees. Raises ``ValueError`` listing the offending keys otherwise."""
    ours = model.state_dict()
    converted: dict[str, torch.Tensor] = {}
    unmatched: list[str] = []
    for key, value in official.items():
        if key.startswith("module."):  # saved from a DataParallel / DDP wrapper
            key = key[len("module.") :]
        try:
            target = official_to_ours(key)
        except KeyError:
            unmatched.append(key)
            continue
        if target is None:
            continue
        if target not in ours:
            unmatched.append(f"{key} -> {target}")
            continue
        if tuple(value.shape) != tuple(ours[target].shape):
            raise ValueError(
                f"shape mismatch for official key {key!r} -> {target!r}: checkpoint {tuple(value.shape)}, "
                f"model {tuple(ours[target].shape)} (is the model built with the official preset?)"
            )
        converted[target] = value
    missing = sorted(set(ours) - set(converted))
    if unmatched or missing:
        raise ValueError(
            f"official checkpoint does not map onto the model: {len(unmatched)} unmatched checkpoint key(s) "
            f"{unmatched[:10]}, {len(missing)} model key(s) not provided {missing[:10]}"
        )
    return converted


#: the released NOCS head's last layer: ``cat_num * 3 * bins`` output channels
_NOCS_HEAD_BIAS = "nocs_predictor.atten_mlp.4.bias"


def official_overrides(state: dict[str, torch.Tensor]) -> list[str]:
    """The config overrides that an official state dict was trained with, read off its keys and shapes.

    The image backbone: ``feature_mlp.*`` means DINOv2, set to take every weight from the checkpoint (no
    pretrained file). The category count: the NOCS head's ``cat_num * 3 * bins`` output channels (6 for the
    CAMERA25/REAL275 checkpoints, 10 for HouseCat6D's).
    """
    keys = {k.removeprefix("module."): k for k in state}
    if any(k.startswith("feature_mlp.") for k in keys):
        overrides = ["model/rgb_backbone=dino", "model.net.rgb_backbone.weights=checkpoint"]
    else:
        overrides = ["model/rgb_backbone=resnet", "model.net.rgb_backbone.pretrained=checkpoint"]
    if _NOCS_HEAD_BIAS in keys:
        bins = int(compose("train", ["model=agpose_official"]).model.net.nocs_head.bins)
        channels = state[keys[_NOCS_HEAD_BIAS]].shape[0]
        if channels % (3 * bins):
            raise ValueError(f"{_NOCS_HEAD_BIAS} has {channels} channels, not a multiple of 3 x {bins} bins")
        overrides.append(f"data.num_categories={channels // (3 * bins)}")
    return overrides


def load_official(
    state_dict_or_path: dict[str, torch.Tensor] | str | PathLike[str], overrides: Sequence[str] = ()
) -> AGPose:
    """Build ``AGPose.from_preset("agpose_official", overrides)`` (``conf/model/agpose_official.yaml``, with
    the image backbone and category count of the checkpoint: :func:`official_overrides`) and load an official
    checkpoint into it. No pretrained file is read: the checkpoint holds every weight.

    ``state_dict_or_path``: a state dict or the path of a file saved by the official code (a bare state
    dict, or a dict holding it under ``state_dict`` / ``model``). Returns the model in eval mode.
    """
    if isinstance(state_dict_or_path, (str, PathLike)):
        try:
            state = torch.load(state_dict_or_path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise FileNotFoundError(f"official checkpoint not found: {state_dict_or_path}") from None
        except Exception as err:  # unpickling / zip errors
            raise ValueError(f"cannot read official checkpoint {state_dict_or_path}: {err}") from err
    else:
        state = state_dict_or_path
    if isinstance(state, dict):
        for wrapper in ("state_dict", "model"):
            if wrapper in state and isinstance(state[wrapper], dict):
                state = state[wrapper]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError("expected an official AG-Pose state dict (a mapping of key -> tensor)")
    model = AGPose.from_preset("agpose_official", [*official_overrides(state), *overrides])
    model.load_state_dict(convert_official_state_dict(state, model), strict=True)
    return model.eval()
