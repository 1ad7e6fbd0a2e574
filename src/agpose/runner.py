"""The run logic shared by ``agpose.train`` and ``agpose.eval``: config checks, building, one Hydra job.

* :func:`check_config`: fail fast, naming the key and the fix, on bad config values.
* :func:`build`: data module, LightningModule and Trainer from the config.
* :func:`wandb_run`, :func:`log_config`, :func:`finish_loggers`: the loggers' side of a run (the wandb run's
  name, group and id, kept in the run folder so that a resume continues it).
* :func:`run`: one job inside Hydra, with its ``metrics.json`` on success and on failure.
* :class:`SweepReport`: the end of a multirun: its folder, one ``error:`` line per failed job, exit status 2.
"""

from __future__ import annotations

import json
import logging
import math
import re
import sys
import traceback
from collections.abc import Collection
from pathlib import Path
from typing import Any, cast

import lightning as L
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import InstantiationException
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from hydra.utils import instantiate
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import WandbLogger
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import DictConfig, OmegaConf

from agpose import joblog
from agpose.data.bad_frames import BadFrameBudget
from agpose.data.datasets import DATASETS
from agpose.errors import ON_BAD, ConfigError, InputError
from agpose.lit_module import AGPoseModule
from agpose.metrics.boxes import IOU_METHODS
from agpose.models.agpose import TEST_ROTATIONS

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
    ("callbacks.model_checkpoint.every_n_epochs", int, 0, False, "callbacks.model_checkpoint.every_n_epochs=10"),
    (
        "callbacks.last_checkpoint.every_n_train_steps",
        int,
        1,
        False,
        "callbacks.last_checkpoint.every_n_train_steps=200",
    ),
)
#: Keys that take one of a few words.
CHOICE_CHECKS: tuple[tuple[str, Collection[str]], ...] = (
    ("data.dataset", DATASETS),  # read at the check: an entry added to the registry is a choice
    ("data.on_bad_frame", ON_BAD),
    ("data.on_bad_test_frame", ON_BAD),
    ("model.on_nonfinite_loss", ON_BAD),
    ("model.iou", IOU_METHODS),
    ("model.net.test_rotation", TEST_ROTATIONS),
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
    if kpt > n:
        raise ConfigError(f"kpt={kpt}: more keypoints than points (data.num_points={n})")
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
        if not root.is_dir() and DATASETS[cfg.data.dataset].layout == "housecat6d":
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
    from agpose.data.scenes import existing_run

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
    """Instantiate every ``_target_`` entry of a dict node (the callbacks)."""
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


#: Keys that change a run's training budget: set on the command line, the run is not its recipe's.
BUDGET_KEYS = (
    "trainer.max_epochs",
    "trainer.max_steps",
    "trainer.limit_train_batches",
    "trainer.accumulate_grad_batches",
    "data.num_mini_batch_per_epoch",
    "data.batch_size",
)


def training_record(cfg: DictConfig, trainer: L.Trainer) -> dict[str, Any]:
    """What a training run ran, for ``metrics.json`` (``agpose.tables`` marks the runs that are not their
    recipe's): the recipe, whether it was a smoke run (``trainer.fast_dev_run``), the optimiser steps taken
    and planned, and the budget keys set on the command line (:data:`BUDGET_KEYS`). ``as_recipe`` is true
    only for a run of its recipe's full budget."""
    overrides, recipe = [], None
    if HydraConfig.initialized():
        hydra_cfg = HydraConfig.get()
        overrides = list(hydra_cfg.overrides.task)
        recipe = hydra_cfg.runtime.choices.get("recipe")
    budget = [o for o in overrides if o.lstrip("+~").split("=", 1)[0] in BUDGET_KEYS]
    smoke = bool(cfg.trainer.get("fast_dev_run"))
    planned = None if smoke else int(trainer.estimated_stepping_batches)
    steps = int(trainer.global_step)
    return {
        "recipe": recipe,
        "smoke": smoke,
        "steps": steps,
        "planned_steps": planned,
        "budget_overrides": budget,
        "as_recipe": not smoke and not budget and planned is not None and steps >= planned,
    }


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


#: The file of a run folder that keeps its wandb run's id, name and group (``resume=`` continues that run).
WANDB_RUN_FILE = "wandb_run.json"
#: Overrides left out of a wandb run's name: Hydra's and the loggers' settings, paths, the resumed checkpoint.
NAME_SKIPPED_KEYS = ("hydra.", "paths.", "logger.", "data.root", "ckpt_path", "resume")


def wandb_run(cfg: DictConfig) -> dict[str, str | None]:
    """The wandb run of this job: the id, name and group kept in ``<run dir>/wandb_run.json`` by the run that
    started it (a resume continues that run); otherwise no id (wandb makes one), the job's overrides as the
    name (``kpt=32,model/gafa=local``: in a multirun the swept ones; ``task_name`` when there are none) and,
    in a multirun, ``<task_name>/<sweep folder>`` as the group."""
    kept = Path(str(cfg.paths.output_dir)) / WANDB_RUN_FILE
    if kept.is_file():
        try:
            saved = json.loads(kept.read_text())
            return {"id": str(saved["id"]), "name": saved.get("name"), "group": saved.get("group")}
        except (ValueError, KeyError, TypeError) as err:
            raise InputError(
                f"{kept}: not a wandb run record ({type(err).__name__}: {err}); delete it to start a new wandb run"
            ) from None
    if not HydraConfig.initialized():
        return {"id": None, "name": str(cfg.task_name), "group": None}
    hydra_cfg = HydraConfig.get()
    overrides = OverridesParser.create().parse_overrides(list(hydra_cfg.overrides.task))
    shown = [o for o in overrides if not _noisy(o.key_or_group, str(o.value()))]
    group = None
    if hydra_cfg.mode == RunMode.MULTIRUN:
        group = f"{cfg.task_name}/{Path(str(hydra_cfg.sweep.dir)).name}"
        swept = _swept_keys(Path(str(hydra_cfg.sweep.dir)), hydra_cfg.sweeper.get("params") or {})
        shown = [o for o in shown if o.key_or_group in swept] or shown
    name = ",".join(str(o.input_line) for o in shown) or str(cfg.task_name)
    return {"id": None, "name": name, "group": group}


def _noisy(key: str, value: str) -> bool:
    """Whether an override is left out of a run's name: a skipped key, or a path as the value."""
    return key.startswith(NAME_SKIPPED_KEYS) or "/" in value or value.startswith("~")


def _swept_keys(sweep_dir: Path, params: Any) -> set[str]:
    """The keys a multirun sweeps: the experiment file's ``hydra.sweeper.params`` and the sweeps typed on its
    command line (kept in ``<sweep dir>/multirun.yaml``, written by the launcher before the jobs run)."""
    keys = set(params)
    saved = sweep_dir / "multirun.yaml"
    if saved.is_file():
        typed = OmegaConf.select(OmegaConf.load(saved), "hydra.overrides.task", default=[]) or []
        keys |= {o.key_or_group for o in OverridesParser.create().parse_overrides(list(typed)) if o.is_sweep_override()}
    return keys


def instantiate_loggers(cfg: DictConfig) -> list[Any]:
    """Instantiate the ``logger`` node; a WandbLogger's null ``name``, ``group`` and ``id`` come from
    :func:`wandb_run`."""
    loggers = []
    for node in (cfg.get("logger") or {}).values():
        if isinstance(node, DictConfig) and "_target_" in node:
            run = wandb_run(cfg) if str(node._target_).endswith("WandbLogger") else {}
            loggers.append(instantiate(node, **{k: v for k, v in run.items() if node.get(k) is None}))
    return loggers


def log_config(trainer: L.Trainer, cfg: DictConfig) -> None:
    """Give every logger the resolved config as hyperparameters (wandb's run config, the CSV logger's
    hparams.yaml), so the runs of a sweep can be grouped by their settings; keep the wandb run's id, name and
    group in ``<run dir>/wandb_run.json`` (rank 0), for a resume to continue it."""
    hparams = cast(dict[str, Any], OmegaConf.to_container(cfg, resolve=True))  # a DictConfig gives a dict
    for logger in trainer.loggers:
        logger.log_hyperparams(hparams)
        if isinstance(logger, WandbLogger) and rank_zero_only.rank == 0:  # type: ignore[attr-defined]
            experiment = logger.experiment
            record = {"id": experiment.id, "name": experiment.name, "group": experiment.group or None}
            (Path(str(cfg.paths.output_dir)) / WANDB_RUN_FILE).write_text(json.dumps(record, indent=2) + "\n")


def log_run_folder(folder: Path) -> None:
    """Log a run folder's size at the end of a run, with its checkpoints' share (symbolic links not counted)."""
    files = [p for p in folder.rglob("*") if p.is_file() and not p.is_symlink()]
    total = sum(p.stat().st_size for p in files)
    ckpts = sum(p.stat().st_size for p in files if p.suffix == ".ckpt")
    log.info("run folder %s: %.1f MB, of which checkpoints %.1f MB", folder, total / 1e6, ckpts / 1e6)


def finish_loggers(trainer: L.Trainer) -> None:
    """Close the wandb run, so that the next job of a multirun starts its own."""
    if any(type(lg).__name__ == "WandbLogger" for lg in trainer.loggers):
        import wandb

        wandb.finish()


def run(cfg: DictConfig, job: Any) -> dict[str, float]:
    """Run ``job(cfg)`` inside a Hydra job: metrics.json on success, and on failure too (status failed).

    ``job`` returns the metrics and the other fields of ``metrics.json`` (e.g. ``training``, what ran).

    Bad input (:class:`InputError`) prints one ``error:`` line and exits with status 2, and the job log
    holds it too. Inside a multirun a failed job (bad input or any other exception) is logged, recorded in
    its metrics.json and returns no metrics, so the other jobs run; :class:`SweepReport` lists the failed
    jobs at the end of the sweep and exits with status 2 when they all failed on bad input, else 1 (a bug, a
    crash or a killed job: not the user's input). ``metrics.json`` records which (``error_kind``).
    """
    out = Path(str(cfg.paths.output_dir)) / "metrics.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        metrics, extra = job(cfg)
    except InputError as err:
        # an error re-raised from a DataLoader worker carries the worker's traceback: keep its last line
        message = re.sub(r"^[\w.]+Error: ", "", str(err).strip().splitlines()[-1])
        write_metrics(out, cfg, "failed", None, error=message, extra={"error_kind": "input"})
        if _in_multirun():
            log.error("job failed: %s", message)
            return {}
        joblog.to_job_log(logging.ERROR, f"job failed: {message}")  # the console gets the error line below
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2) from None
    except Exception as err:
        write_metrics(out, cfg, "failed", None, error=f"{type(err).__name__}: {err}", extra={"error_kind": "exception"})
        log.error("job failed: %s\n%s", err, traceback.format_exc())
        if _in_multirun():
            return {}
        raise
    write_metrics(out, cfg, "completed", metrics, extra=extra)
    if rank_zero_only.rank == 0:  # type: ignore[attr-defined]  # the other DDP processes write no metrics.json
        log.info("metrics written to %s", out)
    return metrics


