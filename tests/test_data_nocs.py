"""NOCS readers, NOCSDataModule and the prepare command on a small generated dataset."""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from agpose.data import prepare
from agpose.data.datamodule import NOCSDataModule
from agpose.data.nocs import NOCSTestDataset, NOCSTrainDataset
from agpose.data.reader import BadFrameError, DataError, collate_frames, load_color, load_depth, load_mask
from agpose.geometry import CATEGORIES, SYMMETRIC_IDS

S, N = 64, 128  # small crops and point counts keep the tests fast
_ROOT_KEY = pytest.StashKey[Path]()


@pytest.fixture(scope="session")
def data_root(request, tmp_path_factory) -> Path:
    """The shared ``synthetic_root`` fixture when conftest has it, else a small tree of our own."""
    try:
        return Path(request.getfixturevalue("synthetic_root"))
    except pytest.FixtureLookupError:
        pass
    stash = request.config.stash
    if _ROOT_KEY not in stash:
        from agpose.data.synthetic import generate

        stash[_ROOT_KEY] = generate(
            tmp_path_factory.mktemp("nocs") / "data", n_train=3, n_test=2, seed=0, progress=False
        )
    return stash[_ROOT_KEY]


def _copy(src: Path, dst: Path, rel: str) -> None:
    (dst / rel).parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(src / rel, dst / rel)


def mini_root(src: Path, dst: Path, source: str = "real", frames: int = 2, results: int = 1) -> Path:
    """A copy of a few frames of ``source`` (training) and ``results`` test frames, safe to break."""
    lst = [l for l in (src / source / "train_list.txt").read_text().splitlines() if l.strip()][:frames]
    (dst / source).mkdir(parents=True)
    (dst / source / "train_list.txt").write_text("".join(f"{l}\n" for l in lst))
    _copy(src, dst, f"obj_models/{source}_train.pkl")
    for line in lst:
        for suffix in ("_label.pkl", "_mask.png", "_color.png", "_depth.png"):
            _copy(src, dst, f"{source}/{line}{suffix}")
        if source == "camera":
            _copy(src, dst, f"camera_full_depths/{line}_composed.png")
    split = "CAMERA25" if source == "camera" else "REAL275"
    for p in sorted((src / "segmentation_results" / split).glob("results_*.pkl"))[:results]:
        _copy(src, dst, f"segmentation_results/{split}/{p.name}")
        with open(p, "rb") as f:
            frame = pickle.load(f)["image_path"][5:]
        for suffix in ("_color.png", "_depth.png"):
            _copy(src, dst, f"{frame}{suffix}")
        if source == "camera":
            _copy(src, dst, f"camera_full_depths/{frame[len('camera/') :]}_composed.png")
    return dst


def _train(root, source="real", **kw):
    return NOCSTrainDataset(root, source, **{"image_size": S, "num_points": N, "on_bad_frame": "raise", **kw})


def _test(root, split="REAL275", **kw):
    return NOCSTestDataset(root, split, **{"image_size": S, "num_points": N, "on_bad_frame": "raise", **kw})


# -------------------------------------------------------------------------------------- readers
@pytest.mark.parametrize("source", ["camera", "real"])
def test_train_reader(data_root, source):
    ds = _train(data_root, source)
    assert len(ds) >= 1
    s = ds[0]
    shapes = {k: tuple(v.shape) for k, v in s.items() if torch.is_tensor(v)}
    assert shapes == {
        "pts": (N, 3),
        "rgb": (3, S, S),
        "choose": (N,),
        "category": (),
        "rotation": (3, 3),
        "translation": (3,),
        "size": (3,),
        "model_points": shapes["model_points"],
        "pc_mask": (N,),
        "domain": (),
        "bad_draws": (),  # frames skipped to draw this one (0 here)
    }
    assert shapes["model_points"][1] == 3 and s["bad_draws"].item() == 0
    assert s["pts"].dtype == s["rgb"].dtype == torch.float32 and s["choose"].dtype == torch.long
    assert s["pc_mask"].dtype == torch.bool and s["pc_mask"].float().mean() > 0.8  # points lie on the model
    assert 0 <= s["choose"].min() and s["choose"].max() < S * S
    assert s["domain"].item() == (0 if source == "camera" else 1) and s["path"].startswith(source + "/")
    R = s["rotation"].double()
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=R.dtype), atol=1e-4)
    if s["category"].item() in SYMMETRIC_IDS:  # canonical: no free rotation about y left
        assert abs(R[0, 2] - R[2, 0]) < 1e-5
    # points lie on the object: in the NOCS frame, within the box
    q = (s["pts"] - s["translation"]) @ s["rotation"] / s["size"].norm()
    assert (q.abs() < 0.6).float().mean() > 0.9


