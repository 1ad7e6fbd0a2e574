"""``AGPoseModule``: the LightningModule that trains and evaluates AG-Pose.

Training: one forward of the whole (possibly mixed CAMERA/REAL) batch, the configured ``LossSet``, every
term logged under ``train/<term>``. Validation and test follow the detection-based NOCS protocol: every
kept detection of a frame is one sample of a per-frame batch, the predictions of a frame form one NOCS
result (1-based class ids, ``RT = [R*||s|| | t]``, ``scales = s/||s||``, as the official ``test.py`` writes
them), which goes into the ``NOCSPoseMAP`` metric and into ``<results_dir>/<stage>/results_*.pkl``.
"""

from __future__ import annotations

import io
import logging
import time
from functools import partial
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from PIL import Image
from torch import nn

from agpose.errors import ON_BAD
from agpose.losses import LossSet
from agpose.metrics import NOCSPoseMAP, write_result
from agpose.metrics.functional import TABLE_METRIC_NAMES

log = logging.getLogger(__name__)

_MODEL_INPUTS = ("pts", "rgb", "choose", "category")


def _image_size(path: str) -> tuple[int, int]:
    with Image.open(path) as im:  # reads the header only
        return im.size


def _rgb(path: str) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def _padded(images: list[np.ndarray]) -> list[np.ndarray]:
    """``(H_i, W_i, 3)`` uint8 images padded with white to the largest height and width."""
    h, w = max(i.shape[0] for i in images), max(i.shape[1] for i in images)
    return [np.pad(i, ((0, h - i.shape[0]), (0, w - i.shape[1]), (0, 0)), constant_values=255) for i in images]


def prediction_to_result(frame: dict[str, Any], outputs: dict[str, torch.Tensor] | None) -> dict[str, np.ndarray]:
    """One frame's NOCS result dict from its test item and the model outputs on its K kept detections."""
    k = 0 if outputs is None else outputs["rotation"].shape[0]
    pred_rts = np.tile(np.eye(4, dtype=np.float32), (k, 1, 1))
    pred_scales = np.zeros((k, 3), dtype=np.float32)
    if outputs is not None and k:
        # extents are positive; an untrained network may output negative ones, taken by absolute value
        # (the official code would write them unchanged, which the metric rejects as a non-box)
        size = outputs["size"].detach().float().cpu().abs().clamp_min(1e-6)
        norm = size.norm(dim=1, keepdim=True)
        pred_rts[:, :3, :3] = (outputs["rotation"].detach().float().cpu() * norm[:, None]).numpy()
        pred_rts[:, :3, 3] = outputs["translation"].detach().float().cpu().numpy()
        pred_scales = (size / norm.clamp_min(1e-8)).numpy()

    def arr(key: str, dtype: Any) -> np.ndarray:
        value = frame[key]
        value = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
        return value.astype(dtype)

    return {
        "gt_class_ids": arr("gt_class_ids", np.int32) + 1,
        "gt_bboxes": arr("gt_bboxes", np.int32),
        "gt_RTs": arr("gt_RTs", np.float64),
        "gt_scales": arr("gt_scales", np.float64),
        "gt_handle_visibility": arr("gt_handle_visibility", np.int64),
        "pred_class_ids": arr("pred_class_ids", np.int64) + 1,
        "pred_bboxes": arr("pred_bboxes", np.int32),
        "pred_scores": arr("pred_scores", np.float32),
        "pred_RTs": pred_rts,
        "pred_scales": pred_scales,
    }


def step_seed(seed: int, step: int, rank: int = 0) -> int:
    """The seed of one optimiser step's randomness (point augmentation, dropout) on one process: every rank
    draws its own augmentation, and a resumed run draws what the uninterrupted one drew. Rank 0's seeds are
    those of a single-process run. Torch's CPU generator keeps the low 32 bits of a seed only, so the rank
    enters below them (by the golden-ratio constant, far from the seeds of nearby steps)."""
    return (seed * 1_000_003 + step + rank * 0x9E3779B1) % 2**32


