"""One Hydra job of ``agpose.train`` or ``agpose.eval``: :func:`run` writes its ``metrics.json`` on success and on
failure (:func:`write_metrics`, with :func:`training_record`: what a training ran), and turns bad input into
one ``error:`` line."""

from __future__ import annotations

import json
import logging
import math
import re
import sys
import traceback
from pathlib import Path
from typing import Any

import lightning as L
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import DictConfig

from agpose import joblog
from agpose.errors import InputError

log = logging.getLogger(__name__)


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
        "benchmark": cfg.data.get("benchmark"),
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


def log_run_folder(folder: Path) -> None:
    """Log a run folder's size at the end of a run, with its checkpoints' share (symbolic links not counted)."""
    files = [p for p in folder.rglob("*") if p.is_file() and not p.is_symlink()]
    total = sum(p.stat().st_size for p in files)
    ckpts = sum(p.stat().st_size for p in files if p.suffix == ".ckpt")
    log.info("run folder %s: %.1f MB, of which checkpoints %.1f MB", folder, total / 1e6, ckpts / 1e6)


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