@pytest.mark.parametrize("split", ["CAMERA25", "REAL275"])
def test_test_reader(data_root, split):
    ds = _test(data_root, split)
    item = ds[0]
    k, g = int(item["kept"].sum()), len(item["gt_class_ids"])
    assert k >= 1 and g >= 1
    assert item["pts"].shape == (k, N, 3) and item["rgb"].shape == (k, 3, S, S) and item["choose"].shape == (k, N)
    assert item["category"].shape == item["pred_class_ids"].shape == item["pred_scores"].shape == (k,)
    assert item["pred_bboxes"].shape == (k, 4)
    assert item["gt_RTs"].shape == (g, 4, 4) and item["gt_scales"].shape == (g, 3)
    assert item["gt_bboxes"].shape == (g, 4) and item["gt_handle_visibility"].shape == (g,)
    assert item["gt_class_ids"].min() >= 0 and item["gt_class_ids"].max() <= 5  # 0-based
    assert item["path"].startswith("camera/val/" if split == "CAMERA25" else "real/test/")
    assert not item["skipped"]
    batch = collate_frames([ds[0], ds[len(ds) - 1]])
    assert isinstance(batch, list) and len(batch) == 2


def test_same_seed_same_samples(data_root):
    a, b = _train(data_root, seed=3), _train(data_root, seed=3)
    for key in (0, (0, 12345)):
        sa, sb = a[key], b[key]
        for k, v in sa.items():
            assert torch.equal(v, sb[k]) if torch.is_tensor(v) else v == sb[k]
    assert not torch.equal(_train(data_root, seed=4)[0]["pts"], a[0]["pts"])
    ta, tb = _test(data_root, seed=1)[0], _test(data_root, seed=1)[0]
    assert torch.equal(ta["pts"], tb["pts"]) and torch.equal(ta["choose"], tb["choose"])


# ------------------------------------------------------------------------------------ bad inputs
def test_missing_root(tmp_path):
    with pytest.raises(DataError, match="does not exist.*prepare"):
        _train(tmp_path / "nowhere")
    with pytest.raises(DataError, match="real training list.*prepare"):
        _train(tmp_path)
    with pytest.raises(DataError, match="REAL275 segmentation results"):
        _test(tmp_path)


def test_missing_file_raises_or_skips(data_root, tmp_path, caplog):
    root = mini_root(data_root, tmp_path / "d", frames=2)
    ds = _train(root)
    bad = root / f"{ds.frames[0]}_color.png"
    bad.unlink()
    with pytest.raises(BadFrameError, match="missing colour image") as e:
        ds[(0, 1)]
    assert str(bad) in str(e.value) and "Fix:" in str(e.value)
    skip = _train(root, on_bad_frame="skip")
    with caplog.at_level("WARNING"):
        s = skip[(0, 1)]
    assert s["path"] == skip.frames[1] and skip.skipped >= 1
    assert "skipped bad frame (1 so far" in caplog.text and str(bad) in caplog.text


