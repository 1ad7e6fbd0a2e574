"""The BOP layout (``data=bop``, :mod:`agpose.data.bop`) on the synthetic scenes written in both layouts: the BOP
reader's items equal the NOCS reader's for the same images, its files and errors, and training as typed."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from agpose.data import bop
from agpose.data.nocs import NOCSTestDataset, NOCSTrainDataset
from agpose.data.reader import DataError

S, N = 32, 256


def _bop_path(nocs_frame: str) -> str:
    """``real/train/scene_3/0001`` -> ``train/000003/000001``: the same image in the BOP tree."""
    _, split, scene, im = nocs_frame.split("/")
    return f"{split}/{int(scene.removeprefix('scene_')):06d}/{int(im):06d}"


def _chamfer(a: np.ndarray, b: np.ndarray) -> float:
    return float((cKDTree(a).query(b)[0].mean() + cKDTree(b).query(a)[0].mean()) / 2)


def test_training_items_equal_the_nocs_readers(synthetic_root: Path, bop_root: Path) -> None:
    """Same image, same key: the same pixels, points, crop and pose (the depth quantisation: BOP's 0.1 mm steps
    hold the NOCS millimetres exactly), the same size to float rounding, and model points of the mesh within the
    surface sampling's spread of the generator's own samples."""
    kw = dict(image_size=S, num_points=N)
    nocs = NOCSTrainDataset(synthetic_root, "real", **kw)
    ours = bop.BOPTrainDataset(bop_root, settings={"min_visib_fract": 0.0}, **kw)
    index = {f"train/{ours.scenes[s].path.name}/{im:06d}": i for i, (s, im) in enumerate(ours.frames)}
    assert sorted(index) == sorted(_bop_path(f) for f in nocs.frames)
    for i, frame in enumerate(nocs.frames):
        for seed in (3, 11):
            a, b = nocs[(i, seed)], ours[(index[_bop_path(frame)], seed)]
            for key in ("choose", "category", "rgb"):
                assert torch.equal(a[key], b[key]), (frame, key)
            assert torch.allclose(a["pts"], b["pts"], atol=1e-6), frame
            assert torch.allclose(a["rotation"], b["rotation"], atol=1e-6), frame
            assert torch.allclose(a["translation"], b["translation"], atol=1e-6), frame
            assert torch.allclose(a["size"], b["size"], atol=1e-6), frame
            assert _chamfer(a["model_points"].numpy(), b["model_points"].numpy()) < 0.03, frame
            assert (a["pc_mask"] == b["pc_mask"]).float().mean() > 0.95, frame


def test_test_items_hold_the_nocs_ground_truth(synthetic_root: Path, bop_root: Path) -> None:
    """The test reader's ground truth (ids, boxes, [sR | t], normalised extents) is the NOCS results' for every
    test image, and every annotated object with pixels is a detection of its own class."""
    nocs = NOCSTestDataset(synthetic_root, "REAL275", image_size=S, num_points=N)
    ours = bop.BOPTestDataset(bop_root, image_size=S, num_points=N)
    by_path = {ours[i]["path"]: ours[i] for i in range(len(ours))}
    assert len(by_path) == len(nocs) == len(ours)
    for i in range(len(nocs)):
        a = nocs[i]
        b = by_path[_bop_path(a["path"])]
        assert torch.equal(a["gt_class_ids"], b["gt_class_ids"]) and torch.equal(a["gt_bboxes"], b["gt_bboxes"])
        assert torch.allclose(a["gt_RTs"], b["gt_RTs"], atol=1e-5) and torch.allclose(
            a["gt_scales"], b["gt_scales"], atol=1e-5
        )
        assert torch.equal(b["pred_class_ids"], b["gt_class_ids"][b["kept"]]) and bool(b["kept"].all())
        assert b["intrinsics"] == pytest.approx(a["intrinsics"]) and b["category_set"] == "nocs"


def test_the_written_files_say_what_the_format_says(bop_root: Path) -> None:
    """models_info.json is the meshes' box in mm, every mask is 0/255 with its visible box and pixel count,
    depth times depth_scale is millimetres, and a binary PLY reads as its ASCII twin."""
    info = json.loads((bop_root / "models" / "models_info.json").read_text())
    for obj, entry in info.items():
        verts, faces = bop.load_ply(bop_root / "models" / f"obj_{int(obj):06d}.ply")
        assert verts.min(0) == pytest.approx([entry["min_x"], entry["min_y"], entry["min_z"]], abs=1e-5)
        assert verts.max(0) - verts.min(0) == pytest.approx(
            [entry["size_x"], entry["size_y"], entry["size_z"]], abs=1e-5
        )
    scene = bop.Scene.read(bop.scene_dirs(bop_root, "test")[0])
    im = min(scene.gt)
    for g, inf in enumerate(scene.info[im]):
        mask = scene.mask(im, g)
        assert mask.sum() == inf["px_count_visib"] and 0 < inf["visib_fract"] <= 1
        assert scene.box(im, g).tolist() == [*np.argwhere(mask).min(0), *(np.argwhere(mask).max(0) + 1)]
    assert scene.camera[im]["depth_scale"] == 0.1 and scene.depth_mm(im).max() < 5000
    verts, faces = bop.load_ply(bop_root / "models" / "obj_000001.ply")
    binary = bop_root.parent / "binary.ply"
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(verts)}\nproperty float x\nproperty float y\n"
              f"property float z\nelement face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")  # fmt: skip
    face_rows = b"".join(np.uint8(3).tobytes() + f.astype("<i4").tobytes() for f in faces)
    binary.write_bytes(header.encode() + verts.astype("<f4").tobytes() + face_rows)
    v2, f2 = bop.load_ply(binary)
    assert np.array_equal(f2, faces) and np.allclose(v2, verts, atol=1e-3)


def test_bad_trees_are_one_clear_error(bop_root: Path, tmp_path: Path) -> None:
    root = tmp_path / "bop"
    shutil.copytree(bop_root, root)
    (root / "categories.yaml").write_text("objects: {1: bottle, 2: teapot}\n")
    with pytest.raises(DataError, match=r"categories.yaml: categories \['teapot'\] are not in the nocs set"):
        bop.BOPTrainDataset(root)
    (root / "categories.yaml").write_text("objects: {1: bottle}\n")
    with pytest.raises(DataError, match=r"scene_gt.json has object ids \[.*\] that .*categories.yaml does not map"):
        bop.BOPTrainDataset(root)
    (root / "categories.yaml").unlink()
    with pytest.raises(DataError, match=r"missing category map: .*categories.yaml; write it as"):
        bop.BOPTestDataset(root)
    with pytest.raises(DataError, match=r"no scene \(\*/scene_gt.json\) in .*nowhere"):
        bop.BOPTrainDataset(bop_root, "nowhere")
    (root / "models" / "obj_000001.ply").write_text("not a mesh")
    with pytest.raises(DataError, match=r"obj_000001.ply: not a PLY file"):
        bop.read_model(root / "models" / "obj_000001.ply", 1)
    with pytest.raises(ValueError, match=r"layout_options: unknown key\(s\) \['min_visib'\]"):
        bop.BOPTrainDataset(bop_root, settings={"min_visib": 0.5})


def test_prepare_checks_a_bop_root(bop_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from agpose.data import prepare

    assert prepare.main([str(bop_root), "--dataset", "bop"]) == 0
    assert "BOP data root" in capsys.readouterr().out
    root = tmp_path / "bop"
    shutil.copytree(bop_root, root)
    next((root / "test").glob("*/depth/*.png")).write_bytes(b"broken")
    assert prepare.main([str(root), "--dataset", "bop", "--frames", "100"]) == 1
    out = capsys.readouterr().out
    assert "MISSING" in out and "unreadable depth image" in out


@pytest.mark.slow
def test_the_bop_commands_run_as_typed(tmp_path: Path) -> None:
    """`python -m agpose.data.synthetic DIR --layout bop`, then `python -m agpose.train data=bop data.root=DIR`
    from a fresh folder: it trains (a fast_dev_run here) and prints the per-category table."""
    run = dict(cwd=tmp_path, capture_output=True, text=True, timeout=600)
    made = subprocess.run([sys.executable, "-m", "agpose.data.synthetic", "bop", "--layout", "bop", "--n-train",
                           "4", "--n-test", "2", "--no-progress"], **run)  # fmt: skip
    assert made.returncode == 0, made.stderr
    trained = subprocess.run(
        [sys.executable, "-m", "agpose.train", "data=bop", "data.root=bop", "trainer.fast_dev_run=true"], **run
    )
    assert trained.returncode == 0, trained.stderr[-3000:]
    table = trained.stdout + trained.stderr
    assert "10deg5cm" in table and all(c in table for c in ("bottle", "laptop", "mug", "mean"))


def _rle_string(runs: list[int]) -> str:
    """pycocotools' ``rleToString``: each run after the second as a delta on the one two before, 5 bits a
    character from '0', bit 0x20 for more, sign-extended from bit 0x10."""
    out = []
    for i, run in enumerate(runs):
        x = run - runs[i - 2] if i > 2 else run
        more = True
        while more:
            c, x = x & 0x1F, x >> 5
            more = x != -1 if c & 0x10 else x != 0
            out.append(chr((c | 0x20 if more else c) + 48))
    return "".join(out)


def _rle(mask: np.ndarray) -> dict:
    flat = mask.T.reshape(-1).astype(np.int8)  # column-major, runs from a run of 0s
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flat, [1 - flat[-1]]]))) if flat.size else []
    runs = np.diff(np.concatenate([[0], edges])).tolist()
    return {"counts": _rle_string(runs), "size": list(mask.shape)}


def test_a_detections_file_is_read_as_the_annotations(bop_root: Path, tmp_path: Path) -> None:
    """Detections in the BOP results convention (COCO RLE masks): the annotations' own masks give the
    annotations' items, a false positive more is kept as a detection, an unknown object id is one error."""
    assert bop.rle_counts("04") == [0, 4] and bop.rle_decode({"counts": "04", "size": [2, 2]}).all()
    assert bop.rle_counts([3, 1]) == [3, 1] and bop.rle_decode({"counts": [3, 1], "size": [2, 2]}).tolist() == [
        [False, False], [False, True],
    ]  # fmt: skip
    gt_reader = bop.BOPTestDataset(bop_root, image_size=S, num_points=N)
    dets = []
    for s, im in gt_reader.frames:
        scene = gt_reader.scenes[s]
        for g, gt in enumerate(scene.gt[im]):
            mask = scene.mask(im, g)
            assert np.array_equal(bop.rle_decode(_rle(mask)), mask)
            dets.append({"scene_id": int(scene.path.name), "image_id": im, "category_id": gt["obj_id"],
                         "score": 0.9 - 0.01 * g, "bbox": [0, 0, 1, 1], "segmentation": _rle(mask), "time": 0.1})  # fmt: skip
        fp = np.zeros_like(scene.mask(im, 0))
        fp[200:230, 300:330] = True
        dets.append({"scene_id": int(scene.path.name), "image_id": im, "category_id": scene.gt[im][0]["obj_id"],
                     "score": 0.05, "bbox": [300, 200, 29, 29], "segmentation": _rle(fp), "time": 0.1})  # fmt: skip
    (tmp_path / "dets.json").write_text(json.dumps(dets))
    root = tmp_path / "bop"
    shutil.copytree(bop_root, root, ignore=shutil.ignore_patterns("train"))
    shutil.copy(tmp_path / "dets.json", root / "dets.json")
    ours = bop.BOPTestDataset(root, image_size=S, num_points=N, settings={"detections": "dets.json"})
    for i in range(len(ours)):
        a, b = gt_reader[(i, 5)], ours[(i, 5)]
        n = len(a["pred_class_ids"])
        assert len(b["pred_class_ids"]) == n + 1 and float(b["pred_scores"][-1]) == pytest.approx(0.05)
        assert torch.equal(b["pred_class_ids"][:n], a["pred_class_ids"]) and torch.equal(b["pts"][:n], a["pts"])
        assert torch.equal(b["pred_bboxes"][:n], a["pred_bboxes"]) and torch.equal(b["gt_RTs"], a["gt_RTs"])
    dets[0]["category_id"] = 999
    (root / "dets.json").write_text(json.dumps(dets))
    with pytest.raises(DataError, match=r"dets.json: category ids \[999\] are object ids that .* does not map"):
        bop.BOPTestDataset(root, settings={"detections": "dets.json"})
