"""``python -m agpose.predict CKPT --scene DIR``: a BOP scene folder in, the poses with their keypoints, one
picture an image and a BOP results file out (:mod:`agpose.predict_scene`)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from agpose import predict
from agpose.data import bop
from agpose.viz import KPT_COLOR, PRED_COLOR, project_points


def test_a_scene_folder_gives_poses_keypoints_pictures_and_bop_results(
    checkpoint: Path, bop_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The JSON has every image and the keypoints, each picture its boxes (red) and keypoints (green), and the
    BOP rows the model poses: with the models' origin moved off their box centre, t_m2c = 1000 t - R c."""
    root = tmp_path / "bop"
    shutil.copytree(bop_root, root, ignore=shutil.ignore_patterns("train"))
    for ply in (root / "models").glob("obj_*.ply"):  # the same meshes, their origin 10 mm off the box centre
        head, body = ply.read_text().split("end_header\n")
        rows = body.splitlines()
        n = int(head.split("element vertex ")[1].split()[0])
        moved = [" ".join(f"{float(v) + d:.6f}" for v, d in zip(r.split(), (10, -6, 3))) for r in rows[:n]]
        ply.write_text(head + "end_header\n" + "\n".join(moved + rows[n:]) + "\n")
    scene_dir = bop.scene_dirs(root, "test")[0]
    scene = bop.Scene.read(scene_dir)
    out, viz, csv = tmp_path / "poses.json", tmp_path / "viz", tmp_path / "results.csv"
    argv = [str(checkpoint), "--scene", str(scene_dir), "--out", str(out), "--viz", str(viz), "--bop-results", str(csv)]
    assert predict.main([*argv, "--no-progress"]) == 0
    doc = json.loads(out.read_text())
    assert [Path(f["image"]).stem for f in doc["frames"]] == [f"{im:06d}" for im in sorted(scene.gt)]
    assert "keypoints" in doc["units"] and doc["checkpoint"] == str(checkpoint)
    posed = [r for f in doc["frames"] for r in f["instances"] if r["status"] == "ok"]
    assert posed and all(np.asarray(r["keypoints"]).shape == (16, 3) for r in posed)  # kpt=16
    assert all(np.asarray(r["keypoints_nocs"]).shape == (16, 3) for r in posed)
    for f in doc["frames"]:
        picture = np.asarray(Image.open(viz / f"{scene_dir.name}_{Path(f['image']).stem}.png").convert("RGB"))
        original = np.asarray(Image.open(f["image"]).convert("RGB"))
        assert picture.shape == original.shape and (picture != original).any(axis=2).sum() > 100
        assert (picture == np.array(PRED_COLOR, np.uint8)).all(axis=2).any()  # a predicted box is drawn
        h, w = picture.shape[:2]
        for r in (r for r in f["instances"] if r["status"] == "ok"):  # a green dot on every keypoint in view
            uv = np.rint(project_points(np.asarray(r["keypoints"]), f["intrinsics"])).astype(int)
            inside = uv[(uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)]
            assert len(inside) and (picture[inside[:, 1], inside[:, 0]] == np.array(KPT_COLOR, np.uint8)).all()
    lines = csv.read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time" and len(lines) == 1 + len(posed)
    by_key = {(int(r["obj_id"]), int(Path(f["image"]).stem)): r for f in doc["frames"] for r in f["instances"]}
    for line in lines[1:]:  # as bop_toolkit_lib.inout.load_bop_results splits them
        elems = line.split(",")
        assert len(elems) == 7 and int(elems[0]) == int(scene_dir.name)
        rot = np.array(list(map(float, elems[4].split()))).reshape(3, 3)
        t = np.array(list(map(float, elems[5].split())))
        r = by_key[(int(elems[2]), int(elems[1]))]
        model = bop.read_model(root / "models" / f"obj_{int(elems[2]):06d}.ply", int(elems[2]))
        assert np.allclose(model.centre, (10, -6, 3), atol=1e-3)
        assert np.allclose(rot, r["rotation"], atol=1e-6)
        assert np.allclose(t + rot @ model.centre, 1000 * np.asarray(r["translation"]), atol=1e-3)
    with pytest.raises(SystemExit) as stopped:  # the outputs exist now: never written over
        predict.main(argv)
    assert stopped.value.code == 2 and "exists: choose a new file name" in capsys.readouterr().err


