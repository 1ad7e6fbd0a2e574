"""The run logic shared by ``agpose.train`` and ``agpose.eval``: config checks, building, one Hydra job.

* :func:`check_config`: fail fast, naming the key and the fix, on bad config values.
* :func:`build`: data module, LightningModule and Trainer from the config.
* :func:`log_config`, :func:`finish_loggers`: the loggers' side of a run.
* :func:`run`: one job inside Hydra, with its ``metrics.json`` on success and on failure.
"""

from __future__ import annotations

import json
import logging
import math
import re
import sys
import traceback
from pathlib import Path
from typing import Any, cast

import lightning as L
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from hydra.types import RunMode
from hydra.utils import instantiate
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import DictConfig, OmegaConf

from agpose.errors import ConfigError, InputError
from agpose.lit_module import AGPoseModule

log = logging.getLogger(__name__)


#: Values checked at start: key, type, lowest allowed value (``None``: no bound), whether null is allowed,
#: and an example. Keys absent from a config (e.g. ``model.optimizer`` in eval) are not checked.
VALUE_CHECKS: tuple[tuple[str, type, float | None, bool, str], ...] = (
    ("seed", int, 0, False, "seed=1"),
    ("kpt", int, 1, False, "kpt=96"),
    ("data.batch_size", int, 1, False, "data.batch_size=24"),
    ("data.num_points", int, 1, False, "data.num_points=1024"),
    ("data.image_size", int, 8, False, "data.image_size=192"),
    ("data.num_workers", int, 0, False, "data.num_workers=2"),
    ("data.num_mini_batch_per_epoch", int, 1, True, "data.num_mini_batch_per_epoch=4000"),
    ("data.val_max_frames", int, 1, True, "data.val_max_frames=50"),
    ("trainer.max_epochs", int, -1, True, "trainer.max_epochs=30"),
    ("trainer.max_steps", int, -1, False, "trainer.max_steps=-1"),
    ("trainer.check_val_every_n_epoch", int, 1, True, "trainer.check_val_every_n_epoch=1"),
    ("data.max_bad_fraction", float, -1e-12, False, "data.max_bad_fraction=0.01"),
    ("model.optimizer.lr", float, 0.0, False, "model.optimizer.lr=5e-4"),
    ("model.scheduler.base_lr", float, 0.0, False, "model.scheduler.base_lr=2e-5"),
    ("model.scheduler.max_lr", float, 0.0, False, "model.scheduler.max_lr=5e-4"),
    ("model.scheduler.step_size_up", int, 1, False, "model.scheduler.step_size_up=2000"),
    ("model.num_viz", int, 0, False, "model.num_viz=4"),
    (
        "callbacks.last_checkpoint.every_n_train_steps",
        int,
        1,
        False,
        "callbacks.last_checkpoint.every_n_train_steps=200",
    ),
)
#: Keys that take one of a few words.
CHOICE_CHECKS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("data.dataset", ("synthetic", "camera25", "real275", "camera_real", "housecat6d")),
    ("data.on_bad_frame", ("raise", "skip")),
    ("data.on_bad_test_frame", ("raise", "skip")),
    ("model.on_nonfinite_loss", ("raise", "skip")),
    ("model.iou", ("nocs", "catre", "exact")),
    ("matmul_precision", ("highest", "high", "medium")),
)
_ABSENT = object()


def check_value(key: str, value: Any, kind: type, low: float | None, nullable: bool, example: str) -> None:
    """Raise :class:`ConfigError` unless ``value`` is a ``kind`` >= ``low`` (or null, when allowed)."""
    if value is None and nullable:
        return
    numeric = isinstance(value, (int, float)) if kind is float else isinstance(value, kind)
    ok_type = numeric and not isinstance(value, bool)
    what = "a number" if kind is float else "an integer"
    if not ok_type:
        raise ConfigError(f"{key}={value!r}: must be {what}{' or null' if nullable else ''} (e.g. {example})")
    if low is not None and (value <= low if kind is float else value < low):
        bound = f"> {low:g}" if kind is float else f">= {low}"
        raise ConfigError(f"{key}={value!r}: must be {bound} (e.g. {example})")