class AGPoseModule(L.LightningModule):
    """Lightning wrapper of an ``AGPose`` network and its loss set.

    Args:
        net: the network (``agpose.models.AGPose``).
        loss: the ``LossSet`` (Table 5's sets; per-domain weights for mixed batches live there).
        optimizer: a partial optimiser, called with the parameters (Hydra ``_partial_: true``).
        scheduler: optional partial LR scheduler, called with the optimiser; stepped every iteration.
        results_dir: where per-frame NOCS result pickles go (``<results_dir>/<stage>/``); ``None``: not saved.
        viz_dir: where validation drawings go (``<viz_dir>/epoch_XXX/``); ``None``: none.
        num_viz: validation frames drawn per epoch.
        seed: seeds the per-step randomness (augmentation, dropout) from ``seed, global_step, rank``
            (:func:`step_seed`), so a run resumed from a checkpoint draws exactly what the uninterrupted run
            would have drawn, and each DDP process draws its own.
        iou: IoU of the metric (``nocs`` as in the paper tables, ``catre``, ``exact``).
        on_nonfinite_loss: ``raise`` stops the run with the step, the batch's frames and the loss terms (no
            checkpoint is written over a good one); ``skip`` skips that optimiser step and counts it
            (``train/skipped_steps``).
        compile: compile the network's dense modules with ``torch.compile`` (in place: checkpoints keep
            their keys; the point backbone's sampling loops stay eager).
        compile_backend: the ``torch.compile`` backend (``inductor``; ``aot_eager`` compiles fast, for checks).
    """

    def __init__(
        self,
        net: nn.Module,
        loss: LossSet,
        optimizer: partial,
        scheduler: partial | None = None,
        results_dir: str | None = None,
        viz_dir: str | None = None,
        num_viz: int = 4,
        seed: int = 0,
        iou: str = "nocs",
        category_set: str = "nocs",
        on_nonfinite_loss: str = "raise",
        compile: bool = False,
        compile_backend: str = "inductor",
    ) -> None:
        super().__init__()
        self.net = net
        self.loss = loss
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.results_dir = Path(results_dir) if results_dir else None
        self.viz_dir = Path(viz_dir) if viz_dir else None
        self.num_viz = num_viz
        self.seed = int(seed)
        # the benchmark's evaluation: its classes, symmetric ids and grids (NOCS, or HouseCat6D's)
        self.val_metric = NOCSPoseMAP(iou=iou, category_set=category_set)
        self.test_metric = NOCSPoseMAP(iou=iou, category_set=category_set)
        if on_nonfinite_loss not in ON_BAD:
            raise ValueError(f"on_nonfinite_loss={on_nonfinite_loss!r}: expected one of {', '.join(ON_BAD)}")
        self.on_nonfinite_loss = on_nonfinite_loss
        self.compile_net, self.compile_backend = compile, compile_backend
        self.skipped_steps = 0
        self.last_metrics: dict[str, dict[str, float]] = {}
        # how the weights of the checkpoint being written were chosen (agpose.checkpoint.WeightsCheckpoint)
        self.weights_record: dict[str, Any] | None = None
        self._frames_seen = 0
        self._val_images: dict[str, list[tuple[str, str]]] = {}  # kind -> (file, frame path) of this validation
        self._epoch_loss: tuple[torch.Tensor | float, int] = (0.0, 0)  # sum (on the device) and count
        self._epoch_start = 0.0
        self._eval_start = 0.0  # when this validation or test began (time.monotonic)

    def setup(self, stage: str) -> None:
        if self.compile_net and not getattr(self, "_compiled", False):
            # the dense parts; the point backbone's sampling loops (FPS, ball query) stay eager
            for name in ("rgb_backbone", "detector", "gafa", "nocs_head", "estimator", "reconstructor"):
                module = getattr(self.net, name, None)
                if module is not None:
                    module.compile(backend=self.compile_backend, dynamic=None)
            self._compiled = True

    # ------------------------------------------------------------------------------------ training
    def on_train_start(self) -> None:
        # a run shorter than the logging interval would log no train/loss at all: log every step then
        batches = self.trainer.num_training_batches
        # log_every_n_steps: set on the Trainer by Lightning's logger connector, not declared by the class
        if isinstance(batches, int) and 0 < batches < self.trainer.log_every_n_steps:  # type: ignore[attr-defined]
            self.trainer.log_every_n_steps = batches  # type: ignore[attr-defined]

    def on_train_epoch_start(self) -> None:
        self._epoch_loss, self._epoch_start = (0.0, 0), time.monotonic()
        # Lightning sets the epoch only on samplers it knows (DistributedSampler-like); the data module's
        # batch sampler draws each epoch's frames from (seed, epoch), so tell it the epoch explicitly (a
        # resumed run then draws what the uninterrupted run drew).
        loader = self.trainer.train_dataloader
        set_epoch = getattr(getattr(loader, "batch_sampler", None), "set_epoch", None)
        if callable(set_epoch):
            set_epoch(self.current_epoch)
        # ResumableDataLoader: the epoch may be cut by limit_train_batches
        if loader is not None and hasattr(loader, "epoch_length"):
            loader.epoch_length = int(min(self.trainer.num_training_batches, len(loader)))

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor | None:
        torch.manual_seed(step_seed(self.seed, self.global_step, self.global_rank))
        outputs = self.net(batch)
        losses = self.loss(outputs, batch)
        b = batch["pts"].shape[0]
        if not torch.isfinite(losses["loss"]):
            terms = {k: float(v) for k, v in losses.items()}
            if self.on_nonfinite_loss == "skip":
                self.skipped_steps += 1
                log.warning(
                    "non-finite loss at step %d %s: step skipped (%d so far)",
                    self.global_step,
                    terms,
                    self.skipped_steps,
                )
                self.log("train/skipped_steps", float(self.skipped_steps), batch_size=b)
                return None  # Lightning skips backward and the optimiser step
            frames = list(batch.get("path", []))
            raise FloatingPointError(
                f"non-finite loss at step {self.global_step}: terms {terms}; frames {frames}. "
                "Set model.on_nonfinite_loss=skip to skip such steps instead."
            )
        for name, value in losses.items():
            key = "train/loss" if name == "loss" else f"train/{name}"
            self.log(key, value.detach(), prog_bar=name == "loss", batch_size=b)
        total, count = self._epoch_loss
        self._epoch_loss = (total + losses["loss"].detach(), count + 1)  # read once per epoch: no sync per step
        return losses["loss"]

    def on_train_epoch_end(self) -> None:
        """Log the epoch's mean loss (``train/loss_epoch``) and one summary line for the job log."""
        total, count = self._epoch_loss
        # the sum and the count over every process's batches: one all-reduce (none on one process)
        local = torch.as_tensor(total, device=self.device)
        local = local.to(torch.promote_types(local.dtype, torch.float32))  # (b)float16 counts are not exact
        sums = self.trainer.strategy.reduce(torch.stack([local, local.new_tensor(count)]), reduce_op="sum")
        total, count = float(sums[0]), int(sums[1])
        if not count:
            return
        mean = total / count
        # already the same on every process: sync_dist's mean over the processes keeps it (to float rounding)
        self.log("train/loss_epoch", mean, sync_dist=True)
        max_epochs = self.trainer.max_epochs if self.trainer.max_epochs not in (None, -1) else "?"
        lr = self.trainer.optimizers[0].param_groups[0]["lr"]
        if self.trainer.is_global_zero:
            log.info(
                "epoch %d/%s: step %d, mean train/loss %.4f over %d batches, lr %.3g, %.0f s",
                self.current_epoch + 1,
                max_epochs,
                self.global_step,
                mean,
                count,
                lr,
                time.monotonic() - self._epoch_start,
            )

    def configure_optimizers(self) -> Any:
        # the trainable parameters only: a frozen backbone (DINOv2) holds no Adam state
        optimizer = self.optimizer_factory(params=[p for p in self.parameters() if p.requires_grad])
        if self.scheduler_factory is None:
            return optimizer
        scheduler = self.scheduler_factory(optimizer=optimizer)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}

    # ----------------------------------------------------------------------------- val and test
    def _predict_frame(self, frame: dict[str, Any]) -> dict[str, torch.Tensor] | None:
        if frame["pts"].shape[0] == 0:
            return None
        return self.net({k: frame[k] for k in _MODEL_INPUTS})

    def _eval_step(self, frames: list[dict[str, Any]], stage: str) -> None:
        metric = self.val_metric if stage == "val" else self.test_metric
        for frame in frames:
            outputs = self._predict_frame(frame)
            result = prediction_to_result(frame, outputs)
            metric.update(result)
            if self.results_dir is not None and not self.trainer.sanity_checking:
                name = Path(str(frame["path"])).as_posix().replace("/", "_")
                write_result(self.results_dir / stage / f"results_{name}.pkl", result)
            if stage == "val" and self._frames_seen < self.num_viz and outputs is not None:
                self._draw(frame, outputs)
            self._frames_seen += 1

    def validation_step(self, frames: list[dict[str, Any]], batch_idx: int) -> None:
        self._eval_step(frames, "val")

    def test_step(self, frames: list[dict[str, Any]], batch_idx: int) -> None:
        self._eval_step(frames, "test")

    def on_validation_epoch_start(self) -> None:
        self._frames_seen, self._eval_start = 0, time.monotonic()
        self._val_images = {}

    def on_test_epoch_start(self) -> None:
        self._frames_seen, self._eval_start = 0, time.monotonic()

    def _finish(self, stage: str) -> None:
        metric = self.val_metric if stage == "val" else self.test_metric
        values = metric.compute()
        metric.reset()
        self.last_metrics[stage] = values
        # NaN stays NaN (a class predicted but absent from the GT, as the reference gives it). The metric gathered
        # every process's frames before computing: the values are the same on every process, and sync_dist's
        # mean over the processes keeps them (to float rounding)
        self.log_dict({f"{stage}/{k}": v for k, v in values.items()}, sync_dist=True)
        if self.trainer.is_global_zero and not self.trainer.sanity_checking:
            seconds = time.monotonic() - self._eval_start
            where = "" if self.trainer.world_size == 1 else " on process 0"
            frames = f"{self._frames_seen} frame{'s' if self._frames_seen != 1 else ''}{where}"
            title = f"{stage} (epoch {self.current_epoch}, {frames} in {seconds:.0f} s)"
            if getattr(self.net, "test_rotation", "regressed") != "regressed":
                title += f", rotation: {self.net.test_rotation} (model.net.test_rotation)"
            log_metric_table(values, title=title)

    def on_validation_epoch_end(self) -> None:
        self._finish("val")
        self._log_val_images()

    def _log_val_images(self) -> None:
        """Log the drawings of this validation to the image loggers (WandbLogger): one list per kind under
        ``val/<kind>``, each image captioned with its frame's path. Images of one size go as their files; a list
        of several sizes (a keypoint strip is as wide as its frame's detections) is padded with white, right and
        bottom, to the largest, since wandb wants one size per list."""
        for kind, drawn in self._val_images.items():
            loggers = [logger for logger in self.loggers if hasattr(logger, "log_image")]
            if not loggers:
                continue
            files, captions = zip(*drawn)
            images: list[Any] = list(files)
            if len({_image_size(f) for f in files}) > 1:
                images = _padded([_rgb(f) for f in files])
            for logger in loggers:
                logger.log_image(key=f"val/{kind}", images=images, step=self.global_step, caption=list(captions))
        self._val_images = {}

    def on_test_epoch_end(self) -> None:
        self._finish("test")

    # ------------------------------------------------------------------------------ drawings
    def _draw(self, frame: dict[str, Any], outputs: dict[str, torch.Tensor]) -> None:
        if self.viz_dir is None or self.trainer.sanity_checking or not self.trainer.is_global_zero:
            return
        from agpose import viz

        # the test readers give each frame its colour image and intrinsics: no dataset's layout is known here
        color, intrinsics = frame.get("color_path"), frame.get("intrinsics")
        if not color or intrinsics is None or not Path(color).is_file():
            log.warning("frame %s: no colour image (%s); validation drawing skipped", frame.get("path"), color)
            return
        image = np.asarray(Image.open(color).convert("RGB"))
        outputs = {k: v.detach().cpu() for k, v in outputs.items()}
        name = Path(str(frame["path"])).as_posix().replace("/", "_")
        out_dir = self.viz_dir / f"epoch_{self.current_epoch:03d}"
        drawings = viz.draw_validation_frame(image, frame, outputs, intrinsics, frame.get("category_set", "nocs"))
        for kind, drawing in drawings.items():
            # JPEG: a PNG of these noisy crops is 230 KB, and wandb keeps a copy of each (the file as it is)
            path = viz.save_image(drawing, out_dir / f"{name}_{kind}.jpg")
            self._val_images.setdefault(kind, []).append((str(path), str(frame["path"])))

    # ----------------------------------------------------------------------------- checkpoints
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """Store the network config and the crop/point sizes, so ``agpose.eval`` rebuilds the same model, and
        how the file's weights were chosen (``agpose_weights``: :func:`agpose.checkpoint.weights_of`), and the
        category set the class ids number (``agpose_category_set``)."""
        stored = (
            ("weights_record", "agpose_weights"),
            ("model_config", "agpose_model_config"),
            ("data_shape", "agpose_data_shape"),  # what eval and predict rebuild the inputs with
            ("batch_shape", "agpose_batch_shape"),  # what a resume compares (training batches only)
        )
        for attr, key in stored:
            value = getattr(self, attr, None)
            if value is not None:
                checkpoint[key] = value
        checkpoint["agpose_category_set"] = self.val_metric.category_set.name  # what predict names the classes by


def log_metric_table(values: dict[str, float], title: str) -> None:
    """Log the NOCS metric table (per category and mean, x100, the paper's columns) as text, so that it is
    on the console and in the job log alike."""
    from rich.console import Console

    from agpose.metrics.table import render

    shown = {k: v for k, v in values.items() if k.rsplit("/", 1)[-1] in TABLE_METRIC_NAMES}
    text = io.StringIO()
    console = Console(file=text, width=100, color_system=None)
    console.print(render(shown, ""))
    log.info("%s\n%s", title, text.getvalue().rstrip())
