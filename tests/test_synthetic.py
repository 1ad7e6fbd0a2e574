"""Tests of the synthetic NOCS generator (agpose.data.synthetic) on the session fixture tree."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from agpose.data import scenes, synthetic_scenes
from agpose.data import synthetic as syn
from agpose.data.constants import CAMERA_INTRINSICS, MASK_BACKGROUND, REAL_INTRINSICS, SYNSETS
from agpose.data.shapes import build_shape

SPLITS = [("camera", "train"), ("camera", "val"), ("real", "train"), ("real", "test")]
LABEL_KEYS = {"class_ids", "instance_ids", "bboxes", "scales", "sizes", "rotations", "translations", "model_list"}


def _frames(root: Path):
    for domain, split in SPLITS:
        for line in (root / domain / f"{split}_list.txt").read_text().splitlines():
            yield domain, split, line, root / domain / line


def _load(base: Path) -> dict:
    out = {
        "color": np.array(Image.open(f"{base}_color.png")),
        "depth": np.array(Image.open(f"{base}_depth.png")),
        "mask": np.array(Image.open(f"{base}_mask.png")),
        "coord": np.array(Image.open(f"{base}_coord.png")),
    }
    with open(f"{base}_label.pkl", "rb") as f:
        out["label"] = pickle.load(f)
    out["meta"] = [line.split() for line in Path(f"{base}_meta.txt").read_text().splitlines()]
    return out


def _backproject(depth_mm: np.ndarray, pix: np.ndarray, intr) -> np.ndarray:
    fx, fy, cx, cy = intr
    v, u = pix
    z = depth_mm[v, u].astype(np.float64) / 1000.0
    return np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], 1)


def _umeyama(src: np.ndarray, dst: np.ndarray):
    """Similarity (s, R, t) minimising |dst - (s R src + t)|^2."""
    ms, md = src.mean(0), dst.mean(0)
    xs, xd = src - ms, dst - md
    U, D, Vt = np.linalg.svd(xd.T @ xs / len(src))
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = np.trace(np.diag(D) @ S) / (xs**2).sum(1).mean()
    return s, R, md - s * R @ ms


def _dilate(m: np.ndarray) -> np.ndarray:
    out = m.copy()
    out[1:] |= m[:-1]
    out[:-1] |= m[1:]
    res = out.copy()
    res[:, 1:] |= out[:, :-1]
    res[:, :-1] |= out[:, 1:]
    return res


def _dilate_max(a: np.ndarray) -> np.ndarray:
    out = a.copy()
    out[1:] = np.maximum(out[1:], a[:-1])
    out[:-1] = np.maximum(out[:-1], a[1:])
    res = out.copy()
    res[:, 1:] = np.maximum(res[:, 1:], out[:, :-1])
    res[:, :-1] = np.maximum(res[:, :-1], out[:, 1:])
    return res


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


# ------------------------------------------------------------------------------------------------
def test_tree_and_lists(synthetic_root: Path):
    root = synthetic_root
    marker = json.loads((root / scenes.MARKER).read_text())
    assert marker["complete"] and marker["args"]["n_train"] == 8 and marker["args"]["seed"] == 0
    counts = {("camera", "train"): 8, ("camera", "val"): 4, ("real", "train"): 8, ("real", "test"): 4}
    for (domain, split), n in counts.items():
        lines = (root / domain / f"{split}_list.txt").read_text().split("\n")
        assert lines[-1] == "" and all(lines[:-1]), "one frame per line, no blank lines"
        assert len(lines) - 1 == n
        assert (root / domain / f"{split}_list_all.txt").read_text() == "\n".join(lines)
        for line in lines[:-1]:
            parts = line.split("/")
            assert parts[0] == split
            if domain == "camera":
                assert len(parts[1]) == 5 and len(parts[2]) == 4
            else:
                assert parts[1].startswith("scene_") and len(parts[2]) == 4
    assert {p.parts[-2] for p in (root / "real" / "train").glob("scene_*/0000_color.png")} == {
        f"scene_{k}" for k in range(1, 8)
    }
    for _, _, _line, base in _frames(root):
        for suffix in ("color.png", "depth.png", "mask.png", "coord.png", "meta.txt", "label.pkl"):
            assert Path(f"{base}_{suffix}").is_file(), (base, suffix)
        if "/camera/" in str(base):
            assert Path(str(base).replace("/camera/", "/camera_full_depths/") + "_composed.png").is_file()
    assert len(list((root / "segmentation_results" / "CAMERA25").glob("results_val_*.pkl"))) == 4
    assert len(list((root / "segmentation_results" / "REAL275").glob("results_test_scene_*.pkl"))) == 4


def test_obj_models(synthetic_root: Path):
    models = {}
    for key in ("camera_train", "camera_val", "real_train", "real_test"):
        with open(synthetic_root / "obj_models" / f"{key}.pkl", "rb") as f:
            models[key] = pickle.load(f)
        assert len(models[key]) == 6 * 2
        for _name, pts in models[key].items():
            assert pts.shape == (1024, 3) and pts.dtype == np.float64
            ext = pts.max(0) - pts.min(0)
            assert 0.9 < np.linalg.norm(ext) <= 1.0 + 1e-9, "unit bounding-box diagonal"
            assert np.all(np.abs(pts) <= 0.5) and np.all(np.abs(pts.max(0) + pts.min(0)) < 0.05), "centred"
    assert not set(models["camera_train"]) & set(models["camera_val"])
    assert not set(models["real_train"]) & set(models["real_test"])
    # which models each split's frames use
    for domain, split, _, base in _frames(synthetic_root):
        key = {"train": f"{domain}_train", "val": "camera_val", "test": "real_test"}[split]
        names = _load(base)["label"]["model_list"]
        assert set(names) <= set(models[key])


def test_label_meta_and_images(synthetic_root: Path):
    for domain, split, _, base in _frames(synthetic_root):
        fr = _load(base)
        lab, meta = fr["label"], fr["meta"]
        test = split != "train"
        assert set(lab) == (LABEL_KEYS | {"poses", "handle_visibility"} if test else LABEL_KEYS)
        n = len(lab["instance_ids"])
        assert 1 <= n <= 5
        if test:
            assert isinstance(lab["class_ids"], np.ndarray) and lab["poses"].shape == (n, 4, 4)
        else:
            assert isinstance(lab["class_ids"], list) and all(type(c) is int for c in lab["class_ids"])
        assert isinstance(lab["instance_ids"], list) and isinstance(lab["model_list"], list)
        for key, dtype, shape in [
            ("bboxes", np.int32, (n, 4)),
            ("scales", np.float32, (n,)),
            ("sizes", np.float32, (n, 3)),
            ("rotations", np.float32, (n, 3, 3)),
            ("translations", np.float32, (n, 3)),
        ]:
            assert lab[key].dtype == dtype and lab[key].shape == shape, key
        assert np.allclose(np.linalg.norm(lab["sizes"], axis=1), 1, atol=1e-5)
        assert np.allclose(np.linalg.det(lab["rotations"]), 1, atol=1e-5)
        assert np.all((lab["translations"][:, 2] > 0.25) & (lab["translations"][:, 2] < 2.5))
        # meta: ids in order, 4 fields (CAMERA) / 3 fields (REAL); category objects first, then
        # CAMERA distractors (class 0, in the mask but not in the label)
        assert [int(m[0]) for m in meta] == list(range(1, len(meta) + 1))
        assert lab["instance_ids"] == list(range(1, n + 1))
        assert [int(m[1]) for m in meta[:n]] == list(lab["class_ids"])
        assert all(int(m[1]) == 0 for m in meta[n:]) and (domain == "camera" or len(meta) == n)
        assert all(len(m) == (4 if domain == "camera" else 3) for m in meta)
        assert [m[-1] for m in meta[:n]] == lab["model_list"]
        if domain == "camera":
            assert all(m[2] == SYNSETS[int(m[1])] for m in meta[:n])
            assert all(m[2] in scenes.DISTRACTOR_SYNSETS for m in meta[n:])
        # images
        assert fr["color"].shape == (480, 640, 3) and fr["color"].dtype == np.uint8
        assert fr["coord"].shape == (480, 640, 3) and fr["coord"].dtype == np.uint8
        assert fr["mask"].shape == (480, 640) and fr["mask"].dtype == np.uint8
        assert fr["depth"].shape == (480, 640) and fr["depth"].dtype == np.uint16
        assert Image.open(f"{base}_depth.png").mode == "I;16"
        ids = set(np.unique(fr["mask"]).tolist())
        assert MASK_BACKGROUND in ids and ids - {MASK_BACKGROUND} <= {int(m[0]) for m in meta}
        assert ids >= set(lab["instance_ids"])
        for k, iid in enumerate(lab["instance_ids"]):
            m = fr["mask"] == iid
            rows, cols = np.nonzero(m.any(1))[0], np.nonzero(m.any(0))[0]
            assert lab["bboxes"][k].tolist() == [rows[0], cols[0], rows[-1] + 1, cols[-1] + 1]
            y1, x1, y2, x2 = lab["bboxes"][k]
            assert y2 - y1 <= 440 and x2 - x1 <= 600
            assert (m & (fr["depth"] > 0)).sum() >= 64
        if domain == "camera":  # raw depth: objects only, exact; composed: plus background
            comp = np.array(Image.open(str(base).replace("/camera/", "/camera_full_depths/") + "_composed.png"))
            obj = fr["mask"] != MASK_BACKGROUND
            assert np.all(fr["depth"][~obj] == 0) and np.all(fr["depth"][obj] > 0)
            assert np.array_equal(comp[obj], fr["depth"][obj]) and (comp[~obj] > 0).mean() > 0.3


def test_camera_frames_hold_distractors(synthetic_root: Path):
    """Distractors: class 0 in _meta.txt, an id in the mask, no label entry, coord 0 (seed 0 has some)."""
    found = 0
    for domain, _split, _, base in _frames(synthetic_root):
        fr = _load(base)
        extra = [int(m[0]) for m in fr["meta"] if int(m[1]) == 0]
        assert domain == "camera" or not extra
        for iid in extra:
            assert iid not in fr["label"]["instance_ids"]
            assert np.all(fr["coord"][fr["mask"] == iid] == 0)
            found += int(np.any(fr["mask"] == iid))
    assert found >= 1


def test_depth_and_coord_recover_the_label_pose(synthetic_root: Path):
    """Back-projected masked depth vs decoded coords (Umeyama) gives the label's s, R, t."""
    worst = {"rot": 0.0, "trans": 0.0, "scale": 0.0}
    for domain, _split, _, base in _frames(synthetic_root):
        fr = _load(base)
        lab = fr["label"]
        intr = CAMERA_INTRINSICS if domain == "camera" else REAL_INTRINSICS
        depths = [fr["depth"]]  # REAL: the noisy sensor depth; CAMERA: the exact raw depth ...
        if domain == "camera":  # ... and the composed depth the readers use
            depths.append(np.array(Image.open(str(base).replace("/camera/", "/camera_full_depths/") + "_composed.png")))
        coord = fr["coord"].astype(np.float64) / 255.0
        coord[..., 2] = 1.0 - coord[..., 2]
        for depth in depths:
            for k, iid in enumerate(lab["instance_ids"]):
                pix = np.nonzero((fr["mask"] == iid) & (depth > 0))
                s, R, t = _umeyama(coord[pix] - 0.5, _backproject(depth, pix, intr))
                worst["rot"] = max(worst["rot"], _angle_deg(R, lab["rotations"][k].astype(np.float64)))
                worst["trans"] = max(worst["trans"], float(np.linalg.norm(t - lab["translations"][k])))
                worst["scale"] = max(worst["scale"], abs(s / lab["scales"][k] - 1))
    assert worst["rot"] < 1.0, worst
    assert worst["trans"] < 0.005, worst
    assert worst["scale"] < 0.01, worst


