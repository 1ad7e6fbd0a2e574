"""A callback for the DDP test: every process writes its weights and the rotations its augmentation drew.

Used as ``+callbacks.probe._target_=ddp_probe.RankProbe +callbacks.probe.out=DIR`` with ``tests/`` on
PYTHONPATH (tests/test_train.py).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import torch


class RankProbe(L.Callback):
    """Records the point augmentation each training step draws (by wrapping the network's sampler) and
    saves, at the end of training, this process's parameters (at the start and the end) and those draws
    to ``out/rank<r>.pt``."""

    def __init__(self, out: str) -> None:
        self.out = Path(out)
        self.rotations: list[torch.Tensor] = []

    def setup(self, trainer: L.Trainer, module: L.LightningModule, stage: str) -> None:
        from agpose.models import agpose as network

        sample = network.sample_point_augmentation

        def recording(*args: Any, **kwargs: Any) -> Any:
            aug = sample(*args, **kwargs)
            self.rotations.append(aug.rotation.detach().cpu().clone())
            return aug

        network.sample_point_augmentation = recording

    def on_train_start(self, trainer: L.Trainer, module: L.LightningModule) -> None:
        self.initial = {k: v.detach().cpu().clone() for k, v in module.named_parameters()}

    def on_train_end(self, trainer: L.Trainer, module: L.LightningModule) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        torch.save({"initial": self.initial, "final": {k: v.detach().cpu() for k, v in module.named_parameters()},
                    "rotations": self.rotations, "world_size": trainer.world_size, "step": trainer.global_step},
                   self.out / f"rank{trainer.global_rank}.pt")