def check_config(cfg: DictConfig) -> None:
    """Fail fast, naming the key and the fix, on values that would only break later (or break obscurely)."""
    for key, kind, low, nullable, example in VALUE_CHECKS:
        value = OmegaConf.select(cfg, key, default=_ABSENT)
        if value is not _ABSENT:
            check_value(key, value, kind, low, nullable, example)
    for key, choices in CHOICE_CHECKS:
        value = OmegaConf.select(cfg, key, default=_ABSENT)
        if value is not _ABSENT and value not in choices:
            raise ConfigError(f"{key}={value!r}: must be one of {', '.join(choices)}")
    size = int(cfg.data.image_size)
    if size % 8:
        raise ConfigError(
            f"data.image_size={size}: the RGB crop must be a multiple of 8 (the backbone's output stride), "
            f"e.g. data.image_size={max(8, size // 8 * 8)}"
        )
    kpt, n = cfg.kpt, int(cfg.data.num_points)
    ks = cfg.model.net.gafa.K
    ks = list(ks) if OmegaConf.is_list(ks) else [ks]
    for k in ks:
        if not isinstance(k, int) or isinstance(k, bool) or k < 1 or k > n:
            raise ConfigError(f"K={k}: GAFA neighbours must be an integer in 1..data.num_points={n} (e.g. K=16)")
    if kpt > n:
        raise ConfigError(f"kpt={kpt}: more keypoints than points (data.num_points={n})")
    if kpt < 2 and bool(OmegaConf.select(cfg, "loss.diversity", default=False)):
        raise ConfigError(
            f"kpt={kpt}: the diversity loss (loss.diversity=true) needs at least 2 keypoints; use kpt>=2 "
            "(the paper: 96) or a loss set without it (loss=ocd or loss=none)"
        )
    accelerator = str(OmegaConf.select(cfg, "trainer.accelerator", default="auto"))
    if accelerator in ("gpu", "cuda") and not torch.cuda.is_available():
        raise ConfigError(
            f"trainer.accelerator={accelerator}: this machine has no usable CUDA GPU (torch.cuda.is_available() "
            "is False); leave trainer=default (any device) or use trainer=cpu"
        )
    if cfg.data.dataset == "synthetic":
        check_synthetic_root(cfg)
    else:
        root = Path(str(cfg.data.root))
        if not root.is_dir() and cfg.data.dataset == "housecat6d":
            raise ConfigError(
                f"data.root={root}: the folder does not exist; point data.root at your HouseCat6D root (check it "
                "with `python -m agpose.data.prepare ROOT --dataset housecat6d`; a synthetic stand-in: "
                "`python -m agpose.data.synthetic ROOT --layout housecat6d`)"
            )
        if not root.is_dir():
            raise ConfigError(
                f"data.root={root}: the folder does not exist; point data.root at your NOCS data root "
                "(README, 'Preparing CAMERA25 / REAL275'; check it with `python -m agpose.data.prepare ROOT`)"
            )


def check_synthetic_root(cfg: DictConfig) -> None:
    """The synthetic tree is generated on first use only at its default place (``<data_dir>/synthetic``):
    a ``data.root`` elsewhere must hold a generated tree, so that a typo never fills a new folder."""
    from agpose.data.synthetic import existing_run

    root = Path(str(cfg.data.root)).expanduser()
    default = Path(str(cfg.paths.data_dir)) / "synthetic"
    if root.resolve() == default.resolve() or existing_run(root) is not None:
        return
    raise ConfigError(
        f"data.root={root}: no synthetic data there (no .agpose_synthetic.json); check the path, generate it "
        f"with `python -m agpose.data.synthetic {root}`, or leave data.root out to use {default} (generated "
        "there on first use)"
    )


def instantiate_dict(node: DictConfig | None) -> list[Any]:
    """Instantiate every ``_target_`` entry of a dict node (loggers, callbacks)."""
    if not node:
        return []
    return [instantiate(v) for v in node.values() if isinstance(v, DictConfig) and "_target_" in v]


