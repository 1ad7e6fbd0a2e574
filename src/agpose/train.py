"""Train AG-Pose: ``python -m agpose.train [overrides]`` (Hydra; configs in ``conf/``).

With no arguments this is the main job: the paper network on the synthetic data (generated on first use)
with the CPU-sized ``recipe=demo``; it trains, evaluates on held-out synthetic instances, prints the metric
table and writes ``metrics.json`` in the run folder. See the README for the paper tables and real data.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

from agpose.cli import CONFIG_DIR, prepare_argv
from agpose.errors import CheckpointError, ConfigError

# Lightning and torch (about 5 s to import) are imported inside the functions, so that a mistyped command line
# is refused (agpose.cli.prepare_argv) before they load.

log = logging.getLogger("agpose.train")


def check_resume(cfg: DictConfig) -> None:
    """Refuse a ``ckpt_path`` that is missing, damaged, weights only, or of another model than the configured
    one; warn when the crop, the point count, the batch size or the CAMERA:REAL mix differs from the run that
    wrote it (allowed, but not exact)."""
    from agpose.checkpoint import read_ckpt_path

    ckpt = read_ckpt_path(cfg)
    if "optimizer_states" not in ckpt:
        raise CheckpointError(
            f"ckpt_path={cfg.ckpt_path}: holds the weights only (an epoch_XXX.ckpt), not the training state a "
            "resume needs; resume from last.ckpt in the same folder, or evaluate this file with "
            f"`python -m agpose.eval ckpt_path={cfg.ckpt_path}`"
        )
    stored = ckpt.get("agpose_model_config")
    current = OmegaConf.to_container(cfg.model.net, resolve=True)
    if stored is not None and stored != current:
        diff = sorted(_config_diff(stored, current))
        raise ConfigError(
            f"ckpt_path={cfg.ckpt_path}: the checkpoint's model differs from the configured one at "
            f"{', '.join(diff[:4])}{' ...' if len(diff) > 4 else ''}; resume with the overrides of the run that "
            "wrote it (its .hydra/overrides.yaml)"
        )
    shape = {**(ckpt.get("agpose_data_shape") or {}), **(ckpt.get("agpose_batch_shape") or {})}
    changed = [
        f"data.{k}={_plain(cfg.data.get(k))} (the checkpoint's run: {v})"
        for k, v in shape.items()
        if _plain(cfg.data.get(k)) != v
    ]
    if changed:
        log.warning(
            "resuming %s with %s: training goes on, but not as the uninterrupted run would",
            cfg.ckpt_path,
            ", ".join(changed),
        )


def _plain(value: Any) -> Any:
    """A config value as the checkpoint stores it (lists for ListConfig)."""
    return OmegaConf.to_container(value) if OmegaConf.is_config(value) else value


def _config_diff(a: Any, b: Any, prefix: str = "model.net") -> list[str]:
    """The dotted keys at which two nested config containers differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b), key=str) for d in _config_diff(a.get(k), b.get(k), f"{prefix}.{k}")]
    return [] if a == b else [prefix]


def train(cfg: DictConfig) -> tuple[dict[str, float], dict[str, Any]]:
    """Fit, then test on the configured test split; returns the test metrics and, for ``metrics.json``, what
    the training ran (:func:`agpose.runner.training_record`)."""
    import lightning as L
    import torch

    from agpose.build import build
    from agpose.checkpoint import describe
    from agpose.checks import check_config
    from agpose.loggers import finish_loggers, log_config
    from agpose.runner import log_run_folder, training_record

    check_config(cfg)
    # float32 matmuls: "high" lets Ampere and later GPUs use TF32 (conf/train.yaml says what it trades)
    torch.set_float32_matmul_precision(str(cfg.get("matmul_precision", "high")))
    if cfg.get("ckpt_path") is not None:
        check_resume(cfg)
    L.seed_everything(cfg.seed, workers=True)
    datamodule, module, trainer = build(cfg)
    metrics: dict[str, float] = {}
    extra: dict[str, Any] = {"training": None}
    try:
        log_config(trainer, cfg)
        if cfg.get("train", True):
            trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"))
            extra["training"] = training_record(cfg, trainer)
        if cfg.get("test", True):
            extra["weights"] = tested_weights(cfg, trainer)
            log.info("testing %s", describe(extra["weights"]))
            trainer.test(module, datamodule=datamodule, verbose=False)
            metrics = module.last_metrics.get("test", {})
    finally:
        finish_loggers(trainer)
    if trainer.is_global_zero:
        log_run_folder(Path(str(cfg.paths.output_dir)))
    return metrics, extra


def tested_weights(cfg: DictConfig, trainer: Any) -> dict[str, Any]:
    """The record of the weights a training run tests, its final ones: those of ``checkpoints/last.ckpt`` when
    that file holds them (``checkpoint`` its path, else null: a smoke run, or ``train=false``)."""
    import torch

    from agpose.checkpoint import training_position, weights_of

    last = Path(str(cfg.paths.output_dir)) / "checkpoints" / "last.ckpt"
    if cfg.get("train", True) and last.is_file():
        record = weights_of(torch.load(last, map_location="cpu", weights_only=False, mmap=True), last)
        if record.get("step") == trainer.global_step:
            return record
    return {"checkpoint": None, "selection": "last", **training_position(trainer)}


def run_job(cfg: DictConfig, job: Any) -> float | None:
    """The body of the Hydra mains (``agpose.train``, ``agpose.eval``): the job log set up, ``job(cfg)`` run by
    :func:`agpose.runner.run`; returns ``mean/5deg2cm``, the objective a sweep reads (None without it)."""
    from agpose import joblog
    from agpose.runner import run

    joblog.setup()
    metrics = run(cfg, job)
    return metrics.get("mean/5deg2cm")


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="train")
def main(cfg: DictConfig) -> float | None:
    return run_job(cfg, train)


if __name__ == "__main__":
    sys.argv[1:] = prepare_argv(sys.argv[1:], "train")
    main()
