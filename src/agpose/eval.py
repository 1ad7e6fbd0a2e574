"""Evaluate a checkpoint: ``python -m agpose.eval ckpt_path=PATH [data=real275 data.root=...]``.

The network is rebuilt from the model config stored in the checkpoint by ``agpose.train`` (so no model
overrides are needed), with the crop size and point count it was trained with; the configured test split is
evaluated with the NOCS protocol, the table printed, and ``metrics.json`` plus the per-frame result pickles
written in the run folder. ``test_rotation=keypoint_fit`` reads the rotation of the same weights from the
keypoint NOCS instead of the pose regressor (``model.net.test_rotation``).
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf, open_dict

from agpose.cli import CONFIG_DIR, prepare_argv
from agpose.errors import ConfigError

# Lightning and torch are imported inside the functions, as in agpose.train: a mistyped command line is refused
# before they load.

log = logging.getLogger("agpose.eval")


def evaluate(cfg: DictConfig) -> tuple[dict[str, float], dict[str, Any]]:
    """Test the checkpoint ``cfg.ckpt_path`` on the configured test split; returns the metrics and, for
    ``metrics.json``, the checkpoint and its optimiser step."""
    import lightning as L

    from agpose.checkpoint import net_config_for_restore, read_ckpt_path
    from agpose.runner import build, check_config, finish_loggers, log_config

    if OmegaConf.is_missing(cfg, "ckpt_path") or cfg.get("ckpt_path") is None:
        raise ConfigError(
            "ckpt_path is required, e.g. python -m agpose.eval ckpt_path=logs/train/runs/<time>/checkpoints/last.ckpt"
        )
    path = Path(str(cfg.ckpt_path))
    ckpt = read_ckpt_path(cfg)
    with open_dict(cfg):
        if "agpose_model_config" in ckpt:
            cfg.model.net = OmegaConf.create(net_config_for_restore(ckpt["agpose_model_config"]))
        else:
            log.warning("%s has no stored model config: using the configured model", path)
        if cfg.get("test_rotation") is not None:  # a readout of the same weights, not a different network
            cfg.model.net.test_rotation = cfg.test_rotation
        for key, value in ckpt.get("agpose_data_shape", {}).items():
            if cfg.data[key] != value:
                log.info("data.%s=%s from the checkpoint (configured %s)", key, value, cfg.data[key])
            cfg.data[key] = value
    check_config(cfg)
    L.seed_everything(cfg.seed, workers=True)
    datamodule, module, trainer = build(cfg, with_callbacks=False)
    missing, unexpected = module.load_state_dict(ckpt["state_dict"], strict=False)
    if missing or unexpected:
        raise ConfigError(
            f"ckpt_path={path}: weights do not match the model ({len(missing)} missing, "
            f"{len(unexpected)} unexpected keys, e.g. {(missing + unexpected)[:3]})"
        )
    try:
        log_config(trainer, cfg)
        trainer.test(module, datamodule=datamodule, verbose=False)
    finally:
        finish_loggers(trainer)
    return module.last_metrics.get("test", {}), {"checkpoint": str(path), "checkpoint_step": ckpt.get("global_step")}


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="eval")
def main(cfg: DictConfig) -> float | None:
    from agpose import joblog
    from agpose.runner import run

    joblog.setup()
    metrics = run(cfg, evaluate)
    return metrics.get("mean/5deg2cm")


if __name__ == "__main__":
    sys.argv[1:] = prepare_argv(sys.argv[1:], "eval")
    main()