def test_loaders_read_pngs_as_the_released_cv2_imread(tmp_path):
    """Colour comes back RGB (the released ``imread(...)[:, :, ::-1]``), a mask's ids from the red channel, an
    encoded depth as 256 G + R (R, G, B written by PIL); 16-bit masks and 8-bit grey depth are clear errors."""
    size = (5, 4)
    rgb = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3) * 3
    Image.fromarray(rgb).save(tmp_path / "c.png")
    Image.fromarray(np.dstack([rgb, np.full((4, 5), 7, np.uint8)])).save(tmp_path / "rgba.png")
    assert np.array_equal(load_color(tmp_path / "c.png", size=size), rgb)
    assert np.array_equal(load_color(tmp_path / "rgba.png", size=size), rgb)  # alpha dropped
    Image.fromarray(rgb[:, :, 0]).save(tmp_path / "grey.png")
    assert np.array_equal(load_color(tmp_path / "grey.png", size=size), np.repeat(rgb[:, :, :1], 3, axis=2))
    assert np.array_equal(load_mask(tmp_path / "c.png", size=size), rgb[:, :, 0])  # red
    assert np.array_equal(load_mask(tmp_path / "grey.png", size=size), rgb[:, :, 0])
    Image.fromarray(rgb[:, :, 0].astype(np.uint16) * 300).save(tmp_path / "m16.png")
    with pytest.raises(BadFrameError, match="instance mask has uint16 pixels, expected an 8-bit PNG"):
        load_mask(tmp_path / "m16.png", size=size)
    mm = np.array([[1234, 32001, 0, 65535, 700]] * 4, np.uint32)
    enc = np.dstack([mm % 256, mm // 256, np.zeros_like(mm)]).astype(np.uint8)  # R low byte, G high byte
    Image.fromarray(enc).save(tmp_path / "d3.png")
    assert load_depth(tmp_path / "d3.png", size=size).tolist() == [[1234, 0, 0, 65535, 700]] * 4
    Image.fromarray(np.dstack([enc, np.full((4, 5), 7, np.uint8)])).save(tmp_path / "d4.png")  # with alpha
    assert load_depth(tmp_path / "d4.png", size=size).tolist() == [[1234, 0, 0, 65535, 700]] * 4
    Image.fromarray(mm.astype(np.uint16)).save(tmp_path / "d16.png")
    assert np.array_equal(load_depth(tmp_path / "d16.png", size=size), mm.astype(np.uint16))
    with pytest.raises(BadFrameError, match="bad depth image .*expected a 16-bit single-channel"):
        load_depth(tmp_path / "grey.png", size=size)
    with pytest.raises(BadFrameError, match=r"colour image is 5x4, expected 640x480: .*c\.png"):
        load_color(tmp_path / "c.png")


def test_truncated_png(data_root, tmp_path):
    root = mini_root(data_root, tmp_path / "d", frames=1)
    ds = _train(root)
    depth = root / f"{ds.frames[0]}_depth.png"
    depth.write_bytes(depth.read_bytes()[:2000])
    with pytest.raises(BadFrameError, match="unreadable depth image") as e:
        ds[0]
    assert str(depth) in str(e.value)
    with pytest.raises(DataError, match="bad frames in a row"):  # skip, but nothing usable is left
        _train(root, on_bad_frame="skip", max_skips=3)[0]


def test_empty_mask(data_root, tmp_path):
    root = mini_root(data_root, tmp_path / "d", frames=1)
    ds = _train(root)
    mask = root / f"{ds.frames[0]}_mask.png"
    Image.fromarray(np.full((480, 640), 255, np.uint8)).save(mask)
    with pytest.raises(BadFrameError, match="no pixel with valid depth") as e:
        ds[0]
    assert str(mask) in str(e.value)


def test_results_pkl_without_key(data_root, tmp_path, caplog):
    root = mini_root(data_root, tmp_path / "d", frames=1, results=1)
    pkl = next((root / "segmentation_results" / "REAL275").glob("results_*.pkl"))
    data = pickle.loads(pkl.read_bytes())
    del data["gt_handle_visibility"]
    pkl.write_bytes(pickle.dumps(data))
    with pytest.raises(BadFrameError, match="lacks key.*gt_handle_visibility") as e:
        _test(root)[0]
    assert str(pkl) in str(e.value) and "Fix:" in str(e.value)
    ds = _test(root, on_bad_frame="skip")
    with caplog.at_level("WARNING"):
        item = ds[0]
    assert item["skipped"] and "gt_handle_visibility" in item["reason"] and ds.skipped == 1
    assert item["pts"].shape == (0, N, 3)


def test_test_frame_without_usable_instance_keeps_gt(data_root, tmp_path):
    root = mini_root(data_root, tmp_path / "d", frames=1, results=1)
    pkl = next((root / "segmentation_results" / "REAL275").glob("results_*.pkl"))
    data = pickle.loads(pkl.read_bytes())
    data["pred_masks"] = np.zeros_like(np.asarray(data["pred_masks"]))
    pkl.write_bytes(pickle.dumps(data))
    item = _test(root)[0]
    g = len(data["gt_class_ids"])
    assert item["pts"].shape == (0, N, 3) and item["kept"].sum() == 0 and not item["skipped"]
    assert (
        item["gt_RTs"].shape == (g, 4, 4)
        and item["gt_class_ids"].tolist() == (np.asarray(data["gt_class_ids"]) - 1).tolist()
    )
    # a missing colour image with on_bad_frame="skip" also keeps the GT (its objects count as misses)
    (root / f"{data['image_path'][5:]}_color.png").unlink()
    item = _test(root, on_bad_frame="skip")[0]
    assert item["skipped"] and item["gt_RTs"].shape == (g, 4, 4) and item["pts"].shape[0] == 0


# ---------------------------------------------------------------------------------- data module
def test_datamodule_camera_real_batches(data_root):
    dm = NOCSDataModule(
        "camera_real", root=data_root, image_size=S, num_points=N, batch_size=4, num_mini_batch_per_epoch=2, seed=0
    )
    dm.setup("fit")
    batches = list(dm.train_dataloader())
    assert len(batches) == 2
    b = batches[0]
    assert b["domain"].tolist() == [0, 0, 0, 1]  # 3:1
    assert b["pts"].shape == (4, N, 3) and b["rgb"].shape == (4, 3, S, S) and len(b["path"]) == 4
    val = next(iter(dm.val_dataloader()))
    assert isinstance(val, list) and len(val) == 1 and val[0]["pts"].shape[1:] == (N, 3)
    # the next epoch is drawn afresh; the same seed gives the same epochs (also with workers)
    sampler = dm.train_dataloader().batch_sampler
    sampler.set_epoch(0)
    first = list(sampler)
    sampler.set_epoch(1)
    assert first != list(sampler)
    dm2 = NOCSDataModule(
        "camera_real",
        root=data_root,
        image_size=S,
        num_points=N,
        batch_size=4,
        num_mini_batch_per_epoch=2,
        seed=0,
        num_workers=2,
    )
    dm2.setup("fit")
    b2 = next(iter(dm2.train_dataloader()))
    assert torch.equal(b2["pts"], b["pts"]) and torch.equal(b2["rgb"], b["rgb"]) and b2["path"] == b["path"]


def test_datamodule_single_source_and_test(data_root):
    dm = NOCSDataModule(
        "camera25", root=data_root, image_size=S, num_points=N, batch_size=2, num_mini_batch_per_epoch=None
    )
    dm.setup("fit")
    assert len(dm.train_dataloader()) == max(1, len(dm.train_set.datasets[0]) // 2)  # None: one pass
    assert next(iter(dm.train_dataloader()))["domain"].tolist() == [0, 0]
    dm.setup("test")
    assert dm.test_set.split == "CAMERA25" and len(list(dm.test_dataloader())) == len(dm.test_set)
    with pytest.raises(ValueError, match="dataset must be one of"):
        NOCSDataModule("nocs")


def test_image_noise_setting_reaches_the_training_readers(data_root):
    """``augment.image_noise`` as composed reaches every training reader: the released recipes keep the released
    noise (scale 1), an integer sizes it for that crop side (``augment.image_noise=224`` at 32 px: 1/7)."""
    from hydra.utils import instantiate

    from agpose.config import compose

    def scales(*overrides: str) -> set[float | None]:
        cfg = compose("train", [f"data.root={data_root}", "data=camera_real", "data.num_workers=0", *overrides])
        dm = instantiate(cfg.data)
        dm.setup("fit")
        return {d.image_noise_scale for d in dm.train_set.datasets}

    assert scales("recipe=paper") == {1.0} and scales("recipe=official") == {1.0}
    (scale,) = scales("recipe=demo", "augment.image_noise=224")
    assert scale == pytest.approx(32 / 224)
    assert scales("augment.image_noise=false") == {None}


def test_train_categories_restrict_the_training_draws(data_root):
    """``data.train_categories`` as composed reaches both NOCS training readers: every item is an instance of
    those categories, each of them is drawn, and the frames without one are dropped; a name outside the
    category set, or the option on HouseCat6D, is an error naming the option."""
    from hydra.utils import instantiate

    from agpose.config import compose

    cfg = compose(
        "train", [f"data.root={data_root}", "data=camera_real", "data.num_workers=0", "recipe=demo",
                  "data.train_categories=[camera,laptop,mug]"],
    )  # fmt: skip
    dm = instantiate(cfg.data)
    dm.setup("fit")
    wanted = {CATEGORIES.index(c) for c in ("camera", "laptop", "mug")}
    for ds in dm.train_set.datasets:
        everything = _train(data_root, ds.source)
        assert 0 < len(ds) <= len(everything) and set(ds.frames) <= set(everything.frames)
        drawn = {int(ds[(i % len(ds), 7 + i)]["category"]) for i in range(3 * len(ds))}
        assert drawn == wanted  # all three drawn, nothing else
    one = _train(data_root, "real", categories=["laptop"])
    assert {int(one[(i % len(one), i)]["category"]) for i in range(2 * len(one))} == {CATEGORIES.index("laptop")}
    with pytest.raises(ValueError, match="data.train_categories.*'cup'"):
        _train(data_root, "real", categories=["cup"])
    with pytest.raises(ValueError, match="train_categories is an option of the NOCS datasets"):
        NOCSDataModule("housecat6d", train_categories=["camera"])


def test_datamodule_generates_synthetic_on_first_use(tmp_path, monkeypatch, data_root, capsys, caplog):
    """A missing synthetic tree is generated on first use, and said once: in the log (the console and the
    job log), with nothing printed beside it; a second setup finds it."""
    import logging

    from agpose.data import synthetic

    calls = []

    def fake_generate(root, **kw):
        calls.append(kw)
        shutil.copytree(data_root, root)
        return Path(root)

    monkeypatch.setattr(synthetic, "generate", fake_generate)
    dm = NOCSDataModule(
        "synthetic",
        root=tmp_path / "syn",
        image_size=S,
        num_points=N,
        batch_size=4,
        num_mini_batch_per_epoch=1,
        synthetic={"n_train": 3, "n_test": 8, "seed": 0},
    )
    with caplog.at_level(logging.INFO, logger="agpose.data"):
        dm.setup("fit")
    assert calls == [{"n_train": 3, "n_test": 8, "seed": 0}]
    said = [r.getMessage() for r in caplog.records if "generating it" in r.getMessage()]
    assert len(said) == 1 and str(tmp_path / "syn") in said[0]
    assert "generating" not in capsys.readouterr().out
    assert next(iter(dm.train_dataloader()))["pts"].shape == (4, N, 3)
    dm.setup("fit")  # present now: not generated again
    assert len(calls) == 1


# -------------------------------------------------------------------------------------- prepare
def test_prepare_command(data_root, tmp_path, capsys):
    assert prepare.main([str(data_root), "--frames", "2"]) == 0
    assert "ready" in capsys.readouterr().out
    assert prepare.main([str(tmp_path / "none")]) == 1
    out = capsys.readouterr().out
    assert "MISSING" in out and "fix:" in out
    root = mini_root(data_root, tmp_path / "d", frames=1, results=1)
    assert prepare.main([str(root), "--dataset", "real275"]) == 0  # REAL only: enough for real275
    assert prepare.main([str(root), "--dataset", "camera_real"]) == 1  # CAMERA missing
    out = capsys.readouterr().out
    assert "MISSING] CAMERA training list" in out and "camera_full_depths" in out
    (root / f"{_train(root).frames[0]}_mask.png").write_bytes(b"\x89PNG broken")
    assert prepare.main([str(root), "--dataset", "real275"]) == 1
    assert "unreadable instance mask" in capsys.readouterr().out
