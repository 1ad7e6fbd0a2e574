"""agpose.data.png.imread gives cv2.imread's array for every file: by libspng for the plain 8-bit PNGs (grey, RGB,
RGBA), by OpenCV for the rest (16 bits, palette, transparency chunk, grey + alpha, other formats, broken files)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from agpose.data import png

FLAGS = {"unchanged": cv2.IMREAD_UNCHANGED, "color": cv2.IMREAD_COLOR}


def _images(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Noise with flat patches (real frames compress, noise does not), one per kind of pixel."""
    h, w = 37, 53
    flat = np.zeros((h, w), bool)
    flat[5:20, 10:40] = True

    def noisy(shape, dtype, hi):
        a = rng.integers(0, hi, size=shape, dtype=dtype)
        a[flat] = hi // 3
        return a

    return {
        "grey8": noisy((h, w), np.uint8, 256),
        "grey16": noisy((h, w), np.uint16, 65535),
        "bgr8": noisy((h, w, 3), np.uint8, 256),
        "bgra8": noisy((h, w, 4), np.uint8, 256),
        "bgr16": noisy((h, w, 3), np.uint16, 65535),
    }


def test_the_fast_path_gives_opencvs_arrays(tmp_path: Path) -> None:
    assert png.pyspng is not None  # a declared dependency: without it the fast path below is not tested
    fast = {"grey8": (8, 0), "grey16": None, "bgr8": (8, 2), "bgra8": (8, 6), "bgr16": None}
    for name, image in _images(np.random.default_rng(0)).items():
        path = tmp_path / f"{name}.png"
        assert cv2.imwrite(str(path), image)
        assert png.spng_layout(path.read_bytes()) == fast[name], name
        for flag in FLAGS.values():
            ours, theirs = png.imread(path, flag), cv2.imread(str(path), flag)
            assert ours.dtype == theirs.dtype and ours.shape == theirs.shape and np.array_equal(ours, theirs), name
            assert ours.flags["C_CONTIGUOUS"]
            rgb = png.imread(path, flag, rgb=True)  # OpenCV's channels reversed (alpha kept last)
            reversed_ = theirs if theirs.ndim == 2 else theirs[:, :, [2, 1, 0, 3][: theirs.shape[2]]]
            assert rgb.dtype == theirs.dtype and np.array_equal(rgb, reversed_) and rgb.flags["C_CONTIGUOUS"], name


def test_the_other_files_go_to_opencv(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, size=(20, 30, 3), dtype=np.uint8)
    Image.fromarray(rgb).convert("P").save(tmp_path / "palette.png")
    Image.fromarray(rgb).save(tmp_path / "trns.png", transparency=(1, 2, 3))
    Image.fromarray(rgb[:, :, :2], "LA").save(tmp_path / "grey_alpha.png")
    Image.fromarray(rgb).save(tmp_path / "frame.jpg")
    good = tmp_path / "grey.png"
    cv2.imwrite(str(good), rgb[:, :, 0])
    (tmp_path / "truncated.png").write_bytes(good.read_bytes()[:-40])
    (tmp_path / "empty.png").write_bytes(b"")
    for name in ("palette", "trns", "grey_alpha"):
        assert png.spng_layout((tmp_path / f"{name}.png").read_bytes()) is None, name
    for name in ("palette.png", "trns.png", "grey_alpha.png", "frame.jpg", "truncated.png", "empty.png", "none.png"):
        for flag in FLAGS.values():
            ours, theirs = png.imread(tmp_path / name, flag), cv2.imread(str(tmp_path / name), flag)
            assert (ours is None) == (theirs is None), name
            if theirs is not None:
                assert ours.dtype == theirs.dtype and np.array_equal(ours, theirs), name
                rgb = png.imread(tmp_path / name, flag, rgb=True)
                reversed_ = theirs if theirs.ndim == 2 else theirs[:, :, [2, 1, 0, 3][: theirs.shape[2]]]
                assert np.array_equal(rgb, reversed_), name


@pytest.mark.parametrize("kind", ["color", "depth", "mask", "coord"])
def test_the_synthetic_frames_decode_as_opencv_decodes_them(synthetic_root: Path, kind: str) -> None:
    files = sorted(synthetic_root.glob(f"*/train/*/*_{kind}.png"))[:6]
    assert files
    for f in files:
        for flag in FLAGS.values():
            assert np.array_equal(png.imread(f, flag), cv2.imread(str(f), flag)), f


def _buffers_kept_after_a_read(path: Path) -> bool:
    from agpose.data import reader

    reader.load_color(path, size=None)
    return reader._BUFFERS_KEPT_IN == os.getpid()


def test_loader_workers_keep_freed_buffers_and_the_main_process_does_not(tmp_path: Path) -> None:
    """A DataLoader worker turns on png.reuse_freed_buffers at its first read; the main process keeps glibc's
    defaults (a training process should give freed memory back)."""
    from torch.utils.data import DataLoader

    path = tmp_path / "c.png"
    Image.fromarray(np.zeros((4, 5, 3), np.uint8)).save(path)
    assert not _buffers_kept_after_a_read(path)
    loader = DataLoader([path, path], batch_size=None, num_workers=1, collate_fn=_buffers_kept_after_a_read)
    assert list(loader) == [True, True]
