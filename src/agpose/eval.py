"""Evaluate a checkpoint: ``python -m agpose.eval ckpt_path=PATH [data=real275 data.root=...]``.

The network is rebuilt from the model config stored in the checkpoint by ``agpose.train`` (so no model
overrides are needed), with the crop size and point count it was trained with; the configured test split is
evaluated with the NOCS protocol, the table printed, and ``metrics.json`` plus the per-frame result pickles
written in the run folder.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
import lightning as L
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf, open_dict

from agpose.train import CONFIG_DIR, ConfigError, finish_loggers, hoist_multirun_flag, instantiate_dict, run

log = logging.getLogger("agpose.eval")


def evaluate(cfg: DictConfig) -> dict[str, float]:
    path = Path(str(cfg.ckpt_path))
    if not path.is_file():
        raise ConfigError(f"ckpt_path={path}: no such checkpoint file (e.g. logs/train/runs/<time>/checkpoints/last.ckpt)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:
        raise ConfigError(f"ckpt_path={path}: not a readable checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
        raise ConfigError(f"ckpt_path={path}: not a Lightning checkpoint of agpose.train (no state_dict)")
    with open_dict(cfg):
        if "agpose_model_config" in ckpt:
            cfg.model.net = OmegaConf.create(ckpt["agpose_model_config"])
        else:
            log.warning("%s has no stored model config: using the configured model", path)
        for key, value in ckpt.get("agpose_data_shape", {}).items():
            if cfg.data[key] != value:
                log.info("data.%s=%s from the checkpoint (configured %s)", key, value, cfg.data[key])
            cfg.data[key] = value
    L.seed_everything(cfg.seed, workers=True)
    datamodule = instantiate(cfg.data)
    module = instantiate(cfg.model)
    missing, unexpected = module.load_state_dict(ckpt["state_dict"], strict=False)
    if missing or unexpected:
        raise ConfigError(
            f"ckpt_path={path}: weights do not match the model ({len(missing)} missing, "
            f"{len(unexpected)} unexpected keys, e.g. {(missing + unexpected)[:3]})"
        )
    trainer = instantiate(cfg.trainer, logger=instantiate_dict(cfg.get("logger")) or False, callbacks=[])
    try:
        trainer.test(module, datamodule=datamodule, verbose=False)
    finally:
        finish_loggers(trainer)
    return module.last_metrics.get("test", {})


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="eval")
def main(cfg: DictConfig) -> float | None:
    metrics = run(cfg, evaluate)
    return metrics.get("mean/5deg2cm")


if __name__ == "__main__":
    sys.argv[1:] = hoist_multirun_flag(sys.argv[1:])
    main()
