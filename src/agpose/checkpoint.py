"""Reading the checkpoints that ``agpose.train`` writes, with errors that name the file and the fix.

* :func:`read_checkpoint`: a checkpoint file -> its dict (``state_dict``, ``agpose_model_config``, ...).
* :func:`read_ckpt_path`: the same for the ``ckpt_path`` of a run config, the error naming the key.
* :func:`net_config_for_restore`: the stored network config, built without reading pretrained files (the
  checkpoint holds every weight, the frozen ViT's included).
* :class:`WeightsCheckpoint`: Lightning's ``ModelCheckpoint`` that writes into each file how its weights were
  chosen (``agpose_weights``); :func:`weights_of` reads that record back (any checkpoint), :func:`describe`
  puts it in words, :func:`check_not_selected_on` refuses weights chosen on the frames about to be scored.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.callbacks import ModelCheckpoint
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


#: The IAKD options an FPS detector of earlier checkpoints took itself (today: under ``matches``).
_FPS_IAKD_KEYS = ("heads", "ffn_dim", "temperature", "norm_first", "self_attention", "ffn")


def upgrade_net_config(net_config: dict[str, Any]) -> dict[str, Any]:
    """A stored network config in today's form: the GAFA of earlier checkpoints named its Table 6 variant
    (``variant: local``, ``heads``, ``tau``), today's names its block class (``block: {_target_, ...}``); their
    FPS detector took IAKD's options, today's names the IAKD it matches (``matches: {_target_, _partial_, ...}``)."""
    detector = net_config.get("detector")
    if (
        isinstance(detector, dict)
        and str(detector.get("_target_", "")).endswith("FPSDetector")
        and "matches" not in detector
    ):
        kept = {k: v for k, v in detector.items() if k not in _FPS_IAKD_KEYS}
        iakd = {k: detector[k] for k in _FPS_IAKD_KEYS if k in detector}
        matches = {
            "_target_": "agpose.models.detectors.IAKD",
            "_partial_": True,
            "num_blocks": detector.get("num_blocks", 4),
        }
        net_config = {**net_config, "detector": {**kept, "matches": {**matches, **iakd}}}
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


# ------------------------------------------------------------------------------- how weights were chosen
#: ``selection`` of a checkpoint: ``last`` (training's newest weights when it was written: the end of an epoch,
#: a step checkpoint, the end of training), ``best`` (the best validation score so far), ``epoch`` (a periodic
#: snapshot); read from other files: ``released`` (the released AG-Pose code's), ``unrecorded`` (agpose.train
#: before the record existed).
SELECTIONS = ("last", "best", "epoch")


class WeightsCheckpoint(ModelCheckpoint):
    """``ModelCheckpoint`` (every argument of Lightning's) plus ``selection`` (:data:`SELECTIONS`): each file it
    writes holds ``agpose_weights``, the record of its weights: ``selection``, ``step``, ``epoch`` and
    ``epoch_complete`` (:func:`training_position`) and, for ``best``, ``monitor``, ``mode``, ``score``,
    ``dataset``, ``val_split`` (the split the score was computed on), ``val_frames`` (its first frames; null:
    all) and ``val_root`` (the data root, resolved)."""

    def __init__(self, *args: Any, selection: str = "last", **kwargs: Any) -> None:
        if selection not in SELECTIONS:
            raise ValueError(f"selection={selection!r}: must be one of {', '.join(SELECTIONS)}")
        super().__init__(*args, **kwargs)
        self.selection = selection

    def record(self, trainer: L.Trainer) -> dict[str, Any]:
        """The ``agpose_weights`` of a file written now."""
        record: dict[str, Any] = {"selection": self.selection, **training_position(trainer)}
        if self.selection == "best":
            data: Any = getattr(trainer, "datamodule", None)
            score = self.current_score
            record.update(
                monitor=self.monitor,
                mode=self.mode,
                score=None if score is None else float(score),
                dataset=getattr(data, "dataset", None),
                val_split=getattr(data, "validation_split", None),
                val_frames=getattr(data, "val_max_frames", None),
                val_root=str(Path(data.root).resolve()) if hasattr(data, "root") else None,
            )
        return record

    def _save_checkpoint(self, trainer: L.Trainer, filepath: str) -> None:
        # every file a ModelCheckpoint writes (top-k, last, periodic) is written here (Lightning 2.x); the module's
        # on_save_checkpoint stores the record (tests/test_train.py reads it back from each kind of file)
        module: Any = trainer.lightning_module  # an AGPoseModule
        module.weights_record = self.record(trainer)
        try:
            super()._save_checkpoint(trainer, filepath)
        finally:
            module.weights_record = None


def training_position(trainer: L.Trainer) -> dict[str, Any]:
    """Where training is: ``step`` (optimiser steps taken), ``epoch`` (0-based, as Lightning's progress bar and
    the ``epoch_XXX.ckpt`` names count: the epoch of the newest step) and ``epoch_complete`` (whether that epoch's
    training batches all ran)."""
    progress: Any = trainer.fit_loop.epoch_progress.current  # a _ProcessedTracker while fitting
    return {
        "step": trainer.global_step,
        "epoch": max(progress.started - 1, 0),
        "epoch_complete": progress.started > 0 and progress.processed == progress.started,
    }


def weights_of(ckpt: dict[str, Any], path: str | Path) -> dict[str, Any]:
    """The record of a checkpoint's weights (as :class:`WeightsCheckpoint` wrote it), with ``checkpoint`` (its
    path); ``selection`` ``released`` for the released code's files, ``unrecorded`` for agpose files without
    a record (then ``step`` and ``epoch`` from Lightning's own keys)."""
    if ckpt.get("agpose_official"):
        return {"checkpoint": str(path), "selection": "released", "step": None, "epoch": None}
    stored = ckpt.get("agpose_weights")
    if isinstance(stored, dict):
        return {"checkpoint": str(path), **stored}
    return {
        "checkpoint": str(path),
        "selection": "unrecorded",
        "step": ckpt.get("global_step"),
        "epoch": ckpt.get("epoch"),
    }


def describe(record: dict[str, Any]) -> str:
    """A weights record in words, e.g. ``the last weights of training (step 350, epoch 6)``."""
    at = "the end of epoch" if record.get("epoch_complete") else "epoch"
    where = f"step {record.get('step')}, {at} {record.get('epoch')}"
    selection = record.get("selection")
    if selection == "last":
        return f"the last weights of training ({where})"
    if selection == "epoch":
        return f"a periodic snapshot ({where})"
    if selection == "best":
        score = record.get("score")
        value = "" if score is None else f" = {score:.4f}"
        return (
            f"the best validation {record.get('monitor')}{value} ({record.get('mode')}) on {record.get('dataset')} "
            f"{record.get('val_split')}, {_frames(record)} ({where})"
        )
    if selection == "released":
        return "the released AG-Pose code's weights"
    return f"weights whose selection is not recorded (an agpose checkpoint from before the record; {where})"


#: The key of ``conf/eval.yaml`` that lets ``agpose.eval`` score weights chosen on the frames it scores.
ALLOW_KEY = "allow_test_selected"


def check_not_selected_on(record: dict[str, Any], split: str, root: str | Path) -> None:
    """Refuse (:class:`CheckpointError`) weights chosen by a score on frames of ``split`` under ``root``: a
    ``best`` record of that split and root, or a ``best.ckpt`` without a record (agpose.train then validated on
    the test split's first frames)."""
    path = record["checkpoint"]
    escape = f"score {Path(path).with_name('last.ckpt')} (the run's last weights), or add {ALLOW_KEY}=true to score these anyway"
    if record.get("selection") == "unrecorded" and Path(path).name == "best.ckpt":
        raise CheckpointError(
            f"ckpt_path={path}: a best.ckpt without a selection record, chosen by agpose.train of that time on "
            f"its test split's first frames: it cannot be scored fairly on a test split; {escape}"
        )
    if record.get("selection") != "best" or record.get("val_split") != split:
        return
    stored_root = record.get("val_root")
    if stored_root is not None and Path(stored_root) != Path(root).resolve():
        return
    raise CheckpointError(
        f"ckpt_path={path}: these weights were chosen by their {record.get('monitor')} on {split} ({_frames(record)}), "
        f"the split this evaluation scores; {escape}"
    )


def _frames(record: dict[str, Any]) -> str:
    frames = record.get("val_frames")
    return "all its frames" if frames is None else f"its first {frames} frames"