def test_a_scene_without_its_category_map_is_one_line(checkpoint: Path, bop_root: Path, capsys) -> None:
    scene_dir = bop.scene_dirs(bop_root, "test")[0]
    code = predict.main([str(checkpoint), "--scene", str(scene_dir), "--categories", "/nowhere/categories.yaml"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: missing category map: /nowhere/categories.yaml")


def _frames_folder(synthetic_root: Path, folder: Path) -> list[str]:
    """The REAL-like test frames of the synthetic tree as one folder of loose files, ``<scene>_<frame>_*``."""
    folder.mkdir()
    names = []
    for color in sorted((synthetic_root / "real" / "test").glob("*/*_color.png")):
        name = f"{color.parent.name}_{color.name[: -len('_color.png')]}"
        for kind in ("color.png", "depth.png", "mask.png", "meta.txt"):
            shutil.copy(color.parent / color.name.replace("color.png", kind), folder / f"{name}_{kind}")
        names.append(name)
    return names


def test_a_folder_of_loose_frames_gives_poses_keypoints_and_pictures(
    checkpoint: Path, synthetic_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--frames DIR: every frame's meta instances posed, as the one-frame command poses the first frame; a picture
    a frame; the folder's intrinsics.txt read; a frame with a missing or bad file skipped and named."""
    folder = tmp_path / "frames"
    names = _frames_folder(synthetic_root, folder)
    assert len(names) >= 2
    out, viz = tmp_path / "poses.json", tmp_path / "viz"
    assert predict.main([str(checkpoint), "--frames", str(folder), "--out", str(out), "--viz", str(viz),
                         "--no-progress"]) == 0  # fmt: skip
    doc = json.loads(out.read_text())
    assert [Path(f["image"]).name for f in doc["frames"]] == [f"{n}_color.png" for n in names] and not doc["skipped"]
    first = doc["frames"][0]
    meta = [line.split() for line in (folder / f"{names[0]}_meta.txt").read_text().splitlines()]
    assert [(r["instance"], r["class_id"]) for r in first["instances"]] == [(int(m[0]), int(m[1])) for m in meta]
    assert all(np.asarray(r["keypoints"]).shape == (16, 3) for r in first["instances"] if r["status"] == "ok")
    for f in doc["frames"]:
        picture = np.asarray(Image.open(viz / f"{Path(f['image']).name[: -len('_color.png')]}.png").convert("RGB"))
        assert (picture == np.array(PRED_COLOR, np.uint8)).all(axis=2).any()
    single = tmp_path / "single.json"
    instances = [x for m in meta for x in ("--instance", f"{m[0]}={m[1]}")]
    frame = {k: str(folder / f"{names[0]}_{k}.png") for k in ("color", "depth", "mask")}
    argv = ["--color", frame["color"], "--depth", frame["depth"], "--mask", frame["mask"], *instances]
    assert predict.main([str(checkpoint), *argv, "--out", str(single)]) == 0
    for ours, theirs in zip(first["instances"], json.loads(single.read_text())["instances"], strict=True):
        assert ours["status"] == theirs["status"] and ours["category"] == theirs["category"]
        if ours["status"] == "ok":
            assert np.allclose(ours["rotation"], theirs["rotation"], atol=1e-5)
            assert np.allclose(ours["translation"], theirs["translation"], atol=1e-6)

    (folder / "intrinsics.txt").write_text("600 0 320\n0 610 240\n0 0 1\n")
    (folder / f"{names[0]}_depth.png").unlink()
    (folder / f"{names[1]}_meta.txt").write_text("1 teapot\n")
    again = tmp_path / "again.json"
    assert predict.main([str(checkpoint), "--frames", str(folder), "--out", str(again), "--no-progress"]) == 0
    doc = json.loads(again.read_text())
    reasons = {Path(s["frame"]).name: s["reason"] for s in doc["skipped"]}
    assert (
        reasons[names[0]].startswith("missing depth image: ")
        and f"{names[1]}_meta.txt:1: '1 teapot'" in reasons[names[1]]
    )
    assert len(doc["frames"]) == len(names) - 2 and all(f["intrinsics"] == [600, 610, 320, 240] for f in doc["frames"])
    capsys.readouterr()
    assert predict.main([str(checkpoint), "--frames", str(tmp_path / "viz"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: no frame in {tmp_path / 'viz'}: expected <name>_color.png")


def test_the_checkpoints_category_set_names_the_classes(checkpoint: Path, synthetic_root: Path, tmp_path: Path) -> None:
    """A run on your own categories stores them (``agpose_category_set``): the meta files and ``--instance`` are
    read by their names and ids, the JSON names them."""
    ckpt = torch.load(checkpoint, weights_only=False)
    ckpt["agpose_category_set"] = "tabletop"  # mug, bowl, bottle, box
    own = tmp_path / "tabletop.ckpt"
    torch.save(ckpt, own)
    folder = tmp_path / "frames"
    names = _frames_folder(synthetic_root, folder)
    (folder / f"{names[0]}_meta.txt").write_text("1 box\n2 2\n")
    for name in names[1:]:
        (folder / f"{name}_meta.txt").write_text("1 mug\n")
    out = tmp_path / "poses.json"
    assert predict.main([str(own), "--frames", str(folder), "--out", str(out), "--no-progress"]) == 0
    doc = json.loads(out.read_text())
    first = doc["frames"][0]["instances"]
    assert doc["category_set"] == "tabletop" and [(r["category"], r["class_id"]) for r in first] == [
        ("box", 4),
        ("bowl", 2),
    ]
    frame = {k: str(folder / f"{names[0]}_{k}.png") for k in ("color", "depth", "mask")}
    single = tmp_path / "single.json"
    argv = ["--color", frame["color"], "--depth", frame["depth"], "--mask", frame["mask"], "--instance", "1=bottle"]
    assert predict.main([str(own), *argv, "--out", str(single)]) == 0
    doc = json.loads(single.read_text())
    assert doc["category_set"] == "tabletop" and doc["instances"][0]["class_id"] == 3
