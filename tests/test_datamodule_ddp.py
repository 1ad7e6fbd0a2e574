"""The data module under several processes: global batch split per process, test frames split per rank."""

from __future__ import annotations

from pathlib import Path

import pytest

from agpose.data import datamodule as dm


@pytest.mark.parametrize("world,expected", [(1, [6, 2]), (2, [3, 1])])
def test_global_batch_is_split_per_process(monkeypatch, synthetic_root: Path, world: int, expected: list[int]) -> None:
    monkeypatch.setattr(dm, "_rank_and_world", lambda: (0, world))
    data = dm.NOCSDataModule("synthetic", root=synthetic_root, batch_size=8, mix_ratio=(3, 1), image_size=32)
    assert data.per_process_batch() == expected
    data.setup("fit")
    batch = next(iter(data.train_dataloader()))
    assert len(batch["pts"]) == sum(expected)
    assert batch["domain"].tolist() == [0] * expected[0] + [1] * expected[1]  # the ratio on every process


def test_batch_that_does_not_split_is_refused(monkeypatch, synthetic_root: Path) -> None:
    monkeypatch.setattr(dm, "_rank_and_world", lambda: (0, 4))
    data = dm.NOCSDataModule("synthetic", root=synthetic_root, batch_size=8, mix_ratio=(3, 1))
    with pytest.raises(ValueError, match="data.batch_size=8"):
        data.per_process_batch()


@pytest.mark.parametrize("n,world", [(10, 3), (4, 2), (1, 2)])
def test_rank_blocks_cover_every_frame_once_in_order(monkeypatch, n: int, world: int) -> None:
    frames = []
    for rank in range(world):
        monkeypatch.setattr(dm, "_rank_and_world", lambda rank=rank: (rank, world))
        frames += list(dm.RankBlockSampler(n))
    assert frames == list(range(n))
