"""The training loop's budget of bad frames: :class:`BadFrameBudget`, a Lightning callback that ``agpose.train``
always adds (``data.on_bad_frame=skip`` replaces a bad training frame by another draw; this counts them and
stops the run past ``data.max_bad_fraction`` of an epoch's draws)."""

from __future__ import annotations

from typing import Any

import lightning as L
import torch

from agpose.data.reader import DataError

__all__ = ["BadFrameBudget", "MIN_DRAWS"]

#: Draws of an epoch before the share of bad frames is checked at every step (it is checked at its end too).
MIN_DRAWS = 100


class BadFrameBudget(L.Callback):
    """Counts the bad frames skipped to draw each training batch (its ``bad_draws``) as ``train/bad_frames``
    (cumulative) and raises :class:`DataError` when more than ``max_bad_fraction`` of an epoch's draws were
    bad: on one process at the step that passes it (from :data:`MIN_DRAWS` draws on) and at the epoch's end;
    under DDP only at the epoch's end, over every process's draws (one all-reduce), so that all processes stop
    together (one that raised alone would leave the others waiting in the next gradient all-reduce), and
    ``train/bad_frames`` is then every process's count since the start.

    ``bad_frames``: this process's count since the start of the run."""

    def __init__(self, max_bad_fraction: float = 0.01) -> None:
        self.max_bad_fraction = float(max_bad_fraction)
        self.bad_frames = 0
        self.epoch_draws = (0, 0)  # bad frames and all frames drawn in this epoch, this process
        self._all, self._all_before = 0, 0  # under DDP: every process's bad frames since the start, to this epoch

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.epoch_draws = (0, 0)
        self._all_before = self._all

    def on_train_batch_start(
        self, trainer: L.Trainer, pl_module: L.LightningModule, batch: Any, batch_idx: int
    ) -> None:
        if isinstance(batch, dict) and "bad_draws" in batch:
            self.count(trainer, pl_module, int(batch["bad_draws"].sum()), int(batch["pts"].shape[0]))

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.check(trainer, pl_module)

    def count(self, trainer: L.Trainer, pl_module: L.LightningModule, bad: int, kept: int) -> None:
        """Count a batch's ``bad`` skipped draws beside its ``kept`` samples."""
        self.bad_frames += bad
        epoch_bad, epoch_all = self.epoch_draws
        self.epoch_draws = (epoch_bad + bad, epoch_all + bad + kept)
        if trainer.world_size == 1:
            pl_module.log("train/bad_frames", float(self.bad_frames), batch_size=kept)
            if self.epoch_draws[1] >= MIN_DRAWS:
                self.check(trainer, pl_module)

    def check(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """Raise :class:`DataError` when more than ``max_bad_fraction`` of this epoch's draws were bad."""
        bad, drawn = self.epoch_draws
        if trainer.world_size > 1:
            counts = torch.tensor([bad, drawn], dtype=torch.float64, device=pl_module.device)  # exact to 2**53
            bad, drawn = (int(v) for v in trainer.strategy.reduce(counts, reduce_op="sum"))
            if drawn:  # the batches counted their draws (data.on_bad_frame=skip)
                self._all = self._all_before + bad
                # the same on every process already: no second collective (rank_zero_only: Lightning's lazy sync of
                # an epoch-level value would run inside rank-dependent callbacks, the progress bar's, and hang),
                # and sync_dist=True tells Lightning it is a value of all processes
                pl_module.log("train/bad_frames", float(self._all), sync_dist=True, rank_zero_only=True)
        if bad and bad > self.max_bad_fraction * drawn:
            where = " (all processes)" if trainer.world_size > 1 else ""
            raise DataError(
                f"{bad} of the {drawn} training frames drawn{where} in epoch {trainer.current_epoch} were bad files "
                f"({100 * bad / drawn:.1f}%, more than data.max_bad_fraction={self.max_bad_fraction:g}): the job log "
                "names each file and its fault; check the data root with `python -m agpose.data.prepare ROOT`, or "
                "raise data.max_bad_fraction"
            )
