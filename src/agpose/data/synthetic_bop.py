"""The synthetic REAL-like scenes in the BOP layout: ``python -m agpose.data.synthetic DIR --layout bop``.

The frames are those of the ``nocs`` layout's REAL-like domain with the same arguments (same seeds,
:func:`agpose.data.synthetic_scenes.render_frame`), so a tree of each layout holds the same images and the two
readers can be held against each other; the CAMERA-like frames are left out (their objects take a new scale in
every frame, which a BOP model, fixed in millimetres, cannot). What the BOP toolkit's format says
(``docs/bop_datasets_format.md``)::

    models/obj_OOOOOO.ply            ASCII PLY, millimetres: the NOCS mesh (agpose.data.shapes) times the
                                     instance's metric scale, so its box is centred and its diagonal the scale
    models/models_info.json          per object: diameter (of the box: a bound), min_x/y/z, size_x/y/z and, for
                                     bottle, bowl and can, symmetries_continuous (the y axis)
    categories.yaml                  objects: {obj_id: category} (the NOCS categories)
    train/SSSSSS/, test/SSSSSS/      REAL train scenes 1-7, REAL test scenes 1-6 (scene ids as the nocs layout's)
        rgb/IIIIII.png, depth/IIIIII.png (uint16, depth_scale 0.1: the nocs layout's millimetres times 10)
        mask/IIIIII_GGGGGG.png, mask_visib/IIIIII_GGGGGG.png   full and visible silhouettes (0 / 255)
        scene_camera.json, scene_gt.json (cam_t_m2c in mm), scene_gt_info.json (bbox_obj, bbox_visib,
        px_count_all, px_count_valid, px_count_visib, visib_fract)
    .agpose_synthetic.json           the marker, arguments with "layout": "bop"

Object ids: the REAL training models, then the REAL test models, from 1, in the order of ``obj_models``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agpose import __version__
from agpose.data.scenes import GENERATOR_VERSION, MARKER, ModelInstance, check_output_root, pixel_rays
from agpose.data.synthetic_scenes import SPLITS, FrameTask, build_models, frame_tasks, render_frame, save_png
from agpose.geometry import CATEGORIES, SYMMETRIC_IDS

__all__ = ["DEPTH_SCALE", "LAYOUT", "SPLIT_FOLDERS", "generate", "object_ids"]

LAYOUT = "bop"
#: ``scene_camera.json``'s ``depth_scale``: a depth image times this is millimetres
DEPTH_SCALE = 0.1
#: the nocs layout's REAL splits -> the BOP split folders
SPLIT_FOLDERS = {"train": "train", "test": "test"}
MODEL_KEYS = ("real_train", "real_test")


def object_ids(models: dict[str, list[ModelInstance]]) -> dict[str, int]:
    """Model name -> BOP object id (module doc)."""
    names = [m.name for key in MODEL_KEYS for m in models[key]]
    return {name: i for i, name in enumerate(names, start=1)}


def _write_ply(path: Path, verts: np.ndarray, faces: np.ndarray) -> None:
    header = (
        f"ply\nformat ascii 1.0\nelement vertex {len(verts)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    body = [f"{x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in verts.tolist()]
    body += [f"3 {a} {b} {c}\n" for a, b, c in faces.tolist()]
    path.write_text(header + "".join(body))


def write_models(root: Path, models: dict[str, list[ModelInstance]], ids: dict[str, int]) -> None:
    """``models/`` (meshes and ``models_info.json``) and ``categories.yaml``."""
    folder = root / "models"
    folder.mkdir(parents=True, exist_ok=True)
    info: dict[str, dict[str, Any]] = {}
    categories = {}
    for inst in (m for key in MODEL_KEYS for m in models[key]):
        verts, faces = inst.shape.mesh()
        verts_mm = verts * inst.scale * 1000.0
        obj = ids[inst.name]
        _write_ply(folder / f"obj_{obj:06d}.ply", verts_mm, faces)
        lo, hi = verts_mm.min(0), verts_mm.max(0)
        info[str(obj)] = {
            "diameter": float(np.linalg.norm(hi - lo)),
            **{f"min_{a}": float(v) for a, v in zip("xyz", lo)},
            **{f"size_{a}": float(v) for a, v in zip("xyz", hi - lo)},
        }
        if inst.category in SYMMETRIC_IDS:  # the lathe shapes: continuous about the model's y axis
            info[str(obj)]["symmetries_continuous"] = [{"axis": [0, 1, 0], "offset": ((lo + hi) / 2).tolist()}]
        categories[obj] = CATEGORIES[inst.category]
    (folder / "models_info.json").write_text(json.dumps(info, indent=2))
    doc = {"category_set": "nocs", "objects": categories}
    (root / "categories.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))


def _xywh(mask: np.ndarray) -> list[int]:
    """BOP's box of a mask: ``(x, y, w, h)`` with ``w = x_max - x_min`` (``misc.calc_2d_bbox``); -1s if empty."""
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]


def _silhouette(inst: ModelInstance, rot: np.ndarray, t: np.ndarray, scale: float, intr: Any, shape: tuple) -> Any:
    """The full silhouette of one object alone (ray-cast in its NOCS frame)."""
    rays = pixel_rays(intr, shape).reshape(-1, 3)
    origin = rot.T @ (-np.asarray(t, np.float64)) / scale
    hit, _, _ = inst.shape.raycast(origin, (rays @ rot) / scale)
    return np.isfinite(hit).reshape(shape)


def write_image(root: Path, task: FrameTask, models: dict[str, list[ModelInstance]], seed: int, ids: dict[str, int]):
    """Render one REAL-like frame and write its images; returns ``(folder, im_id, camera, gt, info)``."""
    fr = render_frame(task, models, seed)
    fx, fy, cx, cy = intr = SPLITS[(task.domain, task.split)][3]
    scene = root / SPLIT_FOLDERS[task.split] / f"{task.scene:06d}"
    im_id = int(task.rel.rsplit("/", 1)[1])
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (scene / sub).mkdir(parents=True, exist_ok=True)
    save_png(scene / "rgb" / f"{im_id:06d}.png", fr["color"])
    depth = fr["depth"].astype(np.int64) * round(1 / DEPTH_SCALE)
    assert depth.max() < 2**16, "the synthetic depth leaves uint16 at depth_scale 0.1"
    save_png(scene / "depth" / f"{im_id:06d}.png", depth.astype(np.uint16))
    by_name = {m.name: m for key in MODEL_KEYS for m in models[key]}
    gt, info = [], []
    for g, name in enumerate(fr["model_list"]):
        rot, t, s = fr["rotations"][g].astype(np.float64), fr["translations"][g].astype(np.float64), fr["scales"][g]
        visible = fr["mask"] == g + 1
        full = _silhouette(by_name[name], rot, t, float(s), intr, visible.shape) | visible
        save_png(scene / "mask" / f"{im_id:06d}_{g:06d}.png", (full * 255).astype(np.uint8))
        save_png(scene / "mask_visib" / f"{im_id:06d}_{g:06d}.png", (visible * 255).astype(np.uint8))
        gt.append({"cam_R_m2c": rot.reshape(-1).tolist(), "cam_t_m2c": (t * 1000.0).tolist(), "obj_id": ids[name]})
        n_all, n_visib = int(full.sum()), int(visible.sum())
        info.append(
            {
                "bbox_obj": _xywh(full), "bbox_visib": _xywh(visible), "px_count_all": n_all,
                "px_count_valid": int((full & (fr["depth"] > 0)).sum()), "px_count_visib": n_visib,
                "visib_fract": n_visib / n_all if n_all else 0.0,
            }
        )  # fmt: skip
    camera = {"cam_K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0], "depth_scale": DEPTH_SCALE}
    return str(scene.relative_to(root)), im_id, camera, gt, info


_WORKER: dict[str, Any] = {}


def _init_worker(root: str, models: Any, seed: int, ids: dict[str, int]) -> None:
    _WORKER.update(root=Path(root), models=models, seed=seed, ids=ids)


def _work(task: FrameTask):
    return write_image(_WORKER["root"], task, _WORKER["models"], _WORKER["seed"], _WORKER["ids"])


def _write_scene_files(root: Path, records: list[tuple]) -> None:
    """Each scene's three JSON files, images in id order."""
    scenes: dict[str, dict[str, dict[str, Any]]] = {}
    for folder, im_id, camera, gt, info in records:
        s = scenes.setdefault(folder, {"scene_camera": {}, "scene_gt": {}, "scene_gt_info": {}})
        s["scene_camera"][im_id], s["scene_gt"][im_id], s["scene_gt_info"][im_id] = camera, gt, info
    for folder, files in scenes.items():
        for name, by_image in files.items():
            ordered = {str(k): by_image[k] for k in sorted(by_image)}
            (root / folder / f"{name}.json").write_text(json.dumps(ordered, indent=2))


def generate(
    root: str | os.PathLike,
    n_train: int,
    n_test: int,
    seed: int = 0,
    *,
    n_models_train: int,
    n_models_test: int,
    workers: int | None = None,
    progress: bool = True,
    overwrite: bool = False,
) -> Path:
    """Write the BOP tree of the REAL-like frames of ``agpose.data.synthetic.generate(root, n_train, n_test,
    seed, ...)`` under ``root`` (see the module docstring) and return its path."""
    from tqdm import tqdm

    root = Path(root)
    args = {"n_train": n_train, "n_test": n_test, "seed": seed, "n_models_train": n_models_train,
            "n_models_test": n_models_test, "layout": LAYOUT}  # fmt: skip
    if not check_output_root(root, args, overwrite):
        return root
    root.mkdir(parents=True, exist_ok=True)
    marker: dict[str, Any] = {"generator": "agpose.data.synthetic", "generator_version": GENERATOR_VERSION,
                              "agpose_version": __version__, "args": args, "complete": False}  # fmt: skip
    (root / MARKER).write_text(json.dumps(marker, indent=2))
    t0 = time.time()
    tasks = [t for t in frame_tasks(n_train, n_test) if t.domain == "real"]
    workers = min(2, os.cpu_count() or 1) if workers is None else max(1, int(workers))
    models = build_models(seed, n_models_train, n_models_test)
    ids = object_ids(models)
    write_models(root, models, ids)
    bar = tqdm(total=len(tasks), desc="synthetic BOP images", unit="image", disable=not progress)
    records = []
    if workers == 1:
        for task in tasks:
            records.append(write_image(root, task, models, seed, ids))
            bar.update()
    else:
        import multiprocessing as mp

        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        with ctx.Pool(workers, initializer=_init_worker, initargs=(str(root), models, seed, ids)) as pool:
            for record in pool.imap_unordered(_work, tasks, chunksize=2):
                records.append(record)
                bar.update()
    bar.close()
    _write_scene_files(root, records)
    marker.update(complete=True, seconds=round(time.time() - t0, 2), frames=len(tasks))
    (root / MARKER).write_text(json.dumps(marker, indent=2))
    return root
