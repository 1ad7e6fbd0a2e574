"""Data module, LightningModule and Trainer from a run's config: :func:`build` (``agpose.train``, ``agpose.eval``),
with the checks that need the built objects (neighbours, loss terms) and the callbacks a run always has."""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Any, cast

import lightning as L
import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from lightning.pytorch.callbacks import ModelCheckpoint
from omegaconf import DictConfig, OmegaConf

from agpose.data.bad_frames import BadFrameBudget
from agpose.errors import ConfigError, InputError
from agpose.lit_module import AGPoseModule
from agpose.loggers import instantiate_loggers

log = logging.getLogger(__name__)


def instantiate_dict(node: DictConfig | None) -> list[Any]:
    """Instantiate every ``_target_`` entry of a dict node (the callbacks)."""
    if not node:
        return []
    return [instantiate(v) for v in node.values() if isinstance(v, DictConfig) and "_target_" in v]


def build(cfg: DictConfig, with_callbacks: bool = True) -> tuple[L.LightningDataModule, AGPoseModule, L.Trainer]:
    """Instantiate data, model and trainer; a bad value that a constructor refuses becomes a ConfigError."""
    try:
        return _build(cfg, with_callbacks)
    except InstantiationException as err:
        cause = err.__cause__
        if isinstance(cause, InputError):  # a constructor's own one-line error (e.g. a missing weights file)
            raise cause from None
        raise ConfigError(instantiation_message(err)) from None


def instantiation_message(err: InstantiationException) -> str:
    """One line from Hydra's instantiation error: the config node, and the constructor's own message."""
    text = " ".join(line.strip() for line in str(err).splitlines() if line.strip())
    node = re.search(r"full_key: (\S+)", text)
    target = re.search(r"target '([^']+)'", text)
    cause = err.__cause__ or err.__context__
    reason = f"{type(cause).__name__}: {cause}" if cause is not None else re.sub(r"\s*full_key: \S+", "", text)
    where = node.group(1) if node else "config"
    return f"{where}: {reason}" + (f" (in {target.group(1)}); fix the value under {where}" if target else "")


def allow_missing_weights(node: DictConfig, prefix: str = "model") -> list[str]:
    """Set every ``if_missing: error`` under ``node`` to ``random`` (a backbone then starts from random weights,
    and says so in the log, when its pretrained file is not in the cache); returns the keys it changed. A
    ``trainer.fast_dev_run`` smoke run checks the plumbing, so it needs no download."""
    changed = []
    for key in map(str, node):
        value = node[key]
        if isinstance(value, DictConfig):
            changed += allow_missing_weights(value, f"{prefix}.{key}")
        elif key == "if_missing" and value == "error":
            node[key] = "random"
            changed.append(f"{prefix}.{key}")
    return changed


def check_neighbours(net: torch.nn.Module, num_points: int) -> None:
    """Refuse, at start, a feature aggregator that asks for more neighbours per keypoint (its ``K``, read off
    the built module) than the points there are: it would fail at the first forward."""
    for k in getattr(getattr(net, "gafa", None), "K", None) or []:
        if k > num_points:
            raise ConfigError(
                f"K={k}: GAFA neighbours must be an integer in 1..data.num_points={num_points} (e.g. K=16)"
            )


def check_loss_terms(module: AGPoseModule) -> None:
    """Refuse, at start, a loss term that reads a network output the built network does not produce (its
    ``needs``), or that needs more keypoints than the network has (its ``min_keypoints``)."""
    produced = getattr(module.net, "outputs", None)
    if produced is not None:
        for name, keys in module.loss.missing_outputs(produced).items():
            raise ConfigError(
                f"loss.terms.{name}: needs the network output {keys[0]!r}, which this network does not produce "
                f"(it gives {', '.join(produced)}); switch the term off with loss.terms.{name}.weight=0 or use a "
                "network that produces it (the reconstruction terms: model=agpose_official)"
            )
    kpt = getattr(getattr(module.net, "detector", None), "kpt", None)
    if kpt is not None and kpt < module.loss.min_keypoints:
        term = next(n for n, t in module.loss.terms.items() if getattr(t, "min_keypoints", 1) > kpt)
        raise ConfigError(
            f"kpt={kpt}: loss.terms.{term} needs at least {module.loss.min_keypoints} keypoints; use kpt>="
            f"{module.loss.min_keypoints} (the paper: 96) or switch it off (loss.terms.{term}.weight=0, or a loss "
            "set without it: loss=ocd or loss=none)"
        )


