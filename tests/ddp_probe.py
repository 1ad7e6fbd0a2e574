"""A callback for the DDP test: every process writes its weights and the rotations its augmentation drew.

Used as ``+callbacks.probe._target_=ddp_probe.RankProbe +callbacks.probe.out=DIR`` with ``tests/`` on
PYTHONPATH (tests/test_train.py, tests/test_commands.py).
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
        torch.save(
            {
                "initial": self.initial,
                "final": {k: v.detach().cpu() for k, v in module.named_parameters()},
                "rotations": self.rotations,
                "world_size": trainer.world_size,
                "step": trainer.global_step,
            },
            self.out / f"rank{trainer.global_rank}.pt",
        )


class EvalModeTraining(L.Callback):
    """Trains with the network in eval mode: BatchNorm uses (and keeps) its running statistics, dropout and the
    online point augmentation are off. Each sample's loss and gradient then depend on that sample alone, so
    W processes of B/W samples must step exactly as one process of B samples."""

    def on_train_batch_start(self, trainer: L.Trainer, module: L.LightningModule, batch: Any, batch_idx: int) -> None:
        module.net.eval()


class GlobalBatches(L.Callback):
    """Single process only: each training batch is the concatenation of the batches that ranks 0..world-1 of a
    ``world``-process run draw at that step (the data module's sampler, run once per rank)."""

    def __init__(self, world: int = 2) -> None:
        self.world = world

    def setup(self, trainer: L.Trainer, module: L.LightningModule, stage: str) -> None:
        from agpose.data import datamodule as dm_module

        dm, world = trainer.datamodule, self.world

        class UnionOfRanks(dm_module.EpochBatchSampler):
            def __iter__(self):  # type: ignore[override]
                epoch, real = self.epoch, dm_module._rank_and_world
                per_rank = []
                try:
                    for rank in range(world):
                        self.epoch = epoch
                        dm_module._rank_and_world = lambda rank=rank: (rank, world)
                        per_rank.append(list(super().__iter__()))
                finally:
                    dm_module._rank_and_world = real
                for batches in zip(*per_rank):
                    yield [key for batch in batches for key in batch]

        def sampler() -> dm_module.EpochBatchSampler:
            sizes = [len(d) for d in dm.train_set.datasets]
            per_rank = [c // world for c in dm.per_batch]
            return UnionOfRanks(sizes, per_rank, dm.num_mini_batch_per_epoch, seed=dm.seed)

        dm.train_batch_sampler = sampler
