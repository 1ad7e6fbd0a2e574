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
bop            BOP scenes of train/ (agpose.data.bop)            test/ (its annotations)
=============  ==============================================  ====================

The readers are the dataset's layout's (``layout:`` of its file, :func:`agpose.data.layout.layout_of`: the NOCS
tree, HouseCat6D's scenes, or a layout of your own); every setting is a key of ``conf/data/base.yaml``, taken
as one :class:`~agpose.data.datasets.DataConfig`.

``num_categories`` (6 for the NOCS sets, 10 for HouseCat6D) and ``category_set`` (``nocs``, ``housecat6d``: a key
of ``agpose.geometry.CATEGORY_SETS``) say which categories the dataset has; both are checked here, and the
network and metric configs read them from the data config (``data.num_categories``, ``data.category_set``).

Training epochs are ``num_mini_batch_per_epoch`` batches drawn afresh each epoch, as the official code
does: per source, ``num_batches * per-batch count`` frames drawn at random (NOCS: with replacement when the
source has no more frames than that, otherwise without, as the released readers; a layout with ``permute``
(HouseCat6D): permutations, every frame once before any repeats, as the released HouseCat6D reader), one random instance per frame. A mixed batch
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
from typing import Any, cast

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from agpose.data.datasets import DataConfig
from agpose.data.layout import layout_of
from agpose.data.reader import DataError, TestReader, TrainReader, collate_frames
from agpose.data.scenes import existing_run
from agpose.geometry import CATEGORY_SETS

__all__ = ["NOCSDataModule", "EpochBatchSampler", "MixedDataset"]

log = logging.getLogger(__name__)


class MixedDataset(Dataset):
    """Several datasets behind one index space: key ``(source, index, sample_seed)``."""

    def __init__(self, datasets: Sequence[TrainReader]):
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
        *,
        seed: int,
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
    """The data of every dataset, NOCS or HouseCat6D or a layout of your own: training (one instance per
    sample) and testing (one frame per item).

    Args:
        dataset: the dataset's name; with ``settings``, the keys of a file of ``conf/data/`` (a run's config
            passes them all; each is documented in ``conf/data/base.yaml``, the one definition of every data
            setting and its default). A key left out is read from the file of ``conf/data/`` called ``dataset``
            (a Python caller: ``NOCSDataModule("housecat6d", root, batch_size=2)``).
        root: the data root in the dataset's layout (None: the file's, ``data/<...>`` under the working
            directory); the synthetic tree is generated there on first use when missing.
        settings: the other keys (:class:`~agpose.data.datasets.DataConfig`). The readers come from the
            dataset's ``layout`` (:func:`agpose.data.layout.layout_of`), which also checks what only it knows.

    ``batch_size`` is the global batch (official camera_real: 40 = 30 CAMERA + 10 REAL); with several
    processes each draws its share (:meth:`per_process_batch`). ``val_split`` ``test`` validates on the test
    split's own frames: monitoring only, no checkpoint may be selected by it (:attr:`validation_overlaps_test`).
    """

    def __init__(self, dataset: str, root: str | os.PathLike | None = None, **settings: Any):
        super().__init__()
        config = DataConfig.of(dataset, root=root, **settings)
        self.layout_reader = layout_of(config.layout)
        self.layout_reader.check(config)
        self._check_categories(config)
        self.config = config
        self.dataset, self.layout, self.benchmark, self.root = (
            config.dataset,
            config.layout,
            config.benchmark,
            config.root,
        )
        self.category_set, self.sources, self.test_split = config.category_set, config.sources, config.test_split
        self.prepare_items, self.train_categories = config.prepare_items, config.train_categories
        self.per_batch = (
            self._split_batch(config.batch_size, config.mix_ratio) if len(config.sources) == 2 else [config.batch_size]
        )
        self.batch_size, self.num_mini_batch_per_epoch = config.batch_size, config.num_mini_batch_per_epoch
        self.val_split, self.val_max_frames = config.val_split, config.val_max_frames
        self.num_workers, self.pin_memory = config.num_workers, config.pin_memory
        self.persistent_workers = config.persistent_workers and config.num_workers > 0
        self.seed, self.max_bad_fraction = config.seed, config.max_bad_fraction
        self.train_set: MixedDataset | None = None
        self.test_set: TestReader | None = None
        self.val_set: TestReader | None = None

    @staticmethod
    def _check_categories(config: DataConfig) -> None:
        if config.category_set not in CATEGORY_SETS:
            raise ValueError(
                f"category_set={config.category_set!r}: one of {', '.join(CATEGORY_SETS)} (the built-in sets and the "
                "files of conf/categories/: a set of your own is one file there)"
            )
        known = CATEGORY_SETS[config.category_set].categories
        if config.num_categories != len(known):
            raise ValueError(
                f"num_categories={config.num_categories}, but dataset {config.dataset} has {len(known)} categories: "
                f"set it to {len(known)}"
            )
        wanted = config.train_categories
        if wanted is not None and (not wanted or any(c not in known for c in wanted)):
            raise ValueError(
                f"train categories (data.train_categories) must be a non-empty list of {list(known)}, "
                f"got {list(wanted)}"
            )

    @staticmethod
    def _split_batch(batch_size: int, ratio: Sequence[float]) -> list[int]:
        a, b = (float(r) for r in ratio)
        n_cam = int(round(batch_size * a / (a + b)))
        return [n_cam, batch_size - n_cam]

    @property
    def test_split_name(self) -> str:
        """The split the test frames come from: ``CAMERA25`` or ``REAL275``, HouseCat6D ``test`` (the layout's)."""
        return self.layout_reader.test_split_name(self.config)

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

            kwargs = dict(self.config.synthetic or {})
            msg = f"synthetic data not found at {self.root}: generating it ({kwargs})"
            log.warning(msg)  # the console and the job log (once: no print beside it)
            try:
                synthetic.generate(self.root, **kwargs)
            except (FileExistsError, NotADirectoryError) as err:  # a folder of the user's: never written over
                raise DataError(f"data.root: {err}") from None

    def setup(self, stage: str | None = None) -> None:
        self.prepare_data()  # no-op when present; covers use outside a Trainer
        if stage in (None, "fit") and self.train_set is None:
            self.train_set = MixedDataset(self.layout_reader.train_sets(self.config))
        if stage in (None, "fit", "validate") and self.val_set is None:
            self.val_set = self.layout_reader.test_set(self.config, self.validation_split, self.val_max_frames)
        if stage in (None, "test", "predict") and self.test_set is None:
            self.test_set = self.layout_reader.test_set(self.config, self.test_split_name, None)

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
        return EpochBatchSampler(
            sizes, self.per_process_batch(), self.num_mini_batch_per_epoch, seed=self.seed,
            permute=self.layout_reader.permute,
        )  # fmt: skip

    def train_dataloader(self) -> DataLoader:
        if self.train_set is None:
            self.setup("fit")
        assert self.train_set is not None
        sampler = self.train_batch_sampler()
        trainer = getattr(self, "trainer", None)
        if trainer is not None:  # a resumed run: the loader's iterator may be made before on_train_epoch_start
            sampler.set_epoch(trainer.current_epoch)
        return ResumableDataLoader(self.train_set, batch_sampler=sampler, **self._loader_kwargs())

    def _frames_loader(self, ds: TestReader) -> DataLoader:
        return DataLoader(
            ds,
            batch_size=self.config.test_batch_size,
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