def _build(cfg: DictConfig, with_callbacks: bool) -> tuple[L.LightningDataModule, AGPoseModule, L.Trainer]:
    smoke = cfg.trainer.get("fast_dev_run")
    if smoke and (changed := allow_missing_weights(cfg.model)):
        log.info("fast_dev_run: %s=random (a pretrained file missing from the cache: random weights)", changed[0])
    datamodule = instantiate(cfg.data)
    module = instantiate(cfg.model)
    check_neighbours(module.net, int(cfg.data.num_points))
    check_loss_terms(module)
    module.model_config = OmegaConf.to_container(cfg.model.net, resolve=True)
    module.data_shape = {"image_size": int(cfg.data.image_size), "num_points": int(cfg.data.num_points)}
    mix = cfg.data.get("mix_ratio")
    module.batch_shape = {"batch_size": int(cfg.data.batch_size), "mix_ratio": None if mix is None else list(mix)}
    callbacks = instantiate_dict(cfg.get("callbacks")) if with_callbacks else []
    callbacks = monitoring_only(datamodule, callbacks, cfg.trainer)
    if with_callbacks:  # part of the training loop, whatever the callbacks config (callbacks=none included)
        callbacks.append(BadFrameBudget(getattr(datamodule, "max_bad_fraction", 0.01)))
    if cfg.trainer.get("fast_dev_run") and any(isinstance(c, ModelCheckpoint) for c in callbacks):
        # Lightning suppresses them, except save_last at the end of training (a 290 MB last.ckpt)
        callbacks = [c for c in callbacks if not isinstance(c, ModelCheckpoint)]
        log.info("fast_dev_run: no checkpoints are written")
    batches = 1 if smoke is True else int(smoke or 0)
    if batches and getattr(datamodule, "num_workers", 0) > batches:
        # each worker prefetches 2 batches: 8 workers would read 16 batches per stage to run one
        log.info(
            "fast_dev_run: data.num_workers=%d -> %d (it runs %d batch(es) a stage)",
            datamodule.num_workers,
            batches,
            batches,
        )
        datamodule.num_workers = batches
    trainer_cfg: DictConfig = cfg.trainer
    if getattr(datamodule, "pin_memory", False) and not _uses_cuda(trainer_cfg):
        datamodule.pin_memory = False  # pinned memory is for host-to-GPU copies (torch warns without a GPU)
    if trainer_cfg.get("sync_batchnorm") and not _uses_cuda(trainer_cfg):
        # SyncBatchNorm runs on CUDA only: each CPU process normalises over its own share of the batch
        trainer_cfg = cast(DictConfig, OmegaConf.merge(trainer_cfg, {"sync_batchnorm": False}))
        log.info(
            "trainer.sync_batchnorm=false: SyncBatchNorm needs CUDA devices; BatchNorm per process on %s",
            trainer_cfg.get("accelerator"),
        )
    trainer = instantiate(trainer_cfg, logger=instantiate_loggers(cfg) or False, callbacks=callbacks)
    return datamodule, module, trainer


#: The override that validates on frames of a run's own, per test split.
OWN_VALIDATION = {
    "REAL275": "data.val_split=CAMERA25",
    "CAMERA25": "data.val_split=REAL275",
    "test": "data.val_split=val",
}


def monitoring_only(datamodule: Any, callbacks: list[Any], trainer_cfg: DictConfig) -> list[Any]:
    """When the validation frames are the test split's (``data.val_split=test``), validation only monitors:
    the checkpoint callbacks that select by a validation score (``monitor: val/...``) are left out, and the
    log says so once. Returns the callbacks kept."""
    if not getattr(datamodule, "validation_overlaps_test", False) or trainer_cfg.get("limit_val_batches") == 0:
        return callbacks
    selecting = [c for c in callbacks if isinstance(c, ModelCheckpoint) and str(c.monitor or "").startswith("val/")]
    log.info(
        "validation on %s: frames of the test split, so it only monitors: no checkpoint is chosen by it%s; "
        "%s validates on frames of their own",
        datamodule.describe_validation(),
        f" ({', '.join(sorted({Path(c.filename or 'best').name + '.ckpt' for c in selecting}))} not written)"
        if selecting
        else "",
        OWN_VALIDATION.get(datamodule.validation_split, "data.val_split"),
    )
    return [c for c in callbacks if c not in selecting]


def _uses_cuda(trainer_cfg: DictConfig) -> bool:
    """Whether the trainer will run on CUDA devices (``auto`` picks them when present)."""
    accelerator = str(trainer_cfg.get("accelerator", "auto"))
    return accelerator in ("gpu", "cuda") or (accelerator == "auto" and torch.cuda.is_available())
