"""The BOP files agpose writes read back with the BOP toolkit's own loaders (``bop_toolkit_lib.inout``, pinned in
``tests/data/bop_toolkit/make_bop_toolkit_reads.py``, which stored what they return on a stored synthetic tree):
our readers read the same values, and a results file our writer makes now is what the toolkit read."""

from __future__ import annotations

import json
import tarfile
from pathlib import Path

import numpy as np
import pytest

from agpose.data import bop
from agpose.predict_scene import bop_result_rows

HERE = Path(__file__).resolve().parent / "data" / "bop_toolkit"
READS = json.loads((HERE / "toolkit_reads.json").read_text())["reads"]


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("bop_toolkit")
    with tarfile.open(HERE / "tree.tar.gz") as tar:
        tar.extractall(folder, filter="data")
    return folder / "bop"


def _scenes(tree: Path) -> list[tuple[str, bop.Scene]]:
    return [
        (f"{split}/{p.name}", bop.Scene.read(p)) for split in ("train", "test") for p in bop.scene_dirs(tree, split)
    ]


def test_scene_files_read_as_the_toolkit_reads_them(tree: Path) -> None:
    scenes = _scenes(tree)
    assert {f"{rel}/scene_gt.json" for rel, _ in scenes} == {k for k in READS if k.endswith("scene_gt.json")}
    for rel, scene in scenes:
        cameras, gts, infos = (READS[f"{rel}/{name}.json"] for name in ("scene_camera", "scene_gt", "scene_gt_info"))
        assert sorted(int(k) for k in gts) == sorted(scene.gt)
        for im in scene.gt:
            k = np.asarray(cameras[str(im)]["cam_K"])
            assert scene.intrinsics(im) == pytest.approx((k[0][0], k[1][1], k[0][2], k[1][2]))
            assert scene.camera[im]["depth_scale"] == cameras[str(im)]["depth_scale"]
            for g, (ours, theirs) in enumerate(zip(scene.gt[im], gts[str(im)], strict=True)):
                assert ours["obj_id"] == theirs["obj_id"]
                model = bop.read_model(tree / "models" / f"obj_{ours['obj_id']:06d}.ply", ours["obj_id"])
                rot, t, _ = scene.nocs_pose(im, g, model)
                assert np.allclose(rot, theirs["cam_R_m2c"], atol=1e-12)
                t_m2c = np.asarray(theirs["cam_t_m2c"]).reshape(3)
                assert np.allclose(1000 * t, np.asarray(theirs["cam_R_m2c"]) @ model.centre + t_m2c, atol=1e-9)
            assert scene.info[im] == infos[str(im)]
            for g, info in enumerate(scene.info[im]):  # the box convention: (x, y, w, h), w = x_max - x_min
                x, y, w, h = info["bbox_visib"]
                assert scene.box(im, g).tolist() == [y, x, y + h + 1, x + w + 1]


def test_models_and_depth_read_as_the_toolkit_reads_them(tree: Path) -> None:
    info = READS["models/models_info.json"]
    plys = sorted((tree / "models").glob("obj_*.ply"))
    assert len(plys) == len(info) and len(plys) > 1
    for i, ply in enumerate(plys):
        theirs = READS[f"models/{ply.name}"]
        verts, faces = bop.load_ply(ply)
        if i == 0:
            assert np.allclose(verts, theirs["pts"], atol=1e-9) and np.array_equal(faces, theirs["faces"])
        assert [list(verts.shape), list(faces.shape)] == theirs["shape"]
        assert np.allclose(verts.sum(0), theirs["pts_sum"], rtol=1e-9) and int(faces.sum()) == theirs["faces_sum"]
        entry = info[str(int(ply.stem[4:]))]
        assert verts.min(0) == pytest.approx([entry["min_x"], entry["min_y"], entry["min_z"]], abs=1e-3)
    scene = bop.Scene.read(tree / "test" / "000001")
    depth, theirs = scene.depth_mm(0), READS["test/000001/depth/000000.png"]
    assert list(depth.shape) == theirs["shape"]
    scale = scene.camera[0]["depth_scale"]
    assert depth.sum() == pytest.approx(theirs["sum"] * scale, rel=1e-6)  # ours in mm, theirs the raw image
    assert depth.max() == pytest.approx(theirs["max"] * scale, rel=1e-6)


def test_a_results_file_written_now_is_what_the_toolkit_read(tree: Path) -> None:
    """The tree's own poses through today's writer give, split as ``inout.load_bop_results`` splits a line,
    the ids, scores, times, R and t (mm) the toolkit read from the stored file."""
    rows = []
    for rel, scene in _scenes(tree):
        if not rel.startswith("test/"):
            continue
        for im, gts in sorted(scene.gt.items()):
            models = {gt["obj_id"]: bop.read_model(tree / "models" / f"obj_{gt['obj_id']:06d}.ply", gt["obj_id"])
                      for gt in gts}  # fmt: skip
            records = []
            for g, gt in enumerate(gts):
                rot, t, _ = scene.nocs_pose(im, g, models[gt["obj_id"]])
                records.append({"obj_id": gt["obj_id"], "score": 0.5, "rotation": rot.tolist(), "translation": t})
            rows += bop_result_rows(int(scene.path.name), im, records, models, 0.25)
    theirs = READS["results/agpose_synthetic-test.csv"]
    assert len(rows) == len(theirs) > 0
    for line, want in zip(rows, theirs, strict=True):
        elems = line.split(",")
        assert len(elems) == 7
        assert [int(e) for e in elems[:3]] == [want["scene_id"], want["im_id"], want["obj_id"]]
        assert (float(elems[3]), float(elems[6])) == (want["score"], want["time"])
        assert np.allclose(np.array(elems[4].split(), float).reshape(3, 3), want["R"], atol=1e-7)
        assert np.allclose(np.array(elems[5].split(), float), np.asarray(want["t"]).reshape(3), atol=1e-5)