def _in_multirun() -> bool:
    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


class SweepReport(Callback):
    """Hydra callback of a multirun (``conf/hydra/default.yaml``), run by the process that launched it:
    prints the sweep folder at start and at end, then one ``error:`` line per failed job (its folder and
    the error of its metrics.json) and exits with status 2 if every failed job failed on bad input, else 1 (as
    a single run would). It reads the job folders, whatever the launcher."""

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        print(f"sweep folder: {config.hydra.sweep.dir}", flush=True)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep = Path(str(config.hydra.sweep.dir))
        failed = failed_jobs(sweep, f"{config.hydra.job.name}.log")
        jobs = len(sweep_jobs(sweep))
        print(
            f"sweep folder: {sweep} ({jobs} jobs, {jobs - len(failed)} completed, {len(failed)} failed; "
            f"its table: python -m agpose.tables {sweep})",
            flush=True,
        )
        for folder, error, _ in failed:
            print(f"error: job {folder.name} ({folder}): {error}", file=sys.stderr, flush=True)
        if failed:
            raise SystemExit(2 if all(kind == "input" for _, _, kind in failed) else 1)


def sweep_jobs(sweep: Path) -> list[tuple[Path, float]]:
    """The job folders of the sweep last run in ``sweep``, in job order, and the time it started: those whose
    ``.hydra/overrides.yaml`` is no older than its ``multirun.yaml`` (folders left by an earlier sweep into
    the same folder are not counted)."""
    marker = sweep / "multirun.yaml"
    start = marker.stat().st_mtime - 1 if marker.is_file() else 0.0
    jobs = [p for p in sweep.iterdir() if _mtime(p / ".hydra" / "overrides.yaml") >= start]
    jobs.sort(key=lambda p: (not p.name.isdigit(), int(p.name) if p.name.isdigit() else 0, p.name))
    return [(p, start) for p in jobs]


def _mtime(path: Path) -> float:
    return path.stat().st_mtime if path.is_file() else -1.0


def failed_jobs(sweep: Path, log_name: str) -> list[tuple[Path, str, str]]:
    """The failed jobs of a sweep folder, their errors and the kind (``input``: bad input; ``exception``: any
    other): status failed in metrics.json, or no metrics.json written by this sweep (an ``exception``)."""
    failed = []
    for folder, start in sweep_jobs(sweep):
        path = folder / "metrics.json"
        if _mtime(path) < start:
            failed.append(
                (folder, f"no metrics.json: the job stopped before its end (see {folder / log_name})", "exception")
            )
            continue
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            failed.append((folder, f"{path} is not readable ({err})", "exception"))
            continue
        if record.get("status") != "completed":
            error = str(record.get("error") or f"status {record.get('status')}")
            failed.append((folder, error, str(record.get("error_kind", "exception"))))
    return failed
