"""Fail fast at start, naming the key and the fix, on config values that would only break later (or obscurely):
:func:`check_config` (``agpose.train`` and ``agpose.eval`` run it before building anything)."""

from __future__ import annotations

from collections.abc import Collection
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from agpose.data.layout import layout_of
from agpose.errors import ON_BAD, ConfigError
from agpose.metrics.boxes import IOU_METHODS
from agpose.models.agpose import TEST_ROTATIONS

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
    try:
        layout = layout_of(str(cfg.data.layout))
    except ValueError as err:
        raise ConfigError(f"data.{err}") from None
    if cfg.data.dataset == "synthetic":
        check_synthetic_root(cfg)
    elif not Path(str(cfg.data.root)).is_dir():
        raise ConfigError(f"data.root={cfg.data.root}: the folder does not exist; {layout.root_fix}")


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
