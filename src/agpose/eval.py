"""Evaluate a checkpoint: ``python -m agpose.eval [ckpt_path=FILE_OR_RUN_DIR] [data=real275 data.root=...]``.

Which weights: ``ckpt_path`` a checkpoint file, or a run folder (its ``checkpoints/last.ckpt``); left out, the
newest training run under ``logs/train/runs/`` that has one. The log says which file and how its weights were
chosen (:func:`agpose.checkpoint.describe`), and ``metrics.json`` keeps it (``weights``). Weights chosen by a
validation score on the frames about to be scored are refused (``allow_test_selected=true`` scores them anyway,
and the record says so).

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
from agpose.train import run_job

# Lightning and torch are imported inside the functions, as in agpose.train: a mistyped command line is refused
# before they load.

log = logging.getLogger("agpose.eval")


def find_checkpoint(cfg: DictConfig) -> Path:
    """The file to score: ``ckpt_path`` itself, a run folder's ``checkpoints/last.ckpt``, or with no
    ``ckpt_path`` that of the newest run under ``<paths.log_dir>/train/runs/`` that has one."""
    from agpose.errors import CheckpointError

    if cfg.get("ckpt_path") is None:
        runs = Path(str(cfg.paths.log_dir)) / "train" / "runs"
        found = sorted(runs.glob("*/checkpoints/last.ckpt"))
        if not found:
            raise ConfigError(
                f"ckpt_path is not given and no training run under {runs} has checkpoints/last.ckpt; give one, e.g. "
                "python -m agpose.eval ckpt_path=logs/train/runs/<time> (a run folder: its last.ckpt) or a .ckpt file"
            )
        log.info("ckpt_path not given: the newest training run's last weights, %s", found[-1])
        return found[-1]
    path = Path(str(cfg.ckpt_path))
    if not path.is_dir():
        return path
    for candidate in (path / "checkpoints" / "last.ckpt", path / "last.ckpt"):
        if candidate.is_file():
            return candidate
    raise CheckpointError(
        f"ckpt_path={path}: a folder without checkpoints/last.ckpt (a smoke run writes none, a run killed before "
        "its first checkpoint neither); give a run folder that has one, or a .ckpt file"
    )


def checked_weights(cfg: DictConfig, path: Path, ckpt: dict[str, Any], data: Any) -> dict[str, Any]:
    """The weights record of ``ckpt`` (:func:`agpose.checkpoint.weights_of`), refused when the weights were
    chosen on the frames the data module ``data`` tests on, unless ``allow_test_selected`` (then
    ``selected_on_scored``)."""
    from agpose.checkpoint import ALLOW_KEY, check_not_selected_on, describe, weights_of
    from agpose.errors import CheckpointError

    record = weights_of(ckpt, path)
    try:
        check_not_selected_on(record, data.test_split_name, data.root)
    except CheckpointError as err:
        if not cfg.get(ALLOW_KEY):
            raise
        record["selected_on_scored"] = True
        log.warning("%s=true: %s; its numbers are not held-out ones", ALLOW_KEY, str(err).split("; ")[0])
    log.info("scoring %s on %s %s: %s", path, data.dataset, data.test_split_name, describe(record))
    return record


def evaluate(cfg: DictConfig) -> tuple[dict[str, float], dict[str, Any]]:
    """Test the checkpoint :func:`find_checkpoint` gives on the configured test split; returns the metrics
    and, for ``metrics.json``, its weights record (``weights``: file, selection, step, epoch)."""
    import lightning as L

    from agpose.build import build
    from agpose.checkpoint import net_config_for_restore, read_ckpt_path
    from agpose.checks import check_config
    from agpose.loggers import finish_loggers, log_config

    path = find_checkpoint(cfg)
    with open_dict(cfg):
        cfg.ckpt_path = str(path)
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
    record = checked_weights(cfg, path, ckpt, datamodule)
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
    return module.last_metrics.get("test", {}), {"weights": record}


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="eval")
def main(cfg: DictConfig) -> float | None:
    return run_job(cfg, evaluate)


if __name__ == "__main__":
    sys.argv[1:] = prepare_argv(sys.argv[1:], "eval")
    main()
