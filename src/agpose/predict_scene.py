"""Predictions over a folder of frames, to read and to look at: ``python -m agpose.predict CKPT --scene DIR``.

``DIR`` is a scene folder of the BOP layout (``rgb/``, ``depth/``, ``mask_visib/``, ``scene_camera.json``,
``scene_gt.json``; :mod:`agpose.data.bop`), its dataset's ``categories.yaml`` two levels up (or
``--categories FILE``). Each annotated instance's visible mask is a detection of its object's category; each
image's instances are posed by :class:`agpose.predict.Predictor`, with a progress bar and the time per image in
the log. Written:

* ``--out FILE`` (else printed): JSON with ``units``, ``checkpoint``, ``weights`` and per image its
  ``image`` path, ``intrinsics``, ``seconds`` and ``instances``: ``gt_index``, ``obj_id``, ``category``,
  ``class_id``, ``score``, ``status``, the pose (``rotation``, ``translation`` m, ``size`` m) and the keypoints,
  ``keypoints`` (k, 3) in the camera frame (m) and ``keypoints_nocs`` (k, 3), their NOCS coordinates;
* ``--viz DIR``: one PNG per image, ``<scene>_<image id>.png``, the predicted boxes with their axes (red box,
  axes x red, y green, z blue) and the keypoints (dots), drawn by :mod:`agpose.viz`;
* ``--bop-results FILE.csv``: the poses in the BOP results convention (``scene_id,im_id,obj_id,score,R,t,time``,
  R row-wise, t in mm, the model pose: ``t_m2c = 1000 t - R c`` with ``c`` the model's box centre in mm), which
  the BOP toolkit's ``inout.load_bop_results`` reads.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agpose.data import bop
from agpose.data.reader import load_color
from agpose.geometry import CATEGORIES

__all__ = ["predict_scene", "draw_prediction", "bop_result_rows"]

log = logging.getLogger(__name__)


def draw_prediction(color: np.ndarray, poses: Sequence[dict[str, Any] | None], classes: Sequence[int], intrinsics):
    """``color`` (H, W, 3) uint8 with each pose's box and axes and its keypoints drawn."""
    from agpose import viz

    pred = [(p["rotation"], p["translation"], p["size"], int(c)) for p, c in zip(poses, classes) if p is not None]
    image = viz.draw_frame_poses(color, [], pred, intrinsics) if pred else np.array(color)
    for p in poses:
        if p is not None and "keypoints" in p:
            image = viz.draw_keypoints(image, viz.project_points(p["keypoints"], intrinsics), radius=2)
    return image


def bop_result_rows(
    scene_id: int, im_id: int, records: list[dict[str, Any]], models: dict[int, bop.Model], seconds: float
) -> list[str]:
    """The BOP19 CSV lines of one image's posed instances (module doc)."""
    rows = []
    for r in records:
        if r["rotation"] is None:
            continue
        rot = np.asarray(r["rotation"], np.float64)
        t_mm = 1000.0 * np.asarray(r["translation"], np.float64) - rot @ models[r["obj_id"]].centre
        rows.append(
            f"{scene_id},{im_id},{r['obj_id']},{r['score']:.6f},{' '.join(f'{v:.8f}' for v in rot.reshape(-1))},"
            f"{' '.join(f'{v:.6f}' for v in t_mm)},{seconds:.6f}"
        )
    return rows


def _image_records(scene: bop.Scene, im: int, cats: bop.Categories, poses: list, predictor: Any) -> list[dict]:
    records = []
    for g, (gt, p) in enumerate(zip(scene.gt[im], poses)):
        cls = cats.of_object[int(gt["obj_id"])]
        status = "ok" if p is not None else f"no valid depth: {predictor.min_pixels} or fewer valid depth pixels"
        keys = ("rotation", "translation", "size", "keypoints", "keypoints_nocs")
        records.append(
            {
                "gt_index": g, "obj_id": int(gt["obj_id"]), "category": CATEGORIES[cls], "class_id": cls + 1,
                "score": 1.0, "status": status, **{k: (p[k].tolist() if p and k in p else None) for k in keys},
            }
        )  # fmt: skip
    return records


def predict_scene(
    predictor: Any, scene_dir: Path, categories: Path | None = None, viz_dir: Path | None = None, progress: bool = True
) -> tuple[list[dict[str, Any]], list[str]]:
    """Every image of a BOP scene folder: its JSON entries (module doc) and its BOP result rows; ``viz_dir``:
    a picture per image. Raises :class:`~agpose.data.reader.DataError` naming a missing or bad file."""
    from tqdm import tqdm

    cat_file = categories or scene_dir.parent.parent / bop.CATEGORIES_FILE
    cats = bop.read_categories(cat_file.parent, "nocs", cat_file.name)
    scene = bop.Scene.read(scene_dir)
    models: dict[int, bop.Model] = {}
    frames, rows, started = [], [], time.perf_counter()
    for im in tqdm(sorted(scene.gt), desc=f"predict {scene_dir.name}", unit="image", disable=not progress):
        color_path = scene.path / "rgb" / f"{im:06d}.png"
        color, depth = load_color(color_path, size=scene.image_size(im), fix=bop.FIX), scene.depth_mm(im)
        masks = np.stack([scene.mask(im, g) for g in range(len(scene.gt[im]))]) if scene.gt[im] else None
        classes = [cats.of_object[int(gt["obj_id"])] for gt in scene.gt[im]]
        t0 = time.perf_counter()
        poses = predictor(color, depth, scene.intrinsics(im), masks, classes) if masks is not None else []
        seconds = time.perf_counter() - t0
        records = _image_records(scene, im, cats, poses, predictor)
        frames.append({"image": str(color_path), "intrinsics": list(scene.intrinsics(im)), "seconds": round(seconds, 4),
                       "instances": records})  # fmt: skip
        model_dir = scene_dir.parent.parent / "models"
        for r in records:
            if r["obj_id"] not in models and (model_dir / f"obj_{r['obj_id']:06d}.ply").is_file():
                models[r["obj_id"]] = bop.read_model(model_dir / f"obj_{r['obj_id']:06d}.ply", r["obj_id"])
        rows += bop_result_rows(int(scene_dir.name), im, [r for r in records if r["obj_id"] in models], models, seconds)
        if viz_dir is not None:
            from agpose.viz import save_image

            save_image(
                draw_prediction(color, poses, classes, scene.intrinsics(im)), viz_dir / f"{scene_dir.name}_{im:06d}.png"
            )
    total = time.perf_counter() - started
    log.info("predicted %d images of %s in %.1f s (%.0f ms an image)", len(frames), scene_dir, total,
             1000 * total / max(1, len(frames)))  # fmt: skip
    return frames, rows


def write_outputs(payload: dict[str, Any], rows: list[str], out: Path | None, bop_results: Path | None) -> None:
    """The JSON (``out``, else stdout) and the BOP results CSV; neither is written over an existing file."""
    text = json.dumps(payload, indent=2)
    if out is None:
        print(text)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        print(f"wrote {out}: {len(payload['frames'])} images", file=sys.stderr)
    if bop_results is not None:
        bop_results.parent.mkdir(parents=True, exist_ok=True)
        bop_results.write_text("scene_id,im_id,obj_id,score,R,t,time\n" + "".join(f"{r}\n" for r in rows))
        print(f"wrote {bop_results}: {len(rows)} poses", file=sys.stderr)
