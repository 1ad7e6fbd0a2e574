"""Reading the checkpoints that ``agpose.train`` writes, with errors that name the file and the fix.

* :func:`read_checkpoint`: a checkpoint file -> its dict (``state_dict``, ``agpose_model_config``, ...).
* :func:`read_ckpt_path`: the same for the ``ckpt_path`` of a run config, the error naming the key.
* :func:`net_config_for_restore`: the stored network config, built without reading pretrained files (the
  checkpoint holds every weight, the frozen ViT's included).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from agpose.errors import CheckpointError
from agpose.weights import CHECKPOINT


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint of ``agpose.train`` on the CPU, or raise :class:`CheckpointError` naming the file.

    A checkpoint of the released AG-Pose code (its ``Net`` state dict, ResNet or DINOv2 backbone) is read
    with :func:`agpose.models.load_official` and returned in the same form, with the released network's
    config (``conf/model/agpose_official.yaml``) and crop (224), so ``agpose.eval`` and ``agpose.predict``
    take both kinds. Refused, each with its fix: a missing file, an unreadable or truncated one (a job killed
    while writing it), and a file that is neither. Returns the checkpoint dict (``state_dict``, and
    ``agpose_model_config`` / ``agpose_data_shape`` when ``agpose.train`` wrote it).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"{path}: no such checkpoint file (agpose.train writes <run dir>/checkpoints/last.ckpt and "
            "epoch_XXX.ckpt; check the path)"
        )
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:
        first_line = str(err).splitlines()[0] if str(err) else ""
        raise CheckpointError(
            f"{path}: not a readable checkpoint ({type(err).__name__}: {first_line}); it may be truncated (a "
            "copy cut short, a full disk): use another one (e.g. the previous epoch_XXX.ckpt in the same folder)"
        ) from None
    official = _official_state(ckpt)
    if official is not None:
        return _official_as_agpose(path, official)
    if not isinstance(ckpt, dict) or not isinstance(ckpt.get("state_dict"), dict):
        raise CheckpointError(
            f"{path}: not a checkpoint of agpose.train (no 'state_dict' entry) nor of the released AG-Pose "
            "code (no 'IAKD.kpt_query' weight); give a last.ckpt / epoch_XXX.ckpt of agpose.train or a .pth of "
            "the released code"
        )
    if "agpose_model_config" not in ckpt and not any(k.startswith("net.") for k in ckpt["state_dict"]):
        raise CheckpointError(
            f"{path}: holds no agpose.train weights (no 'net.*' keys) and is no checkpoint of the released "
            "AG-Pose code; give a last.ckpt / epoch_XXX.ckpt of agpose.train or a .pth of the released code"
        )
    if isinstance(ckpt.get("agpose_model_config"), dict):
        ckpt["agpose_model_config"] = upgrade_net_config(ckpt["agpose_model_config"])
    return ckpt


#: The block class of each GAFA ``variant`` name, as the network configs of earlier checkpoints wrote it.
_GAFA_VARIANT_BLOCKS = {
    "full": "FullBlock",
    "local": "LocalOnlyBlock",
    "global": "GlobalOnlyBlock",
    "vanilla": "VanillaAttentionBlock",
    "none": "MLPBlock",
}


def upgrade_net_config(net_config: dict[str, Any]) -> dict[str, Any]:
    """A stored network config in today's form: the GAFA of earlier checkpoints named its Table 6 variant
    (``variant: local``, ``heads``, ``tau``), today's names its block class (``block: {_target_, ...}``)."""
    gafa = net_config.get("gafa")
    if not isinstance(gafa, dict) or "variant" not in gafa:
        return net_config
    gafa = dict(gafa)
    variant = gafa.pop("variant")
    block: dict[str, Any] = {"_target_": f"agpose.models.gafa.{_GAFA_VARIANT_BLOCKS[variant]}", "_partial_": True}
    heads, tau = gafa.pop("heads", None), gafa.pop("tau", None)
    if variant == "vanilla" and heads is not None:
        block["heads"] = heads
    if variant in ("full", "local") and tau is not None:
        block["tau"] = tau
    return {**net_config, "gafa": {**gafa, "block": block}}


def _official_state(ckpt: Any) -> dict[str, torch.Tensor] | None:
    """The released code's ``Net`` state dict inside ``ckpt`` (bare, or under ``state_dict`` / ``model``)."""
    if isinstance(ckpt, dict):
        for wrapper in ("state_dict", "model"):
            if isinstance(ckpt.get(wrapper), dict):
                ckpt = ckpt[wrapper]
    if not isinstance(ckpt, dict) or not ({"IAKD.kpt_query", "module.IAKD.kpt_query"} & set(ckpt)):
        return None
    return ckpt


def _official_as_agpose(path: Path, state: dict[str, torch.Tensor]) -> dict[str, Any]:
    """A released-code checkpoint in the form agpose.train writes: ``net.*`` weights, network config, crop."""
    from agpose.config import compose
    from agpose.models.official import load_official, official_overrides

    try:
        net = load_official(state)
    except ValueError as err:
        raise CheckpointError(f"{path}: a checkpoint of the released AG-Pose code that does not load: {err}") from None
    cfg = compose("train", ["model=agpose_official", "recipe=official", *official_overrides(state)])
    return {
        "state_dict": {f"net.{k}": v for k, v in net.state_dict().items()},
        "agpose_model_config": OmegaConf.to_container(cfg.model.net, resolve=True),
        "agpose_data_shape": {"image_size": int(cfg.data.image_size), "num_points": int(cfg.data.num_points)},
        "agpose_official": True,
    }


def read_ckpt_path(cfg: DictConfig) -> dict[str, Any]:
    """:func:`read_checkpoint` of ``cfg.ckpt_path``; its error names the key (``ckpt_path=...: ...``)."""
    try:
        return read_checkpoint(str(cfg.ckpt_path))
    except CheckpointError as err:
        raise CheckpointError(f"ckpt_path={err}") from None


def net_config_for_restore(net_config: dict[str, Any]) -> dict[str, Any]:
    """A copy of a stored network config whose image backbone reads no pretrained file at construction: the
    ResNet trunk and the DINOv2 ViT are filled by the checkpoint (``pretrained`` / ``weights``: ``checkpoint``). Evaluating or predicting from a checkpoint then needs no ImageNet or DINOv2
    file in the cache."""
    config = {**net_config}
    backbone = dict(config.get("rgb_backbone") or {})
    target = str(backbone.get("_target_", ""))
    if target.endswith("PSPResNet18"):
        backbone["pretrained"] = CHECKPOINT
    elif target.endswith("DinoV2Backbone"):
        backbone["weights"] = "checkpoint"
    if backbone:
        config["rgb_backbone"] = backbone
    return config
