"""Train AG-Pose: ``python -m agpose.train [overrides]`` (Hydra; configs in ``conf/``).

With no arguments this is the main job: the paper network on the synthetic data (generated on first use)
with the CPU-sized ``recipe=demo``; it trains, evaluates on held-out synthetic instances, prints the metric
table and writes ``metrics.json`` in the run folder. See the README for the paper tables and real data.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import traceback
from pathlib import Path
from typing import Any

import hydra
import lightning as L
import torch
from hydra.utils import instantiate
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger("agpose.train")

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "conf")


class ConfigError(ValueError):
    """A bad configuration value, reported as one line naming the key and the fix."""


def check_config(cfg: DictConfig) -> None:
    """Fail fast on values that would only break later (named by key, with the fix)."""
    kpt = cfg.get("kpt")
    if not isinstance(kpt, int) or kpt < 1:
        raise ConfigError(f"kpt={kpt}: the number of keypoints must be an integer >= 1 (e.g. kpt=96)")
    n = int(cfg.data.num_points)
    ks = cfg.model.net.gafa.K
    ks = list(ks) if OmegaConf.is_list(ks) else [ks]
    for k in ks:
        if not isinstance(k, int) or k < 1 or k > n:
            raise ConfigError(
                f"K={k}: GAFA neighbours must be an integer in 1..data.num_points={n} (e.g. K=16)"
            )
    if kpt > n:
        raise ConfigError(f"kpt={kpt}: more keypoints than points (data.num_points={n})")
    if cfg.data.dataset != "synthetic":
        root = Path(str(cfg.data.root))
        if not root.is_dir():
            raise ConfigError(
                f"data.root={root}: the folder does not exist; point data.root at your NOCS data root "
                "(README, 'Preparing CAMERA25 / REAL275'; check it with `python -m agpose.data.prepare ROOT`)"
            )
    ckpt = cfg.get("ckpt_path")
    if ckpt is not None and not Path(str(ckpt)).is_file():
        raise ConfigError(f"ckpt_path={ckpt}: no such checkpoint file")


def instantiate_dict(node: DictConfig | None) -> list[Any]:
    """Instantiate every ``_target_`` entry of a dict node (loggers, callbacks)."""
    if not node:
        return []
    return [instantiate(v) for v in node.values() if isinstance(v, DictConfig) and "_target_" in v]


def write_metrics(path: Path, cfg: DictConfig, status: str, metrics: dict[str, float] | None,
                  error: str | None = None, extra: dict[str, Any] | None = None) -> None:
    """Write the run's ``metrics.json`` (read by ``agpose.tables``); NaN becomes null. Rank 0 only."""
    if rank_zero_only.rank != 0:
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


def build(cfg: DictConfig, with_callbacks: bool = True) -> tuple[L.LightningDataModule, L.LightningModule, L.Trainer]:
    datamodule = instantiate(cfg.data)
    module = instantiate(cfg.model)
    module.model_config = OmegaConf.to_container(cfg.model.net, resolve=True)
    module.data_shape = {"image_size": int(cfg.data.image_size), "num_points": int(cfg.data.num_points)}
    trainer = instantiate(
        cfg.trainer,
        logger=instantiate_dict(cfg.get("logger")) or False,
        callbacks=instantiate_dict(cfg.get("callbacks")) if with_callbacks else [],
    )
    return datamodule, module, trainer


def train(cfg: DictConfig) -> dict[str, float]:
    """Fit, then test on the configured test split; returns the test metrics."""
    check_config(cfg)
    L.seed_everything(cfg.seed, workers=True)
    datamodule, module, trainer = build(cfg)
    metrics: dict[str, float] = {}
    try:
        if cfg.get("train", True):
            trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"))
        if cfg.get("test", True):
            trainer.test(module, datamodule=datamodule, verbose=False)
            metrics = module.last_metrics.get("test", {})
    finally:
        finish_loggers(trainer)
    return metrics


def finish_loggers(trainer: L.Trainer) -> None:
    """Close the wandb run, so that the next job of a multirun starts its own."""
    if any(type(lg).__name__ == "WandbLogger" for lg in trainer.loggers):
        import wandb

        wandb.finish()


def run(cfg: DictConfig, job: Any) -> dict[str, float]:
    """Run ``job(cfg)`` inside a Hydra job: metrics.json on success, and on failure too (status failed)."""
    out = Path(str(cfg.paths.output_dir)) / "metrics.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        metrics = job(cfg)
    except ConfigError as err:
        write_metrics(out, cfg, "failed", None, error=str(err))
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    except Exception as err:
        write_metrics(out, cfg, "failed", None, error=f"{type(err).__name__}: {err}")
        log.error("job failed: %s\n%s", err, traceback.format_exc())
        raise
    write_metrics(out, cfg, "completed", metrics)
    log.info("metrics written to %s", out)
    return metrics


def hoist_multirun_flag(argv: list[str]) -> list[str]:
    """Move ``-m``/``--multirun`` in front of the overrides: Hydra's parser rejects overrides on both
    sides of the flag, and ``python -m agpose.train +experiment=ablate_kpt -m kpt=16,32`` should work."""
    flags = [a for a in argv if a in ("-m", "--multirun")]
    return flags + [a for a in argv if a not in ("-m", "--multirun")]


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="train")
def main(cfg: DictConfig) -> float | None:
    torch.set_float32_matmul_precision("high")
    metrics = run(cfg, train)
    return metrics.get("mean/5deg2cm")


if __name__ == "__main__":
    sys.argv[1:] = hoist_multirun_flag(sys.argv[1:])
    main()
