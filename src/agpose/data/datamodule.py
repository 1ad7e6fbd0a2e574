"""``NOCSDataModule``: the Lightning data module of every NOCS setting, built from plain arguments (Hydra).

Datasets (``dataset=``):

=============  ==============================================  ====================
name           training frames                                 test / val frames
=============  ==============================================  ====================
synthetic      CAMERA-like + REAL-like of the generated tree     REAL275-like
camera25       CAMERA train (composed depth)                     CAMERA25
real275        REAL train                                        REAL275
camera_real    CAMERA + REAL in every batch (3:1 by default)     REAL275
housecat6d     HouseCat6D scene*/ (agpose.data.housecat6d)       test_scene*/
=============  ==============================================  ====================

``num_categories`` (6 for the NOCS sets, 10 for HouseCat6D) and ``category_set`` (``nocs``, ``housecat6d``: a key
of ``agpose.geometry.CATEGORY_SETS``) say which categories the dataset has; both are checked here, and the
network and metric configs read them from the data config (``data.num_categories``, ``data.category_set``).

Training epochs are ``num_mini_batch_per_epoch`` batches drawn afresh each epoch, as the official code
does: per source, ``num_batches * per-batch count`` frames drawn at random (NOCS: with replacement when the
source has no more frames than that, otherwise without, as the released readers; HouseCat6D: permutations,
every frame once before any repeats, as the released HouseCat6D reader), one random instance per frame. A mixed batch
holds ``round(batch_size * a / (a + b))`` CAMERA samples then the REAL ones (``mix_ratio=(a, b)``); each
sample's ``domain`` (0 camera, 1 real) lets the module weight losses per domain.

Determinism: :class:`EpochBatchSampler` draws every batch, and a seed for every sample, from
``numpy.random.default_rng([seed, epoch, rank])`` in the main process; the workers build each sample's
generator from its seed. The same ``seed`` gives the same batches whatever ``num_workers`` is.

Multi-GPU: the sampler shards itself (each rank draws ``num_mini_batch_per_epoch`` batches from its own
stream), so run DDP with ``Trainer(use_distributed_sampler=False)``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from agpose.data.datasets import DATASETS
from agpose.data.datasets import Dataset as DatasetSpec
from agpose.data.housecat6d import TEST_SCENES, VAL_SCENES, HouseCat6DTestDataset, HouseCat6DTrainDataset
from agpose.data.nocs import TEST_SPLITS, NOCSTestDataset, NOCSTrainDataset, Source, TestSplit
from agpose.data.reader import DataError, OnBadFrame, collate_frames
from agpose.data.scenes import existing_run
from agpose.geometry import CATEGORY_SETS

__all__ = ["NOCSDataModule", "EpochBatchSampler", "MixedDataset", "VAL_SPLITS"]

log = logging.getLogger(__name__)

#: The values of ``val_split`` per layout: ``test`` (the test split itself: monitoring only) or a split of its own.
VAL_SPLITS: dict[str, tuple[str, ...]] = {"nocs": ("test", *TEST_SPLITS), "housecat6d": ("test", "val")}


class MixedDataset(Dataset):
    """Several datasets behind one index space: key ``(source, index, sample_seed)``."""

    def __init__(self, datasets: Sequence[NOCSTrainDataset | HouseCat6DTrainDataset]):
        self.datasets = list(datasets)

    def __len__(self) -> int:
        return sum(len(d) for d in self.datasets)

    def __getitem__(self, key: tuple[int, int, int]) -> dict[str, Any]:
        source, index, sample_seed = key
        return self.datasets[source][(index, sample_seed)]


def _rank_and_world() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def dataset_spec(
    name: str,
    layout: str | None,
    category_set: str | None,
    benchmark: str | None,
    sources: Sequence[Source] | None,
    test_split: TestSplit | None,
) -> DatasetSpec:
    """The dataset a data config describes (its keys: ``layout`` given), or with no ``layout`` the file of
    ``conf/data/`` called ``name`` (:data:`agpose.data.datasets.DATASETS`; a Python caller), ``test_split`` then
    overriding its own."""
    if layout is not None:
        return DatasetSpec(
            name, layout, category_set or "nocs", benchmark or name, "data", tuple(sources or ()), test_split
        )
    if name not in DATASETS:
        raise ValueError(f"dataset must be one of {', '.join(DATASETS)} (the files of conf/data/), got {name!r}")
    known = DATASETS[name]
    if category_set is not None and category_set != known.category_set:
        raise ValueError(f"category_set={category_set!r}, but dataset {name} has {known.category_set!r}")
    return replace(known, test_split=test_split or known.test_split)


class RankBlockSampler(Sampler[int]):
    """Test frames split over the ranks in contiguous blocks, in order and without padding.

    Rank r of W evaluates frames ``[r n // W, (r + 1) n // W)``: every frame exactly once (a padding
    ``DistributedSampler`` would count some twice in the mAP), and the metric, which evaluates the ranks'
    images rank by rank, sees them in the single-process order. The split is read when iterating, after
    the process group exists.
    """

    def __init__(self, n: int):
        self.n = int(n)

    def _block(self) -> range:
        rank, world = _rank_and_world()
        return range(rank * self.n // world, (rank + 1) * self.n // world)

    def __iter__(self) -> Iterator[int]:
        return iter(self._block())

    def __len__(self) -> int:
        return len(self._block())


class EpochBatchSampler(Sampler):
    """Batches of ``(source, frame, sample_seed)`` keys for :class:`MixedDataset`, redrawn every epoch.

    Args:
        sizes: number of frames of each source.
        per_batch: samples of each source in one batch (the batch is their concatenation, in order).
        num_batches: batches per epoch (``num_mini_batch_per_epoch``); ``None`` for one pass, i.e.
            ``max(1, min(size // count))`` over the sources.
        seed: base seed. The epoch is set by Lightning (``set_epoch``) or counted per ``__iter__``.
        permute: draw each source's frames as permutations (every frame once before any repeats: the released
            HouseCat6D reader shuffles all its frames every epoch); otherwise the released NOCS readers' rule,
            ``choice(size, n, replace=size <= n)``.
    """

    def __init__(
        self,
        sizes: Sequence[int],
        per_batch: Sequence[int],
        num_batches: int | None,
        seed: int = 0,
        permute: bool = False,
    ):
        if len(sizes) != len(per_batch) or not sizes:
            raise ValueError("sizes and per_batch must be non-empty and of equal length")
        if any(c < 0 for c in per_batch) or sum(per_batch) < 1:
            raise ValueError(f"per_batch counts must be >= 0 with a positive sum, got {list(per_batch)}")
        self.sizes, self.per_batch = [int(s) for s in sizes], [int(c) for c in per_batch]
        if num_batches is None:
            num_batches = max(1, min(s // c for s, c in zip(self.sizes, self.per_batch) if c > 0))
        if num_batches < 1:
            raise ValueError(f"num_mini_batch_per_epoch must be >= 1, got {num_batches}")
        self.num_batches, self.seed, self.epoch, self.permute = int(num_batches), int(seed), 0, bool(permute)
        self.batch_size = sum(self.per_batch)
        self.drop_last = True
        self.skip = 0  # batches of the next epoch already trained on (mid-epoch resume); used once

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def resume(self, epoch: int, batches_done: int) -> None:
        """Make the next ``__iter__`` draw epoch ``epoch`` and leave out its first ``batches_done`` batches."""
        if not 0 <= batches_done <= self.num_batches:
            raise ValueError(f"batches_done must be in 0..{self.num_batches}, got {batches_done}")
        self.epoch, self.skip = int(epoch), int(batches_done)

    def __len__(self) -> int:
        return self.num_batches

    def __iter__(self) -> Iterator[list[tuple[int, int, int]]]:
        rank = _rank_and_world()[0]
        rng = np.random.default_rng([self.seed, self.epoch, rank])
        self.epoch += 1  # a later epoch differs even when nobody calls set_epoch
        skip, self.skip = self.skip, 0
        draws = []
        for size, count in zip(self.sizes, self.per_batch):
            n = self.num_batches * count
            if not n:
                picked = np.zeros(0, dtype=np.int64)
            elif self.permute:
                picked = np.concatenate([rng.permutation(size) for _ in range(-(-n // size))])[:n]
            else:
                picked = rng.choice(size, n, replace=size <= n)
            draws.append(picked.reshape(self.num_batches, count))
        seeds = rng.integers(0, 2**63 - 1, size=(self.num_batches, self.batch_size), dtype=np.int64)
        for b in range(skip, self.num_batches):  # the draws above are those of the whole epoch
            batch, col = [], 0
            for source, frames in enumerate(draws):
                for f in frames[b]:
                    batch.append((source, int(f), int(seeds[b, col])))
                    col += 1
            yield batch


class ResumableDataLoader(DataLoader):
    """A training loader over an :class:`EpochBatchSampler` whose place in the epoch goes into checkpoints.

    Lightning saves ``state_dict()`` with every checkpoint and, when it resumes mid-epoch, calls
    ``load_state_dict()`` before it iterates: the sampler then redraws that epoch and leaves out the batches
    already trained on, so a run killed mid-epoch resumes with no lost or repeated optimiser step. (Lightning
    does not prefetch from loaders with a length, so the batches handed out are the batches trained on.)
    """

    #: batches Lightning takes from this epoch (``len(self)`` unless ``limit_train_batches`` cuts it); set by
    #: ``AGPoseModule.on_train_epoch_start``
    epoch_length: int | None = None

    # torch annotates DataLoader.__iter__ with its private iterator class; any iterator serves
    def __iter__(self) -> Iterator[Any]:  # type: ignore[override]
        sampler = cast(EpochBatchSampler, self.batch_sampler)  # DataLoader types it as any batch sampler
        self._epoch, self._done = sampler.epoch, sampler.skip
        for batch in super().__iter__():
            self._done += 1
            yield batch

    def state_dict(self) -> dict[str, int]:
        sampler = cast(EpochBatchSampler, self.batch_sampler)
        return {
            "epoch": getattr(self, "_epoch", sampler.epoch),
            "batches_done": getattr(self, "_done", 0),
            "epoch_length": self.epoch_length or len(sampler),
        }

    def load_state_dict(self, state: dict[str, int]) -> None:
        sampler = cast(EpochBatchSampler, self.batch_sampler)
        epoch, done = int(state["epoch"]), int(state["batches_done"])
        if done >= int(state.get("epoch_length", len(sampler))):
            epoch, done = epoch + 1, 0  # saved after the epoch's last step: Lightning starts the next one
        sampler.resume(epoch, done)


class NOCSDataModule(L.LightningDataModule):
    """NOCS or HouseCat6D data for training (one instance per sample) and testing (one frame per item).

    Args:
        dataset: its name; with ``layout``, ``benchmark``, ``sources``, ``test_split`` and ``prepare_items`` (the keys
            of its file of ``conf/data/``, which the config passes) the dataset; without ``layout``, the file
            of ``conf/data/`` of that name (``synthetic``, ``camera_real``, ``housecat6d``, ...).
        root: data root in the NOCS layout (``docs/nocs-data-format.md``), or the HouseCat6D layout for
            ``housecat6d``. Default ``data`` for the real NOCS sets, ``data/housecat6d`` for ``housecat6d`` and
            ``data/synthetic`` for ``synthetic``, which is generated there on first use when missing.
        image_size: crop size S (224 official, 192 paper).
        num_points: points per instance N.
        batch_size: training samples per (global) batch (official camera_real: 40 = 30 CAMERA + 10 REAL);
            with several processes each draws its share (see :meth:`per_process_batch`).
        mix_ratio: CAMERA : REAL samples per mixed batch (``synthetic`` and ``camera_real``), official 3:1.
        num_mini_batch_per_epoch: training batches per epoch (official 4000); ``None`` for one pass over the
            frames.
        test_batch_size: frames per test/val batch (each a separate dict; see :func:`collate_frames`).
        val_split: the frames that validate: ``test`` (the test split's own frames: monitoring only, no
            checkpoint may be selected by it, :attr:`validation_overlaps_test`), or a split disjoint from the
            test: NOCS ``CAMERA25`` / ``REAL275`` (the one the run does not test on, e.g. CAMERA25 for a REAL275
            run; the synthetic tree's default), HouseCat6D ``val`` (its ``val_scene*`` folders).
        val_max_frames: validate on the first frames of the validation split only (``None``: all of them).
        num_workers, pin_memory, persistent_workers: DataLoader settings (persistent only with workers).
        seed: seed of all data randomness.
        outlier_threshold: ``pc_mask`` threshold (official 0.1).
        fill_holes, point_noise, color_jitter, image_noise: preprocessing options (all on officially).
        min_pixels: a test detection is kept with more than this many valid pixels (official 16).
        on_bad_frame: training frames: ``skip`` (a bad frame is replaced by another draw of the same source,
            counted as ``train/bad_frames`` and logged once per file) or ``raise`` (see :mod:`agpose.data.nocs`).
        on_bad_test_frame: test/val frames: ``raise`` (default: a bad test frame stops the run) or ``skip`` (its
            objects count as misses, logged).
        max_bad_fraction: the training loop stops with an error when more than this share of an epoch's
            draws were bad frames (0.01); one process checks from 100 draws on, DDP at the epoch's end over
            every process's draws.
        test_split: the test split (``CAMERA25`` or ``REAL275``; without ``layout``: overrides the dataset's).
        synthetic: keyword arguments of :func:`agpose.data.synthetic.generate` (``n_train``, ``n_test``,
            ``seed``) used when the synthetic tree is generated.
        num_categories: the dataset's number of categories (6 NOCS, 10 HouseCat6D), ``None`` for no check; the
            network config reads it (``data.num_categories``) so that it cannot disagree with the data.
        category_set: the dataset's category set (``nocs`` or ``housecat6d``), ``None`` for no check; it is also
            the attribute ``category_set``.
        object_aware: HouseCat6D only: ``pc_mask`` from the instances' meshes (True) or all points kept
            (False, the released HouseCat6D training); ``None`` is False there. The NOCS readers always make it.
        train_categories: NOCS datasets only: train on these categories alone (e.g. ``[camera, laptop, mug]``;
            ``None``: all). The test and validation frames keep every category; the metric reports those
            with predictions.
    """

    def __init__(
        self,
        dataset: str = "synthetic",
        root: str | os.PathLike | None = None,
        image_size: int = 224,
        num_points: int = 1024,
        batch_size: int = 24,
        mix_ratio: Sequence[float] = (3, 1),
        num_mini_batch_per_epoch: int | None = None,
        test_batch_size: int = 1,
        val_split: str = "test",
        val_max_frames: int | None = None,
        num_workers: int = 0,
        pin_memory: bool = False,
        persistent_workers: bool = True,
        seed: int = 0,
        outlier_threshold: float = 0.1,
        fill_holes: bool = True,
        point_noise: bool = True,
        color_jitter: bool = True,
        image_noise: bool | int = True,
        min_pixels: int = 16,
        on_bad_frame: OnBadFrame = "skip",
        on_bad_test_frame: OnBadFrame = "raise",
        max_bad_fraction: float = 0.01,
        test_split: TestSplit | None = None,
        synthetic: dict[str, Any] | None = None,
        num_categories: int | None = None,
        category_set: str | None = None,
        object_aware: bool | None = None,
        train_categories: Sequence[str] | None = None,
        layout: str | None = None,
        benchmark: str | None = None,
        sources: Sequence[Source] | None = None,
        prepare_items: Sequence[str] = (),
    ):
        super().__init__()
        spec = dataset_spec(dataset, layout, category_set, benchmark, sources, test_split)
        self._check_args(spec, batch_size, num_categories, object_aware, train_categories, val_split)
        self.dataset, self.layout, self.benchmark = dataset, spec.layout, spec.benchmark
        self.root = Path(root if root is not None else spec.default_root)
        self.category_set = spec.category_set
        self.sources: tuple[Source, ...] = spec.sources
        self.test_split: TestSplit | None = spec.test_split
        self.prepare_items = tuple(prepare_items) or spec.prepare_items
        self.object_aware = bool(object_aware)
        self.per_batch = self._split_batch(batch_size, mix_ratio) if len(self.sources) == 2 else [batch_size]
        self.batch_size = int(batch_size)
        self.num_mini_batch_per_epoch = num_mini_batch_per_epoch
        self.test_batch_size, self.val_max_frames = int(test_batch_size), val_max_frames
        self.val_split = str(val_split)
        self.num_workers, self.pin_memory = int(num_workers), bool(pin_memory)
        self.persistent_workers = bool(persistent_workers) and self.num_workers > 0
        self.seed = int(seed)
        if not 0.0 <= max_bad_fraction <= 1.0:
            raise ValueError(f"max_bad_fraction must be in [0, 1], got {max_bad_fraction}")
        self.max_bad_fraction = float(max_bad_fraction)
        self.train_kwargs: dict[str, Any] = dict(
            image_size=image_size,
            num_points=num_points,
            outlier_threshold=outlier_threshold,
            fill_holes=fill_holes,
            point_noise=point_noise,
            color_jitter=color_jitter,
            image_noise=image_noise,
            on_bad_frame=on_bad_frame,
            seed=seed,
        )
        self.test_kwargs: dict[str, Any] = dict(
            image_size=image_size, num_points=num_points, fill_holes=fill_holes, min_pixels=min_pixels,
            on_bad_frame=on_bad_test_frame, seed=seed,
        )  # fmt: skip
        self.synthetic_kwargs = dict(synthetic or {})
        self.train_categories = None if train_categories is None else [str(c) for c in train_categories]
        self.train_set: MixedDataset | None = None
        self.test_set: NOCSTestDataset | HouseCat6DTestDataset | None = None
        self.val_set: NOCSTestDataset | HouseCat6DTestDataset | None = None

    @staticmethod
    def _check_args(
        spec: DatasetSpec,
        batch_size: int,
        num_categories: int | None,
        object_aware: bool | None,
        train_categories: Sequence[str] | None,
        val_split: str,
    ) -> None:
        if spec.layout not in VAL_SPLITS:
            raise ValueError(f"layout={spec.layout!r} (dataset {spec.name}): must be one of {', '.join(VAL_SPLITS)}")
        if val_split not in VAL_SPLITS[spec.layout]:
            choices = ", ".join(VAL_SPLITS[spec.layout])
            raise ValueError(f"val_split={val_split!r}: dataset {spec.name} validates on one of {choices}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        n = len(CATEGORY_SETS[spec.category_set].categories)
        if num_categories is not None and num_categories != n:
            raise ValueError(
                f"num_categories={num_categories}, but dataset {spec.name} has {n} categories: set it to {n}"
            )
        if spec.layout == "housecat6d" and spec.test_split is not None:
            raise ValueError(
                f"test_split={spec.test_split!r}: housecat6d tests on its test_scene* folders; leave it null"
            )
        if spec.layout != "housecat6d" and object_aware is False:
            raise ValueError("object_aware=False is a HouseCat6D option: the NOCS readers always make pc_mask")
        if train_categories is not None and spec.layout == "housecat6d":
            raise ValueError("train_categories is an option of the NOCS datasets; leave it null for housecat6d")
        known = CATEGORY_SETS[spec.category_set].categories
        if train_categories is not None and (not train_categories or any(c not in known for c in train_categories)):
            raise ValueError(
                f"train categories (data.train_categories) must be a non-empty list of {list(known)}, "
                f"got {list(train_categories)}"
            )

    @staticmethod
    def _split_batch(batch_size: int, ratio: Sequence[float]) -> list[int]:
        a, b = (float(r) for r in ratio)
        if a < 0 or b < 0 or a + b <= 0:
            raise ValueError(f"mix_ratio must be two non-negative numbers, got {list(ratio)}")
        n_cam = int(round(batch_size * a / (a + b)))
        return [n_cam, batch_size - n_cam]

    @property
    def test_split_name(self) -> str:
        """The split the test frames come from: ``CAMERA25`` or ``REAL275``, HouseCat6D ``test``."""
        return "test" if self.layout == "housecat6d" else str(self.test_split)

    @property
    def validation_split(self) -> str:
        """The split the validation frames come from: ``CAMERA25``, ``REAL275``, HouseCat6D ``test`` or ``val``
        (``val_split=test`` resolved to the test split's name)."""
        return self.test_split_name if self.val_split == "test" else self.val_split

    @property
    def validation_overlaps_test(self) -> bool:
        """Whether the validation frames are frames of the test split (then validation is monitoring only)."""
        return self.validation_split == self.test_split_name

    def describe_validation(self) -> str:
        """The validation frames in words, e.g. ``CAMERA25, its first 12 frames``."""
        frames = "all its frames" if self.val_max_frames is None else f"its first {self.val_max_frames} frames"
        return f"{self.validation_split}, {frames}"

    # ------------------------------------------------------------------------------------ lifecycle
    def prepare_data(self) -> None:
        """Generate the synthetic tree when ``dataset=synthetic`` and it is missing (rank 0 only)."""
        if self.dataset == "synthetic" and not (existing_run(self.root) or {}).get("complete"):
            from agpose.data import synthetic

            kwargs = {"n_train": 16, "n_test": 8, "seed": 0, **self.synthetic_kwargs}
            msg = f"synthetic data not found at {self.root}: generating it ({kwargs})"
            log.warning(msg)  # the console and the job log (once: no print beside it)
            try:
                synthetic.generate(self.root, **kwargs)
            except (FileExistsError, NotADirectoryError) as err:  # a folder of the user's: never written over
                raise DataError(f"data.root: {err}") from None

    def setup(self, stage: str | None = None) -> None:
        self.prepare_data()  # no-op when present; covers use outside a Trainer
        if stage in (None, "fit") and self.train_set is None:
            if self.layout == "housecat6d":
                train: list[NOCSTrainDataset | HouseCat6DTrainDataset] = [
                    HouseCat6DTrainDataset(self.root, object_aware=self.object_aware, **self.train_kwargs)
                ]
            else:
                train = [
                    NOCSTrainDataset(self.root, s, categories=self.train_categories, **self.train_kwargs)
                    for s in self.sources
                ]
            self.train_set = MixedDataset(train)
        if stage in (None, "fit", "validate") and self.val_set is None:
            self.val_set = self._test_set(self.validation_split, max_frames=self.val_max_frames)
        if stage in (None, "test", "predict") and self.test_set is None:
            self.test_set = self._test_set(self.test_split_name)

    def _test_set(self, split: str, max_frames: int | None = None) -> NOCSTestDataset | HouseCat6DTestDataset:
        """The frames of ``split``: a NOCS test split, or HouseCat6D ``test`` / ``val`` (scene folders)."""
        if self.layout == "housecat6d":
            scenes = VAL_SCENES if split == "val" else TEST_SCENES
            return HouseCat6DTestDataset(self.root, max_frames=max_frames, scenes=scenes, **self.test_kwargs)
        return NOCSTestDataset(self.root, cast(TestSplit, split), max_frames=max_frames, **self.test_kwargs)

    # ---------------------------------------------------------------------------------- dataloaders
    def _loader_kwargs(self) -> dict[str, Any]:
        return dict(
            num_workers=self.num_workers, pin_memory=self.pin_memory, persistent_workers=self.persistent_workers
        )

    def per_process_batch(self) -> list[int]:
        """Samples of each source per batch on this process.

        ``batch_size`` is the global batch: with W processes each draws ``batch_size / W`` per step (the
        CAMERA:REAL ratio kept on every process), so a multi-GPU run takes the same number of steps, and
        follows the same LR schedule, as the single-GPU recipe.
        """
        world = _rank_and_world()[1]
        if any(c % world for c in self.per_batch):
            raise ValueError(
                f"data.batch_size={self.batch_size} (per source {self.per_batch}) does not split over {world} "
                f"processes: choose a batch size whose per-source counts are multiples of {world}"
            )
        return [c // world for c in self.per_batch]

    def train_batch_sampler(self) -> EpochBatchSampler:
        assert self.train_set is not None, "call setup('fit') first"
        sizes = [len(d) for d in self.train_set.datasets]
        permute = self.layout == "housecat6d"  # the released HouseCat6D reader shuffles every frame each epoch
        return EpochBatchSampler(
            sizes, self.per_process_batch(), self.num_mini_batch_per_epoch, seed=self.seed, permute=permute
        )

    def train_dataloader(self) -> DataLoader:
        if self.train_set is None:
            self.setup("fit")
        assert self.train_set is not None
        sampler = self.train_batch_sampler()
        trainer = getattr(self, "trainer", None)
        if trainer is not None:  # a resumed run: the loader's iterator may be made before on_train_epoch_start
            sampler.set_epoch(trainer.current_epoch)
        return ResumableDataLoader(self.train_set, batch_sampler=sampler, **self._loader_kwargs())

    def _frames_loader(self, ds: NOCSTestDataset | HouseCat6DTestDataset) -> DataLoader:
        return DataLoader(
            ds,
            batch_size=self.test_batch_size,
            sampler=RankBlockSampler(len(ds)),
            collate_fn=collate_frames,
            **self._loader_kwargs(),
        )

    def val_dataloader(self) -> DataLoader:
        if self.val_set is None:
            self.setup("validate")
        assert self.val_set is not None
        return self._frames_loader(self.val_set)

    def test_dataloader(self) -> DataLoader:
        if self.test_set is None:
            self.setup("test")
        assert self.test_set is not None
        return self._frames_loader(self.test_set)

    def predict_dataloader(self) -> DataLoader:
        return self.test_dataloader()