def test_model_points_lie_on_the_rendered_surface(synthetic_root: Path):
    models = {}
    for key in ("camera_train", "camera_val", "real_train", "real_test"):
        with open(synthetic_root / "obj_models" / f"{key}.pkl", "rb") as f:
            models.update(pickle.load(f))
    for domain, _split, _, base in _frames(synthetic_root):
        if domain != "camera":  # the raw CAMERA depth is exact: a sharp test of the surface
            continue
        fr = _load(base)
        lab = fr["label"]
        fx, fy, cx, cy = CAMERA_INTRINSICS
        coord = fr["coord"].astype(np.float64) / 255.0
        coord[..., 2] = 1.0 - coord[..., 2]
        for k, iid in enumerate(lab["instance_ids"]):
            pts = models[lab["model_list"][k]]
            # (a) every observed NOCS point has a model point nearby (1024 points: spacing ~0.03)
            obs = coord[fr["mask"] == iid] - 0.5
            obs = obs[:: max(1, len(obs) // 1000)]
            nn = np.sqrt(((obs[:, None] - pts[None]) ** 2).sum(-1)).min(1)
            assert np.percentile(nn, 99) < 0.06, (base, k)
            # (b) the posed model points project into the silhouette and never in front of the surface
            cam = lab["scales"][k] * pts @ lab["rotations"][k].T.astype(np.float64) + lab["translations"][k]
            u = np.rint(cam[:, 0] / cam[:, 2] * fx + cx).astype(int)
            v = np.rint(cam[:, 1] / cam[:, 2] * fy + cy).astype(int)
            assert np.all((u >= 0) & (u < 640) & (v >= 0) & (v < 480))
            hit = fr["mask"][v, u]
            near = _dilate(fr["mask"] == iid)  # silhouette rim points may round to a background pixel
            assert near[v, u].all() or (near[v, u] | (hit != MASK_BACKGROUND)).all(), (base, k)
            # nearest rendered surface around each projection (3x3: sub-pixel rim); the raw CAMERA
            # depth holds every object, so occluded points lie behind another object's surface
            zin = np.where(fr["depth"] > 0, fr["depth"] / 1000.0, np.inf)
            zmin = -_dilate_max(-zin)
            assert np.mean(cam[:, 2] < zmin[v, u] - 0.002) < 0.005, "model points in front of the surface"
            own = hit == iid
            on = np.abs(cam[own, 2] - fr["depth"][v[own], u[own]] / 1000.0) < 0.002
            assert on.sum() > 0.15 * len(pts), "model points on the visible surface"


def test_model_points_are_first_hits_of_their_rays():
    """Shape code: each surface sample is where the ray through it first meets the shape, or behind."""
    rng = np.random.default_rng(0)
    for cat in range(6):
        shape = build_shape(cat, rng)
        pts = shape.sample_surface(1024, rng)
        for eye in (np.array([0.3, 0.8, 1.5]), np.array([-1.2, -0.4, 0.7]), np.array([0.05, 2.0, -0.1])):
            t, _, _ = shape.raycast(eye, pts - eye)  # the point itself is at t = 1
            hit = np.isfinite(t)
            assert hit.mean() > 0.99, cat  # misses: numerically tangent rays at the silhouette
            assert np.all(t[hit] <= 1 + 1e-6), cat
            assert np.mean(np.abs(t[hit] - 1) < 1e-6) > 0.05, cat  # the visible ones are hit exactly


def test_segmentation_results(synthetic_root: Path):
    for sub, domain, pattern in (
        ("CAMERA25", "camera", "results_val_*.pkl"),
        ("REAL275", "real", "results_test_*.pkl"),
    ):
        files = sorted((synthetic_root / "segmentation_results" / sub).glob(pattern))
        for path in files:
            with open(path, "rb") as f:
                res = pickle.load(f)
            assert res["image_path"].startswith(f"data/{domain}/")
            base = synthetic_root / res["image_path"][5:]
            assert path.name == "results_" + "_".join(res["image_path"].split("/")[-3:]) + ".pkl"
            fr = _load(base)
            lab = fr["label"]
            g = len(lab["instance_ids"])
            assert res["gt_class_ids"].tolist() == list(lab["class_ids"])
            assert np.array_equal(res["gt_bboxes"], lab["bboxes"]) and res["gt_bboxes"].dtype == np.int32
            RT = res["gt_RTs"]
            assert RT.shape == (g, 4, 4)
            assert np.all(RT[:, 3, :] == np.array([0, 0, 0, 1]))
            s = np.cbrt(np.linalg.det(RT[:, :3, :3]))
            assert np.allclose(s, lab["scales"], rtol=1e-5)
            assert np.allclose(RT[:, :3, :3] / s[:, None, None], lab["rotations"], atol=1e-5)
            assert np.allclose(RT[:, :3, 3], lab["translations"])
            assert np.array_equal(res["gt_scales"], lab["sizes"])
            assert res["gt_handle_visibility"].shape == (g,)
            assert set(res["gt_handle_visibility"].tolist()) <= {0, 1}
            assert np.all(res["gt_handle_visibility"][res["gt_class_ids"] != 6] == 1)
            assert np.array_equal(res["gt_handle_visibility"], lab["handle_visibility"])
            m = len(res["pred_class_ids"])
            assert m >= 1
            assert res["pred_bboxes"].shape == (m, 4) and np.issubdtype(res["pred_bboxes"].dtype, np.integer)
            assert np.all(res["pred_bboxes"][:, 2:] > res["pred_bboxes"][:, :2])
            assert res["pred_masks"].shape == (480, 640, m) and res["pred_masks"].dtype == bool
            assert np.all(np.diff(res["pred_scores"]) <= 0) and np.all(
                (res["pred_scores"] > 0) & (res["pred_scores"] <= 1)
            )
            assert set(res["pred_class_ids"].tolist()) <= set(range(1, 7))
            for j in range(m):  # boxes are the mask extents
                mj = res["pred_masks"][:, :, j]
                rows, cols = np.nonzero(mj.any(1))[0], np.nonzero(mj.any(0))[0]
                assert res["pred_bboxes"][j].tolist() == [rows[0], cols[0], rows[-1] + 1, cols[-1] + 1]
            # at least one detection overlaps a GT instance with > 16 valid pixels
            valid = [(res["pred_masks"][:, :, j] & (fr["depth"] > 0)).sum() > 16 for j in range(m)]
            assert any(valid)


def test_oracle_predictions_score_full_marks(synthetic_root: Path):
    """Result pkls whose predictions equal the GT score 100 % in the NOCS evaluator."""
    try:
        from agpose.metrics.evaluate import evaluate_results
    except ImportError:  # pragma: no cover - evaluator not there yet
        pytest.skip("agpose.metrics.evaluate.evaluate_results not available")
    results = []
    for path in sorted((synthetic_root / "segmentation_results").glob("*/results_*.pkl")):
        with open(path, "rb") as f:
            r = pickle.load(f)
        g = len(r["gt_class_ids"])
        results.append(
            {k: r[k] for k in ("gt_class_ids", "gt_RTs", "gt_scales", "gt_handle_visibility")}
            | {
                "pred_class_ids": r["gt_class_ids"],
                "pred_RTs": r["gt_RTs"],
                "pred_scales": r["gt_scales"],
                "pred_scores": np.ones(g, np.float32),
            }
        )
    out = evaluate_results(results)
    assert out["mean/IoU75"] == 1.0 and out["mean/5deg2cm"] == 1.0


def _content(path: Path):
    """What a generated file holds: a PNG's pixels, a pickle's data, a text's text."""
    if path.suffix == ".png":
        return np.asarray(Image.open(path))
    if path.suffix == ".pkl":
        with open(path, "rb") as f:
            return pickle.load(f)
    return path.read_text()


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    return bool(a == b)


def test_frames_are_deterministic_and_independent(synthetic_root: Path, tmp_path: Path):
    """A frame depends only on (seed, split, index): rebuilt alone, with other split sizes and in one
    process, it holds exactly what the fixture's does (made by 2 worker processes on this machine: a check of
    determinism in one environment, not a stored expectation; another processor may render other last bits)."""
    models = syn.build_models(0, 2, 2)
    tasks = {(t.domain, t.rel): t for t in syn.frame_tasks(12, 5)}
    (tmp_path / "segmentation_results" / "CAMERA25").mkdir(parents=True)
    for rel in ("val/00000/0003", "train/00000/0005"):
        syn.write_frame(tmp_path, tasks[("camera", rel)], models, seed=0)
        for suffix in ("_color.png", "_depth.png", "_mask.png", "_coord.png", "_label.pkl", "_meta.txt"):
            a = _content(tmp_path / "camera" / (rel + suffix))
            b = _content(synthetic_root / "camera" / (rel + suffix))
            assert _same(a, b), (rel, suffix)
    name = "results_val_00000_0003.pkl"
    results = Path("segmentation_results") / "CAMERA25" / name
    assert _same(_content(tmp_path / results), _content(synthetic_root / results))
    a = syn.render_frame(tasks[("camera", "train/00000/0001")], models, seed=1)
    b = syn.render_frame(tasks[("camera", "train/00000/0001")], models, seed=0)
    assert not np.array_equal(a["color"], b["color"])


def test_mug_handle_visibility_from_rendering():
    mug = build_shape(5, np.random.default_rng(3))
    assert mug.handle_part >= 0
    # side views, object y up (camera -y); the handle (+x of the mug) points at / away from the camera
    towards = np.array([[0, 0, -1], [0, -1, 0], [-1, 0, 0]], float).T
    away = np.array([[0, 0, 1], [0, -1, 0], [1, 0, 0]], float).T
    pixels = {}
    for name, R in (("towards", towards), ("away", away)):
        assert np.isclose(np.linalg.det(R), 1)
        r = scenes.render(
            [(mug, 0.15, R, np.array([0.0, 0.0, 0.6]))], CAMERA_INTRINSICS, np.eye(3), np.array([0.0, 5.0, 0.0])
        )
        pixels[name] = int(r.handle.sum())
        assert (r.inst == 0).sum() > 1000
    assert pixels["towards"] >= 10 * synthetic_scenes.HANDLE_MIN_PIXELS
    assert pixels["away"] == 0


def test_refuses_foreign_folder_and_skips_own(synthetic_root: Path, tmp_path: Path):
    foreign = tmp_path / "user_data"
    foreign.mkdir()
    (foreign / "precious.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="user_data"):
        syn.generate(foreign, n_train=1, n_test=1, progress=False)
    assert (foreign / "precious.txt").read_text() == "keep me" and len(list(foreign.iterdir())) == 1
    assert syn.main([str(foreign), "--n-train", "1", "--n-test", "1", "--no-progress"]) == 2
    # same arguments on a finished tree: nothing is rewritten
    probe = synthetic_root / "camera" / "train" / "00000" / "0000_color.png"
    before = probe.stat().st_mtime_ns
    assert (
        syn.generate(synthetic_root, n_train=8, n_test=4, seed=0, n_models_train=2, n_models_test=2, progress=False)
        == synthetic_root
    )
    assert probe.stat().st_mtime_ns == before


def test_regenerates_own_folder_with_new_arguments(tmp_path: Path):
    root = tmp_path / "data"
    syn.generate(root, n_train=1, n_test=1, seed=1, n_models_train=1, n_models_test=1, workers=1, progress=False)
    (root / "camera" / "train" / "00000" / "0000_color.png").unlink()  # damage it
    (root / "notes.txt").write_text("user file beside the generated tree")
    syn.generate(root, n_train=2, n_test=1, seed=1, n_models_train=1, n_models_test=1, workers=1, progress=False)
    assert (root / "camera" / "train" / "00000" / "0001_color.png").is_file()
    assert (root / "camera" / "train" / "00000" / "0000_color.png").is_file()
    assert (root / "notes.txt").is_file()
    assert json.loads((root / scenes.MARKER).read_text())["args"]["n_train"] == 2
    with pytest.raises(ValueError):
        syn.generate(tmp_path / "x", n_train=0, n_test=1)


def test_the_main_jobs_validation_shares_no_frame_and_no_instance_with_its_test(synthetic_root: Path) -> None:
    """``data=synthetic`` (the main job) validates on the tree's CAMERA25 split: no frame, no instance name and
    no model shape of its test frames (REAL275) are among them, so best.ckpt is chosen on frames of its own."""
    from hydra.utils import instantiate

    from agpose.config import compose
    from agpose.data.nocs import frame_of

    cfg = compose("train", [f"data.root={synthetic_root}"])
    data = instantiate(cfg.data)
    assert (data.validation_split, data.test_split_name, data.validation_overlaps_test) == (
        "CAMERA25",
        "REAL275",
        False,
    )
    data.setup("fit"), data.setup("test")

    def frames_and_models(ds) -> tuple[set[str], set[str]]:
        frames = {frame_of(pickle.loads(p.read_bytes())["image_path"]) for p in ds.results}
        labels = [pickle.loads((synthetic_root / f"{f}_label.pkl").read_bytes()) for f in frames]
        return frames, {m for label in labels for m in label["model_list"]}

    val_frames, val_models = frames_and_models(data.val_set)
    test_frames, test_models = frames_and_models(data.test_set)
    assert val_frames and test_frames and val_models and test_models
    assert not val_frames & test_frames and not val_models & test_models
    camera_val = pickle.loads((synthetic_root / "obj_models" / "camera_val.pkl").read_bytes())
    real_test = pickle.loads((synthetic_root / "obj_models" / "real_test.pkl").read_bytes())
    assert val_models <= set(camera_val) and test_models <= set(real_test)
    for a in (camera_val[m] for m in val_models):  # no validation shape is a test shape under another name
        assert all(a.shape != b.shape or not np.allclose(a, b, atol=1e-3) for b in (real_test[m] for m in test_models))
