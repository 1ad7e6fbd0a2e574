"""The loggers' side of a run: :func:`instantiate_loggers`, the wandb run's name, group and id (:func:`wandb_run`,
kept in the run folder so that a resume continues it), :func:`log_config` and :func:`finish_loggers`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, cast

import lightning as L
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.types import RunMode
from hydra.utils import instantiate
from lightning.pytorch.loggers import WandbLogger
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import DictConfig, OmegaConf

from agpose.errors import InputError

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


def finish_loggers(trainer: L.Trainer) -> None:
    """Close the wandb run, so that the next job of a multirun starts its own."""
    if any(type(lg).__name__ == "WandbLogger" for lg in trainer.loggers):
        import wandb

        wandb.finish()