def write_metrics(
    path: Path,
    cfg: DictConfig,
    status: str,
    metrics: dict[str, float] | None,
    error: str | None = None,
    extra: dict[str, Any] | None = None,
) -> None:
    """Write the run's ``metrics.json`` (read by ``agpose.tables``); NaN becomes null. Rank 0 only."""
    if rank_zero_only.rank != 0:  # type: ignore[attr-defined]  # Lightning sets .rank on the decorator
        return
    clean = None if metrics is None else {k: (None if math.isnan(v) else v) for k, v in metrics.items()}
    record = {
        "status": status,
        "error": error,
        "dataset": str(cfg.data.dataset),
        "table": cfg.get("experiment_table"),
        "metrics": clean,
        **(extra or {}),
    }
    path.write_text(json.dumps(record, indent=2))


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


def _build(cfg: DictConfig, with_callbacks: bool) -> tuple[L.LightningDataModule, AGPoseModule, L.Trainer]:
    datamodule = instantiate(cfg.data)
    module = instantiate(cfg.model)
    module.model_config = OmegaConf.to_container(cfg.model.net, resolve=True)
    module.data_shape = {"image_size": int(cfg.data.image_size), "num_points": int(cfg.data.num_points)}
    mix = cfg.data.get("mix_ratio")
    module.batch_shape = {"batch_size": int(cfg.data.batch_size), "mix_ratio": None if mix is None else list(mix)}
    callbacks = instantiate_dict(cfg.get("callbacks")) if with_callbacks else []
    if cfg.trainer.get("fast_dev_run") and any(isinstance(c, ModelCheckpoint) for c in callbacks):
        # Lightning suppresses them, except save_last at the end of training (a 290 MB last.ckpt)
        callbacks = [c for c in callbacks if not isinstance(c, ModelCheckpoint)]
        log.info("fast_dev_run: no checkpoints are written")
    smoke = cfg.trainer.get("fast_dev_run")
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
    trainer = instantiate(trainer_cfg, logger=instantiate_dict(cfg.get("logger")) or False, callbacks=callbacks)
    return datamodule, module, trainer


def _uses_cuda(trainer_cfg: DictConfig) -> bool:
    """Whether the trainer will run on CUDA devices (``auto`` picks them when present)."""
    accelerator = str(trainer_cfg.get("accelerator", "auto"))
    return accelerator in ("gpu", "cuda") or (accelerator == "auto" and torch.cuda.is_available())


def log_config(trainer: L.Trainer, cfg: DictConfig) -> None:
    """Give every logger the resolved config as hyperparameters (wandb's run config, the CSV logger's
    hparams.yaml), so the runs of a sweep can be grouped by their settings."""
    hparams = cast(dict[str, Any], OmegaConf.to_container(cfg, resolve=True))  # a DictConfig gives a dict
    for logger in trainer.loggers:
        logger.log_hyperparams(hparams)


def finish_loggers(trainer: L.Trainer) -> None:
    """Close the wandb run, so that the next job of a multirun starts its own."""
    if any(type(lg).__name__ == "WandbLogger" for lg in trainer.loggers):
        import wandb

        wandb.finish()


def run(cfg: DictConfig, job: Any) -> dict[str, float]:
    """Run ``job(cfg)`` inside a Hydra job: metrics.json on success, and on failure too (status failed).

    Bad input (:class:`InputError`) prints one ``error:`` line and exits with status 2; inside a multirun it
    is raised instead, so Hydra marks that job failed and runs the others.
    """
    out = Path(str(cfg.paths.output_dir)) / "metrics.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        metrics = job(cfg)
    except InputError as err:
        # an error re-raised from a DataLoader worker carries the worker's traceback: keep its last line
        message = re.sub(r"^[\w.]+Error: ", "", str(err).strip().splitlines()[-1])
        write_metrics(out, cfg, "failed", None, error=message)
        if _in_multirun():
            log.error("job failed: %s", message)
            raise
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2) from None
    except Exception as err:
        write_metrics(out, cfg, "failed", None, error=f"{type(err).__name__}: {err}")
        log.error("job failed: %s\n%s", err, traceback.format_exc())
        raise
    write_metrics(out, cfg, "completed", metrics)
    if rank_zero_only.rank == 0:  # type: ignore[attr-defined]  # the other DDP processes write no metrics.json
        log.info("metrics written to %s", out)
    return metrics


def _in_multirun() -> bool:
    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN
