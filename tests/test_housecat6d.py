"""HouseCat6D: the synthetic generator's layout, the readers, the DataModule and the prepare check."""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from scipy import ndimage
from scipy.spatial import cKDTree

from agpose.data import housecat6d as hc
from agpose.data import prepare, scenes
from agpose.data import synthetic as syn
from agpose.data.datamodule import NOCSDataModule
from agpose.data.nocs import NOCSTestDataset, NOCSTrainDataset
from agpose.data.reader import BadFrameError, DataError
from agpose.data.shapes import Revolution
from agpose.data.shapes_housecat6d import build_housecat6d_shape, shape_mesh
from agpose.geometry import HOUSECAT6D_CATEGORIES, HOUSECAT6D_SYMMETRIC_IDS, canonicalize_symmetric

S, N = 32, 128  # small crops and point counts keep the tests fast
COUNTS = dict(n_train=2, n_test=2, n_train_scenes=2, n_val_scenes=1, n_test_scenes=2)


@pytest.fixture(scope="module")
def hc_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small synthetic HouseCat6D tree: 2 training scenes, 1 validation and 2 test scenes of 2 frames each."""
    root = tmp_path_factory.mktemp("housecat6d") / "hc6d"
    return syn.generate(root, seed=0, layout="housecat6d", progress=False, **COUNTS)


def frames(root: Path, pattern: str = "*scene*"):
    for scene in hc.scene_dirs(root, pattern):
        for stem in hc.list_frames(scene):
            yield scene, stem, hc.frame_files(scene, stem)


def read_label(path: Path) -> dict:
    with open(path, "rb") as f:
        return pickle.load(f)


def copy_tree(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


# ------------------------------------------------------------------------------------------ generator
def test_generator_writes_the_layout(hc_root: Path) -> None:
    names = sorted(p.name for p in hc_root.iterdir())
    assert names == [".agpose_synthetic.json", "obj_models_small_size_final", "scene01", "scene02"] + [
        "test_scene1",
        "test_scene2",
        "val_scene1",
    ]
    assert [p.name for p in hc.scene_dirs(hc_root, "scene*")] == ["scene01", "scene02"]  # no val_/test_ scenes
    marker = scenes.existing_run(hc_root)
    assert marker is not None and marker["complete"] and marker["args"]["layout"] == "housecat6d"
    intrinsics = set()
    for scene in hc.scene_dirs(hc_root, "*scene*"):
        k = np.loadtxt(scene / "intrinsics.txt")
        assert k.shape == (3, 3) and k[0, 1] == k[1, 0] == k[2, 0] == k[2, 1] == 0 and k[2, 2] == 1
        intrinsics.add(hc.load_intrinsics(scene / "intrinsics.txt"))
        assert hc.list_frames(scene) == ["000000", "000001"]
        meta = hc.load_meta(scene / "meta.txt")
        assert list(meta) == list(range(1, len(meta) + 1)) and 1 <= len(meta) <= 5
        for cid, name in meta.values():
            assert name.startswith(HOUSECAT6D_CATEGORIES[cid - 1] + "-")
            assert hc.mesh_path(hc_root, cid, name) == hc_root / "obj_models_small_size_final" / (
                f"{HOUSECAT6D_CATEGORIES[cid - 1]}/{name}.obj"
            )
            assert hc.mesh_path(hc_root, cid, name).is_file()
    assert len(intrinsics) == 5, "every scene has its own intrinsics"
    models = hc_root / "obj_models_small_size_final"
    assert sorted(p.name for p in models.iterdir()) == sorted(HOUSECAT6D_CATEGORIES)
    assert all(len(list((models / c).glob(f"{c}-*.obj"))) == 2 for c in HOUSECAT6D_CATEGORIES)


def test_generated_frames_and_labels(hc_root: Path) -> None:
    for scene, _stem, files in frames(hc_root):
        rgb, depth, inst = (Image.open(files[k]) for k in ("rgb", "depth", "instance"))
        assert rgb.size == depth.size == inst.size == (1096, 852)
        assert rgb.mode == "RGB" and depth.mode == "I;16" and inst.mode == "L"
        inst_a, depth_a = np.asarray(inst), np.asarray(depth)
        label = read_label(files["label"])
        assert set(label) == set(hc.LABEL_KEYS)
        n = len(label["instance_ids"])
        meta = hc.load_meta(scene / "meta.txt")
        assert label["instance_ids"] == list(meta) and label["class_ids"] == [meta[i][0] for i in meta]
        for key, dtype, shape in (
            ("bboxes", np.int32, (n, 4)),
            ("gt_scales", np.float32, (n, 3)),
            ("rotations", np.float32, (n, 3, 3)),
            ("translations", np.float32, (n, 3)),
        ):
            assert label[key].dtype == dtype and label[key].shape == shape, key
        assert np.allclose(np.linalg.det(label["rotations"]), 1, atol=1e-5)
        assert set(np.unique(inst_a).tolist()) == {0, *label["instance_ids"]}  # background 0
        for k, iid in enumerate(label["instance_ids"]):
            m = inst_a == iid
            rows, cols = np.nonzero(m.any(1))[0], np.nonzero(m.any(0))[0]
            assert label["bboxes"][k].tolist() == [rows[0], cols[0], rows[-1] + 1, cols[-1] + 1]
            assert (m & (depth_a > 0)).sum() >= 100
            assert rows[-1] + 1 - rows[0] <= 440 and cols[-1] + 1 - cols[0] <= 440
            # gt_scales are the metric box extents of the mesh, the toolbox's 2 max|v|
            verts, _ = hc._read_obj(hc.mesh_path(hc_root, label["class_ids"][k], meta[iid][1]))
            assert np.allclose(2 * np.abs(verts).max(0), label["gt_scales"][k], atol=2e-6)


def test_shapes_of_the_ten_categories() -> None:
    """Each category builds; bottle, can and glass are revolutions about y (symmetric), the others are not; the
    mesh has the shape's box; surface samples are first hits of their rays."""
    rng = np.random.default_rng(1)
    for cat in range(10):
        shape = build_housecat6d_shape(cat, rng)
        assert shape.category == cat
        on_axis = [
            isinstance(p, Revolution) and np.allclose(p.rot, np.eye(3)) and not np.any(p.trans[[0, 2]])
            for p in shape.prims
        ]
        assert all(on_axis) == (cat in HOUSECAT6D_SYMMETRIC_IDS), HOUSECAT6D_CATEGORIES[cat]
        verts, faces = shape_mesh(shape)
        assert np.allclose(2 * np.abs(verts).max(0), shape.sizes, atol=1e-9) and faces.max() < len(verts)
        pts = shape.sample_surface(512, rng)
        t, _, _ = shape.raycast(np.array([0.3, 0.8, 1.5]), pts - np.array([0.3, 0.8, 1.5]))
        hit = np.isfinite(t)
        assert hit.mean() > 0.99 and np.all(t[hit] <= 1 + 1e-6)


# ------------------------------------------------------------------------------ labels from the images
def _surface(path: Path, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted samples of a mesh with their unit face normals (object frame, metres)."""
    v, f = hc._read_obj(path)
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(cross, axis=1)
    pick = rng.choice(len(f), n, p=area / area.sum())
    a, b = rng.random((2, n, 1))
    a, b = np.where(a + b > 1, 1 - a, a), np.where(a + b > 1, 1 - b, b)
    t = tri[pick]
    return t[:, 0] + a * (t[:, 1] - t[:, 0]) + b * (t[:, 2] - t[:, 0]), cross[pick] / area[pick, None]


def _fit_step(obs: np.ndarray, model: np.ndarray, normals: np.ndarray, R: np.ndarray, t: np.ndarray):
    """One Gauss-Newton step of the point-to-plane fit of the mesh to the observed points ``obs`` at the pose
    ``(R, t)``: the residuals there and how far the step moves each observed point (metres).

    In the object frame ``q = R^T (x - t)`` the step is ``q -> q + w x q + u``, the least-squares solution of
    ``((q + w x q + u - m) . n) = 0`` over the nearest mesh samples ``m`` facing the camera, with normals ``n``
    (so that the underside of a thin object is no match); directions that the points leave free, such as the
    rotation about a symmetry axis, are cut by ``rcond``."""
    eye = -R.T @ t  # the camera centre in the object frame
    facing = ((eye - model) * normals).sum(1) > 0
    model, normals = model[facing], normals[facing]
    q = (obs - t) @ R
    _, j = cKDTree(model).query(q)
    res = ((q - model[j]) * normals[j]).sum(1)
    x = np.linalg.lstsq(np.concatenate([np.cross(q, normals[j]), normals[j]], 1), -res, rcond=5e-3)[0]
    return np.abs(res), np.linalg.norm(np.cross(x[:3], q) + x[3:], axis=1)


def test_depth_mask_and_mesh_rederive_the_label_pose(hc_root: Path) -> None:
    """Each label pose is what depth, mask and mesh give. The masked depth, back-projected with the scene's
    intrinsics, lies on the posed mesh at the depth noise, and the label pose is the fixed point of the
    point-to-plane least-squares fit of the mesh to it (the fit's step from the label moves the observed points
    by less than 1.5 mm, none by 2.5 mm; most objects by 0.2 mm, 2-4 mm thin cutlery the most): that fixes the
    rotation and the translation along the surface normals. The mesh points that the depth
    shows project onto the instance mask both ways (inside it, and covering it), with the label box within 2
    pixels: that fixes the translation across the image. (There is no coord map to give correspondences, as the
    NOCS layout has; a flat face seen alone leaves its in-plane shift to the silhouette.)"""
    rng = np.random.default_rng(0)
    for scene, _stem, files in frames(hc_root):
        fx, fy, cx, cy = hc.load_intrinsics(scene / "intrinsics.txt")
        meta = hc.load_meta(scene / "meta.txt")
        label = read_label(files["label"])
        depth = np.asarray(Image.open(files["depth"])).astype(np.float64) / 1000.0
        inst = np.asarray(Image.open(files["instance"]))
        for k, iid in enumerate(label["instance_ids"]):
            model, normals = _surface(hc.mesh_path(hc_root, label["class_ids"][k], meta[iid][1]), 20000, rng)
            mask = inst == iid
            v, u = np.nonzero(mask & (depth > 0))
            z = depth[v, u]
            obs = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], 1)
            R, t = label["rotations"][k].astype(np.float64), label["translations"][k].astype(np.float64)
            res, moved = _fit_step(obs, model, normals, R, t)
            assert np.median(res) < 0.002 and np.percentile(res, 90) < 0.005, (files["label"], k)
            assert np.median(moved) < 0.0015 and moved.max() < 0.0025, (files["label"], k, np.median(moved))
            cam = model @ R.T + t
            pu = np.rint(cam[:, 0] / cam[:, 2] * fx + cx).astype(int)
            pv = np.rint(cam[:, 1] / cam[:, 2] * fy + cy).astype(int)
            seen = np.abs(depth[pv, pu] - cam[:, 2]) < 0.005  # mesh points the depth shows
            shown = np.zeros_like(mask)
            shown[pv[seen], pu[seen]] = True
            assert ndimage.binary_dilation(mask)[shown].mean() > 0.98, (files["label"], k)
            assert ndimage.binary_dilation(shown, iterations=2)[mask & (depth > 0)].mean() > 0.94, (files["label"], k)
            rows, cols = np.nonzero(shown.any(1))[0], np.nonzero(shown.any(0))[0]
            box = np.array([rows[0], cols[0], rows[-1] + 1, cols[-1] + 1])
            assert np.abs(box - label["bboxes"][k]).max() <= 2, (files["label"], k)


def test_a_wrong_pose_does_not_fit(hc_root: Path) -> None:
    """The fit above tells a wrong label apart: 5 mm off, 5 degrees off or with another scene's intrinsics, the
    residuals grow and the fit's step moves the points by millimetres."""
    rng = np.random.default_rng(0)
    scene, _stem, files = next(frames(hc_root, "scene*"))
    label, meta = read_label(files["label"]), hc.load_meta(scene / "meta.txt")
    iid, cid = label["instance_ids"][0], label["class_ids"][0]
    model, normals = _surface(hc.mesh_path(hc_root, cid, meta[iid][1]), 20000, rng)
    depth = np.asarray(Image.open(files["depth"])).astype(np.float64) / 1000.0
    v, u = np.nonzero((np.asarray(Image.open(files["instance"])) == iid) & (depth > 0))

    def fit(R: np.ndarray, t: np.ndarray, intrinsics: tuple[float, ...]) -> tuple[float, float]:
        fx, fy, cx, cy = intrinsics
        obs = np.stack([(u - cx) * depth[v, u] / fx, (v - cy) * depth[v, u] / fy, depth[v, u]], 1)
        res, moved = _fit_step(obs, model, normals, R, t)
        return float(np.median(res)), float(np.median(moved))

    R, t = label["rotations"][0].astype(np.float64), label["translations"][0].astype(np.float64)
    intr = hc.load_intrinsics(scene / "intrinsics.txt")
    good = fit(R, t, intr)
    c, s = np.cos(np.deg2rad(5)), np.sin(np.deg2rad(5))
    tilt = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])  # 5 degrees about the object's x axis: never a symmetry
    other = (intr[0] * 1.1, intr[1] * 1.1, intr[2] + 20, intr[3] - 20)
    for wrong in (fit(R, t + [0.0, 0.0, 0.005], intr), fit(R @ tilt, t, intr), fit(R, t, other)):
        assert wrong[0] > 1.25 * good[0] and wrong[1] > 0.002 > 4 * good[1], (good, wrong)


# ---------------------------------------------------------------------------------------------- readers
def test_train_reader_samples(hc_root: Path, synthetic_root: Path) -> None:
    ds = hc.HouseCat6DTrainDataset(hc_root, image_size=S, num_points=N, object_aware=True)
    assert len(ds) == 4 and [s.path.name for s in ds.scenes] == ["scene01", "scene02"]
    nocs = NOCSTrainDataset(synthetic_root, "real", image_size=S, num_points=N)[0]
    for i in range(len(ds)):
        s = ds[i]
        assert s["pts"].shape == (N, 3) and s["pts"].dtype == torch.float32
        assert s["rgb"].shape == (3, S, S) and s["choose"].shape == (N,) and s["choose"].dtype == torch.int64
        assert 0 <= int(s["choose"].min()) and int(s["choose"].max()) < S * S
        assert s["category"].shape == () and 0 <= int(s["category"]) < 10
        assert s["rotation"].shape == (3, 3) and s["translation"].shape == (3,) and s["size"].shape == (3,)
        assert s["model_points"].shape == (1024, 3) and s["pc_mask"].shape == (N,) and s["pc_mask"].dtype == torch.bool
        assert int(s["domain"]) == 1 and s["path"].startswith("scene0")
        assert s["pc_mask"].float().mean() > 0.9  # the mesh points fit the observed points
        assert set(s) == set(nocs)  # the NOCS reader's keys, shapes and dtypes
        assert all(s[k].dtype == nocs[k].dtype and s[k].dim() == nocs[k].dim() for k in s if k != "path")
    # the released default: no object-aware mask
    assert bool(hc.HouseCat6DTrainDataset(hc_root, image_size=S, num_points=N)[0]["pc_mask"].all())
    # the same key always gives the same sample; the sample's label is the frame's
    a, b = ds[(1, 7)], ds[(1, 7)]
    assert all(torch.equal(a[k], b[k]) for k in a if isinstance(a[k], torch.Tensor))


def test_train_reader_follows_the_released_rules(hc_root: Path) -> None:
    """Size label = gt_scales, symmetric rotations canonicalised (bottle, can, glass), points back-projected from
    the instance's pixels with the scene's own intrinsics."""
    ds = hc.HouseCat6DTrainDataset(
        hc_root, image_size=S, num_points=N, fill_holes=False, point_noise=False, color_jitter=False, image_noise=False
    )
    for i in range(len(ds)):
        for key in range(3):
            s = ds[(i, key)]
            scene = ds.scenes[ds.frames[i][0]]
            files = hc.frame_files(scene.path, ds.frames[i][1])
            label = read_label(files["label"])
            cat = int(s["category"])
            k = [
                j
                for j, c in enumerate(label["class_ids"])
                if c == cat + 1 and np.allclose(label["gt_scales"][j], s["size"])
            ][0]
            R = torch.from_numpy(label["rotations"][k])[None]
            expected = canonicalize_symmetric(R, torch.tensor([cat]), HOUSECAT6D_SYMMETRIC_IDS)[0]
            assert torch.allclose(s["rotation"], expected) and (cat in HOUSECAT6D_SYMMETRIC_IDS) != torch.equal(
                expected, R[0]
            )
            fx, fy, cx, cy = scene.intrinsics
            pts = s["pts"].double().numpy()
            u, v = pts[:, 0] / pts[:, 2] * fx + cx, pts[:, 1] / pts[:, 2] * fy + cy
            assert np.abs(u - np.rint(u)).max() < 1e-3 and np.abs(v - np.rint(v)).max() < 1e-3
            depth = np.asarray(Image.open(files["depth"]))
            inst = np.asarray(Image.open(files["instance"]))
            u, v = np.rint(u).astype(int), np.rint(v).astype(int)
            assert np.all(inst[v, u] == label["instance_ids"][k])
            assert np.allclose(depth[v, u] / 1000.0, pts[:, 2], atol=1e-6)


def test_reader_uses_each_scenes_intrinsics(hc_root: Path, tmp_path: Path) -> None:
    root = copy_tree(hc_root, tmp_path / "hc")
    kw = dict(image_size=S, num_points=N, fill_holes=False, point_noise=False, color_jitter=False, image_noise=False)
    before = hc.HouseCat6DTrainDataset(root, **kw)[(0, 3)]["pts"]
    k = np.loadtxt(root / "scene01" / "intrinsics.txt")
    k[0, 0] *= 2.0
    np.savetxt(root / "scene01" / "intrinsics.txt", k)
    after = hc.HouseCat6DTrainDataset(root, **kw)[(0, 3)]["pts"]
    assert torch.allclose(after[:, 0] * 2, before[:, 0], atol=1e-6) and torch.equal(after[:, 1:], before[:, 1:])
    te_before = hc.HouseCat6DTestDataset(hc_root, image_size=S, num_points=N, fill_holes=False)[0]["pts"]
    te_after = hc.HouseCat6DTestDataset(root, image_size=S, num_points=N, fill_holes=False)[0]["pts"]
    assert torch.equal(te_before, te_after)  # test_scene1 keeps its own file


def test_test_reader_items(hc_root: Path, synthetic_root: Path) -> None:
    ds = hc.HouseCat6DTestDataset(hc_root, image_size=S, num_points=N)
    assert len(ds) == 4 and {s.path.name for s in ds.scenes} == {"test_scene1", "test_scene2"}
    nocs_item = NOCSTestDataset(synthetic_root, "REAL275", image_size=S, num_points=N)[0]
    for i in range(len(ds)):
        item = ds[i]
        assert set(item) == set(nocs_item)
        label = read_label(Path(item["result_path"]))
        g = len(label["instance_ids"])
        assert item["kept"].shape == (g,) and bool(item["kept"].all())
        assert item["pts"].shape == (g, N, 3) and item["rgb"].shape == (g, 3, S, S) and item["choose"].shape == (g, N)
        assert item["gt_class_ids"].tolist() == [c - 1 for c in label["class_ids"]] == item["pred_class_ids"].tolist()
        assert torch.equal(item["category"], item["pred_class_ids"]) and bool((item["pred_scores"] == 1).all())
        assert (
            torch.equal(item["pred_bboxes"], item["gt_bboxes"])
            and item["gt_bboxes"].tolist() == label["bboxes"].tolist()
        )
        rts, scales = item["gt_RTs"].double().numpy(), item["gt_scales"].double().numpy()
        norm = np.linalg.norm(label["gt_scales"], axis=1)
        assert np.array_equal(rts[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (g, 1)))
        assert np.allclose(rts[:, :3, :3] / norm[:, None, None], label["rotations"], atol=1e-6)
        assert np.allclose(rts[:, :3, 3], label["translations"]) and np.allclose(np.linalg.norm(scales, axis=1), 1)
        assert np.allclose(scales * norm[:, None], label["gt_scales"], atol=1e-6)
        assert bool((item["gt_handle_visibility"] == 1).all()) and int(item["domain"]) == 1
        assert item["path"] == f"{Path(item['result_path']).parents[1].name}/{Path(item['result_path']).name[:6]}"


def test_test_reader_keeps_instances_with_more_than_16_valid_pixels(hc_root: Path, tmp_path: Path) -> None:
    """The released rule: more than 16 pixels of instance map == id with depth, in the whole frame."""
    root = copy_tree(hc_root, tmp_path / "hc")
    files = hc.frame_files(root / "test_scene1", "000000")
    inst = np.asarray(Image.open(files["instance"])).copy()
    depth = np.asarray(Image.open(files["depth"]))
    label = read_label(files["label"])
    ids = label["instance_ids"]
    for iid, keep in zip(ids[:2], (16, 17)):  # the first keeps 16 valid pixels, the second 17
        where = np.flatnonzero(((inst == iid) & (depth > 0)).reshape(-1))
        flat = inst.reshape(-1)
        flat[where[keep:]] = 0
        flat[np.flatnonzero((inst.reshape(-1) == iid) & (depth.reshape(-1) == 0))] = 0
    Image.fromarray(inst).save(files["instance"])
    item = hc.HouseCat6DTestDataset(root, image_size=S, num_points=N, fill_holes=False)[0]
    assert item["kept"].tolist()[:2] == [False, True] and all(item["kept"].tolist()[2:])
    assert item["pts"].shape[0] == len(ids) - 1 and item["gt_class_ids"].shape == (len(ids),)


# --------------------------------------------------------------------------------------- bad files
def test_bad_files_name_the_file_and_the_fix(hc_root: Path, tmp_path: Path) -> None:
    root = copy_tree(hc_root, tmp_path / "hc")
    kw = dict(image_size=S, num_points=N, on_bad_frame="raise")
    (root / "scene01" / "depth" / "000000.png").unlink()
    with pytest.raises(BadFrameError, match=r"missing depth image: .*scene01/depth/000000.png\. Fix: re-create"):
        hc.HouseCat6DTrainDataset(root, **kw)[0]
    Image.new("RGB", (640, 480)).save(root / "scene01" / "rgb" / "000001.png")
    with pytest.raises(BadFrameError, match=r"colour image is 640x480, expected 1096x852: .*scene01/rgb/000001.png"):
        hc.HouseCat6DTrainDataset(root, **kw)[1]
    label = read_label(root / "test_scene1" / "labels" / "000000_label.pkl")
    del label["gt_scales"]
    with open(root / "test_scene1" / "labels" / "000000_label.pkl", "wb") as f:
        pickle.dump(label, f)
    with pytest.raises(BadFrameError, match=r"test label lacks key\(s\) \['gt_scales'\]: .*000000_label.pkl. Fix"):
        hc.HouseCat6DTestDataset(root, **kw)[0]
    skipped = hc.HouseCat6DTestDataset(root, **{**kw, "on_bad_frame": "skip"})[0]
    assert skipped["skipped"] and "gt_scales" in skipped["reason"] and skipped["pts"].shape == (0, N, 3)
    (root / "scene02" / "labels" / "000000_label.pkl").write_bytes(b"not a pickle")
    with pytest.raises(BadFrameError, match=r"unreadable training label .*scene02/labels/000000_label.pkl"):
        hc.HouseCat6DTrainDataset(root, **kw)[2]
    # skip: another frame of the item's own stream, counted
    ds = hc.HouseCat6DTrainDataset(root, **{**kw, "on_bad_frame": "skip"})
    assert ds[0]["path"] == "scene02/000001" and ds.skipped >= 1  # the one good frame left
    for mesh in (root / "obj_models_small_size_final").glob("*/*-syn_train00.obj"):
        mesh.unlink()
    with pytest.raises(BadFrameError, match=r"missing object mesh: .*obj_models_small_size_final/.*\.obj\. Fix: put"):
        hc.HouseCat6DTrainDataset(root, **kw)[3]


def test_bad_roots_and_scene_files(hc_root: Path, tmp_path: Path, synthetic_root: Path) -> None:
    with pytest.raises(DataError, match="does not exist.*--layout housecat6d"):
        hc.HouseCat6DTrainDataset(tmp_path / "nowhere")
    with pytest.raises(DataError, match=r"no scene\*/rgb/ folder in .*HouseCat6D layout"):
        hc.HouseCat6DTrainDataset(synthetic_root)  # a NOCS root
    root = copy_tree(hc_root, tmp_path / "hc")
    (root / "scene02" / "intrinsics.txt").write_text("1 2 3\n")
    with pytest.raises(DataError, match=r"bad camera intrinsics .*scene02/intrinsics.txt: expected a 3x3 matrix"):
        hc.HouseCat6DTrainDataset(root)
    (root / "scene02" / "intrinsics.txt").unlink()
    with pytest.raises(DataError, match=r"missing camera intrinsics: .*scene02/intrinsics.txt"):
        hc.HouseCat6DTrainDataset(root)
    (root / "test_scene2" / "meta.txt").unlink()  # test scenes need no meta file
    hc.HouseCat6DTestDataset(root)
    shutil.rmtree(root / "scene02")
    (root / "scene01" / "meta.txt").write_text("1 2\n")
    with pytest.raises(DataError, match=r"scene01/meta.txt line 1: '1 2' is not 'inst_id class_id <class>-<name>'"):
        hc.HouseCat6DTrainDataset(root)


# ------------------------------------------------------------------------------- data module, network
def test_datamodule_housecat6d(hc_root: Path) -> None:
    dm = NOCSDataModule(
        "housecat6d", hc_root, image_size=S, num_points=N, batch_size=2, num_categories=10, val_max_frames=1
    )
    assert dm.category_set == "housecat6d" and dm.per_batch == [2]
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["pts"].shape == (2, N, 3) and batch["model_points"].shape == (2, 1024, 3)
    assert len(dm.train_dataloader()) == 2  # one pass over the 4 training frames (released: drop_last)
    assert len(dm.val_dataloader()) == 1
    frames_ = next(iter(dm.test_dataloader()))
    assert isinstance(frames_, list) and frames_[0]["path"] == "test_scene1/000000"
    assert NOCSDataModule("housecat6d").root == Path.cwd() / "data" / "housecat6d"  # conf/data/housecat6d.yaml
    with pytest.raises(ValueError, match="num_categories=6, but dataset housecat6d has 10 categories"):
        NOCSDataModule("housecat6d", hc_root, num_categories=6)
    with pytest.raises(ValueError, match="num_categories=10, but dataset real275 has 6"):
        NOCSDataModule("real275", num_categories=10)
    with pytest.raises(ValueError, match="object_aware=False is a HouseCat6D option"):
        NOCSDataModule("real275", object_aware=False)
    with pytest.raises(ValueError, match="category_set='nocs', but dataset housecat6d has 'housecat6d'"):
        NOCSDataModule("housecat6d", category_set="nocs")


def test_housecat6d_epochs_draw_every_frame_once(hc_root: Path) -> None:
    """4 training frames, batches of 2 (a multiple): each epoch is a permutation of the 4, as the released reader
    shuffles its frames; the NOCS sets keep the released rule (with replacement when the frames are no more
    than the draws)."""
    dm = NOCSDataModule("housecat6d", hc_root, image_size=S, num_points=N, batch_size=2, num_categories=10)
    dm.setup("fit")
    sampler = dm.train_batch_sampler()
    assert sampler.permute and len(sampler) == 2
    epochs = [sorted(f for batch in sampler for _, f, _ in batch) for _ in range(5)]
    assert epochs == [[0, 1, 2, 3]] * 5
    from agpose.data.datamodule import EpochBatchSampler

    longer = EpochBatchSampler([4], [2], num_batches=5, seed=3, permute=True)  # 10 draws: 3 passes, cut
    draws = [f for batch in longer for _, f, _ in batch]
    assert sorted(draws[:4]) == sorted(draws[4:8]) == [0, 1, 2, 3]
    nocs = EpochBatchSampler([4], [2], num_batches=2, seed=3)
    assert any(len({f for b in nocs for _, f, _ in b}) < 4 for _ in range(20))  # with replacement, as released


def test_config_takes_the_category_count_from_the_data(hc_root: Path) -> None:
    from hydra.utils import instantiate

    from agpose.config import compose
    from agpose.losses import LossSet
    from agpose.models import AGPose

    cfg = compose("train", ["data=housecat6d", f"data.root={hc_root}", "kpt=16", "K=8", "data.image_size=32"])
    assert cfg.data.num_categories == 10 == cfg.model.net.num_categories == cfg.model.net.nocs_head.num_categories
    assert cfg.data.category_set == "housecat6d" and compose("train", []).data.category_set == "nocs"
    assert compose("train", ["data=real275"]).model.net.num_categories == 6
    assert compose("train", ["data=housecat6d", "model=agpose_official"]).model.net.nocs_head.num_categories == 10
    dm = instantiate(cfg.data, batch_size=2, num_workers=0, pin_memory=False)  # the demo recipe: 512 points
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    batch["category"][:] = 9  # the tube: an id the 6-category network would refuse
    torch.manual_seed(0)
    net = AGPose.from_preset("agpose", ["data=housecat6d", "kpt=16", "K=8"])
    out = net(batch)
    losses = LossSet.from_preset("div_ucd")(out, batch)
    assert out["rotation"].shape == (2, 3, 3) and torch.isfinite(losses["loss"])


# --------------------------------------------------------------------------------------- prepare, CLI
def test_prepare_on_a_good_and_a_broken_tree(hc_root: Path, tmp_path: Path, capsys) -> None:
    assert prepare.main([str(hc_root), "--dataset", "housecat6d"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"HouseCat6D data root: {hc_root}") and out.rstrip().endswith("ready")
    root = copy_tree(hc_root, tmp_path / "hc")
    (root / "scene01" / "intrinsics.txt").unlink()
    shutil.rmtree(root / "test_scene1")
    shutil.rmtree(root / "test_scene2")
    (root / "scene02" / "instance" / "000001.png").unlink()
    rep = prepare.check_root(root, "housecat6d", frames=8)
    assert not rep.ok
    bad = {c.name: c for c in rep.checks if not c.ok}
    assert set(bad) == {"scene*_files", "test_scene*", "training_sample"}
    assert "missing camera intrinsics: " + str(root / "scene01" / "intrinsics.txt") in bad["scene*_files"].detail
    assert (
        "missing instance mask: " + str(root / "scene02" / "instance" / "000001.png") in bad["training_sample"].detail
    )
    assert "download HouseCat6D" in bad["test_scene*"].fix
    assert prepare.main([str(root), "--dataset", "housecat6d"]) == 1
    assert "NOT ready" in capsys.readouterr().out
    assert prepare.main([str(tmp_path / "nowhere"), "--dataset", "housecat6d", "--frames", "0"]) == 1


def test_cli_and_rerun(hc_root: Path, tmp_path: Path, capsys) -> None:
    args = ["--layout", "housecat6d", "--n-train", "2", "--n-test", "2", "--train-scenes", "2"]
    args += ["--val-scenes", "1", "--test-scenes", "2", "--no-progress"]
    root = copy_tree(hc_root, tmp_path / "hc")
    assert syn.main([str(root), *args]) == 0  # the same arguments: nothing to do
    assert "nothing to do" in capsys.readouterr().out
    assert syn.main([str(tmp_path / "nocs"), "--test-scenes", "2"]) == 2  # a housecat6d option without the layout
    with pytest.raises(TypeError, match="housecat6d layout only"):
        syn.generate(tmp_path / "nocs2", layout="nocs", n_test_scenes=2)
    with pytest.raises(ValueError, match="layout must be"):
        syn.generate(tmp_path / "x", layout="ycb")


@pytest.mark.slow
def test_train_and_eval_on_housecat6d_as_typed(hc_root: Path, tmp_path: Path) -> None:
    """A one-batch run on the generated tree draws its validation frames; agpose.eval evaluates its checkpoint
    with the HouseCat6D evaluation: metrics for the ten categories (the README's fast_dev_run command runs in
    test_commands)."""
    import json
    import subprocess
    import sys

    def agpose(*args: str) -> dict:
        proc = subprocess.run([sys.executable, "-m", *args], cwd=tmp_path, capture_output=True, text=True, timeout=900)
        assert proc.returncode == 0, proc.stderr[-3000:]
        found = sorted(tmp_path.glob("logs/*/runs/*/metrics.json"), key=lambda p: p.stat().st_mtime)
        return json.loads(found[-1].read_text())

    agpose(
        "agpose.train", "data=housecat6d", f"data.root={hc_root}", "trainer.max_epochs=1",
        "data.num_mini_batch_per_epoch=1", "test=false", "logger=csv",
    )  # fmt: skip
    ckpt = next(tmp_path.glob("logs/train/runs/*/checkpoints/last.ckpt"))
    # the validation drew HouseCat6D frames (the frames carry their colour image and intrinsics)
    run = ckpt.parents[1]
    assert list(run.glob("viz/epoch_000/*_boxes.jpg")) and list(run.glob("viz/epoch_000/*_keypoints.jpg"))
    assert "drawing skipped" not in (run / "train.log").read_text()
    evaluated = agpose("agpose.eval", f"ckpt_path={ckpt}", "data=housecat6d", f"data.root={hc_root}")
    assert evaluated["status"] == "completed"
    names = {k.split("/")[0] for k in evaluated["metrics"]}
    assert names == set(HOUSECAT6D_CATEGORIES) | {"mean"}  # metrics for the ten categories
    assert "mean/5deg10cm" in evaluated["metrics"]  # HouseCat6D's grid has 10 cm
