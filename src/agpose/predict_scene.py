"""Predictions over a folder of frames, to read and to look at: ``python -m agpose.predict CKPT --scene DIR`` or
``--frames DIR``.

``--scene DIR`` is a scene folder of the BOP layout (``rgb/``, ``depth/``, ``mask_visib/``, ``scene_camera.json``,
``scene_gt.json``; :mod:`agpose.data.bop`), its dataset's ``categories.yaml`` two levels up (or
``--categories FILE``). Each annotated instance's visible mask is a detection of its object's category; each
image's instances are posed by :class:`agpose.predict.Predictor`, with a progress bar and the time per image in
the log. ``--frames DIR`` is a folder of loose frames in the NOCS file convention (a REAL275 or CAMERA25 scene
folder, or your own): per frame ``<name>_color.png``, ``<name>_depth.png`` (mm, 16-bit or NOCS 3-channel),
``<name>_mask.png`` (8-bit instance ids, background 255) and ``<name>_meta.txt`` (a line per instance: its mask
value, its class as a 1-based id of the checkpoint's category set or a name, anything after), the intrinsics from
``<name>_intrinsics.txt``, else ``DIR/intrinsics.txt`` (``fx fy cx cy`` or the 3x3 matrix), else ``--intrinsics``;
a frame that lacks a file or has a bad one is skipped, named in the log and in the JSON's ``skipped``. The
categories are the checkpoint's (``data.category_set`` of its run). Written:

* ``--out FILE`` (else printed): JSON with ``units``, ``checkpoint``, ``weights``, ``category_set`` and per image
  its ``image`` path, ``intrinsics``, ``seconds`` and ``instances``: ``gt_index`` and ``obj_id`` (``--frames``:
  ``instance``, the mask value), ``category``, ``class_id``, ``score``, ``status``, the pose (``rotation``,
  ``translation`` m, ``size`` m) and the keypoints, ``keypoints`` (k, 3) in the camera frame (m) and
  ``keypoints_nocs`` (k, 3), their NOCS coordinates; ``--frames`` adds ``skipped`` (each frame left out, why);
* ``--viz DIR``: one PNG per image, ``<scene>_<image id>.png`` (``--frames``: ``<name>.png``), the predicted
  boxes with their axes (red box, axes x red, y green, z blue) and the keypoints (dots), drawn by :mod:`agpose.viz`;
* ``--bop-results FILE.csv`` (``--scene`` only): the poses in the BOP results convention
  (``scene_id,im_id,obj_id,score,R,t,time``, R row-wise, t in mm, the model pose: ``t_m2c = 1000 t - R c`` with
  ``c`` the model's box centre in mm), which the BOP toolkit's ``inout.load_bop_results`` reads.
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
from agpose.data.reader import BadFrameError, DataError, load_color, load_depth, load_mask
from agpose.geometry import CATEGORY_SETS

__all__ = ["predict_scene", "predict_frames", "draw_prediction", "bop_result_rows", "frame_classes"]

log = logging.getLogger(__name__)

#: the pose keys of a JSON record
POSE_KEYS = ("rotation", "translation", "size", "keypoints", "keypoints_nocs")
#: the file names of one loose frame (``--frames``), by what they hold
FRAME_SUFFIXES = {"color": "_color.png", "depth": "_depth.png", "mask": "_mask.png", "meta": "_meta.txt"}


def draw_prediction(
    color: np.ndarray,
    poses: Sequence[dict[str, Any] | None],
    classes: Sequence[int],
    intrinsics: Sequence[float],
    category_set: str = "nocs",
) -> np.ndarray:
    """``color`` (H, W, 3) uint8 with each pose's box and axes and its keypoints drawn."""
    from agpose import viz

    pred = [(p["rotation"], p["translation"], p["size"], int(c)) for p, c in zip(poses, classes) if p is not None]
    image = viz.draw_frame_poses(color, [], pred, intrinsics, category_set=category_set) if pred else np.array(color)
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


def _record(cls: int, pose: dict[str, Any] | None, predictor: Any, **ids: Any) -> dict[str, Any]:
    """One instance's JSON record: ``ids`` first, its category and class id, the pose or the reason for none."""
    status = "ok" if pose is not None else f"no valid depth: {predictor.min_pixels} or fewer valid depth pixels"
    names = CATEGORY_SETS[predictor.category_set].categories
    return {
        **ids, "category": names[cls], "class_id": cls + 1, "score": 1.0, "status": status,
        **{k: (pose[k].tolist() if pose and k in pose else None) for k in POSE_KEYS},
    }  # fmt: skip


def _pose_image(
    predictor: Any, color: np.ndarray, depth: np.ndarray, intrinsics: Sequence[float], masks: list, classes: list
) -> tuple[list[dict[str, Any] | None], float]:
    """The predictor's poses of one image's ``masks`` (each (H, W) bool) and the seconds it took."""
    t0 = time.perf_counter()
    poses = predictor(color, depth, intrinsics, np.stack(masks), classes) if masks else []
    return poses, time.perf_counter() - t0


def _save_picture(viz_dir: Path | None, name: str, color: np.ndarray, poses: list, classes: list, intr, predictor):
    if viz_dir is not None:
        from agpose.viz import save_image

        save_image(draw_prediction(color, poses, classes, intr, predictor.category_set), viz_dir / f"{name}.png")


def predict_scene(
    predictor: Any, scene_dir: Path, categories: Path | None = None, viz_dir: Path | None = None, progress: bool = True
) -> tuple[list[dict[str, Any]], list[str]]:
    """Every image of a BOP scene folder: its JSON entries (module doc) and its BOP result rows; ``viz_dir``:
    a picture per image. Raises :class:`~agpose.data.reader.DataError` naming a missing or bad file."""
    from tqdm import tqdm

    cat_file = categories or scene_dir.parent.parent / bop.CATEGORIES_FILE
    cats = bop.read_categories(cat_file.parent, predictor.category_set, cat_file.name)
    scene = bop.Scene.read(scene_dir)
    model_dir = scene_dir.parent.parent / "models"
    models: dict[int, bop.Model] = {}
    frames, rows, started = [], [], time.perf_counter()
    for im in tqdm(sorted(scene.gt), desc=f"predict {scene_dir.name}", unit="image", disable=not progress):
        color_path = scene.path / "rgb" / f"{im:06d}.png"
        color, depth = load_color(color_path, size=scene.image_size(im), fix=bop.FIX), scene.depth_mm(im)
        classes = [cats.of_object[int(gt["obj_id"])] for gt in scene.gt[im]]
        masks = [scene.mask(im, g) for g in range(len(classes))]
        poses, seconds = _pose_image(predictor, color, depth, scene.intrinsics(im), masks, classes)
        records = [_record(c, p, predictor, gt_index=g, obj_id=int(gt["obj_id"]))
                   for g, (gt, c, p) in enumerate(zip(scene.gt[im], classes, poses))]  # fmt: skip
        frames.append({"image": str(color_path), "intrinsics": list(scene.intrinsics(im)), "seconds": round(seconds, 4),
                       "instances": records})  # fmt: skip
        for r in records:
            if r["obj_id"] not in models and (model_dir / f"obj_{r['obj_id']:06d}.ply").is_file():
                models[r["obj_id"]] = bop.read_model(model_dir / f"obj_{r['obj_id']:06d}.ply", r["obj_id"])
        rows += bop_result_rows(int(scene_dir.name), im, [r for r in records if r["obj_id"] in models], models, seconds)
        _save_picture(viz_dir, f"{scene_dir.name}_{im:06d}", color, poses, classes, scene.intrinsics(im), predictor)
    _log_time(len(frames), scene_dir, time.perf_counter() - started)
    return frames, rows


def _log_time(n: int, folder: Path, total: float) -> None:
    log.info("predicted %d images of %s in %.1f s (%.0f ms an image)", n, folder, total, 1000 * total / max(1, n))


def read_intrinsics(path: Path) -> tuple[float, float, float, float]:
    """``fx fy cx cy`` of an intrinsics file: those four numbers, or the 3x3 camera matrix; DataError otherwise."""
    try:
        values = np.asarray(path.read_text().split(), dtype=np.float64)
    except (OSError, ValueError) as err:
        raise DataError(f"unreadable intrinsics file {path} ({err}): write `fx fy cx cy` or the 3x3 matrix") from None
    if values.size == 9:
        values = values.reshape(3, 3)[[0, 1, 0, 1], [0, 1, 2, 2]]
    if values.size != 4 or not np.isfinite(values).all() or (values[:2] <= 0).any():
        raise DataError(f"{path}: expected `fx fy cx cy` (fx, fy > 0) or the 3x3 camera matrix, got {values.tolist()}")
    fx, fy, cx, cy = (float(v) for v in values)
    return fx, fy, cx, cy


def frame_classes(meta: Path, category_set: str) -> dict[int, int]:
    """Mask value -> 0-based class of a ``_meta.txt`` (``value class ...`` per line; the class a 1-based id of
    ``category_set`` or a name); a class 0 (NOCS: not an object of a category) is left out. DataError naming the
    line otherwise."""
    names = CATEGORY_SETS[category_set].categories
    out = {}
    for n, line in enumerate(meta.read_text().splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        cls = parts[1].lower() if len(parts) > 1 else ""
        if not parts[0].isdigit() or not (cls in names or (cls.isdigit() and int(cls) <= len(names))):
            raise DataError(
                f"{meta}:{n}: {line!r} is not `mask_value class ...` with a class of {category_set} (1-based id "
                f"or name: {', '.join(f'{i} {c}' for i, c in enumerate(names, start=1))})"
            )
        if cls != "0":
            out[int(parts[0])] = names.index(cls) if cls in names else int(cls) - 1
    return out


def _read_frame(prefix: Path, default_intrinsics: Sequence[float], category_set: str) -> tuple:
    """``(color, depth, masks, classes, intrinsics, mask values)`` of one loose frame; BadFrameError or DataError
    naming the file."""
    files = {k: prefix.parent / f"{prefix.name}{v}" for k, v in FRAME_SUFFIXES.items()}
    color = load_color(files["color"], size=None)
    size = color.shape[1::-1]
    depth, mask = load_depth(files["depth"], size=size), load_mask(files["mask"], size=size)
    if not files["meta"].is_file():
        raise BadFrameError(files["meta"], "missing instance list", "write `mask_value class` per instance")
    classes = frame_classes(files["meta"], category_set)
    own, shared = prefix.parent / f"{prefix.name}_intrinsics.txt", prefix.parent / "intrinsics.txt"
    intr = (
        read_intrinsics(own) if own.is_file() else read_intrinsics(shared) if shared.is_file() else default_intrinsics
    )
    values = sorted(classes)  # an instance the mask does not show is posed as None (no valid depth)
    return color, depth, [mask == v for v in values], [classes[v] for v in values], tuple(intr), values


def predict_frames(
    predictor: Any,
    folder: Path,
    intrinsics: Sequence[float],
    viz_dir: Path | None = None,
    progress: bool = True,
) -> tuple[list[dict[str, Any]], list[dict[str, str]]]:
    """Every loose frame of ``folder`` (module doc): the JSON entries and the skipped frames with their reasons;
    ``viz_dir``: a picture per frame. DataError when the folder holds no ``*_color.png``."""
    from tqdm import tqdm

    prefixes = sorted(p.parent / p.name[: -len(FRAME_SUFFIXES["color"])] for p in folder.glob("*_color.png"))
    if not prefixes:
        raise DataError(f"no frame in {folder}: expected <name>_color.png, _depth.png, _mask.png and _meta.txt files")
    frames, skipped, started = [], [], time.perf_counter()
    for prefix in tqdm(prefixes, desc=f"predict {folder.name}", unit="frame", disable=not progress):
        try:
            color, depth, masks, classes, intr, values = _read_frame(prefix, intrinsics, predictor.category_set)
        except (BadFrameError, DataError) as err:
            reason = f"{err.reason}: {err.path}" if isinstance(err, BadFrameError) else str(err)
            log.warning("skipped frame %s: %s", prefix.name, reason)
            skipped.append({"frame": str(prefix), "reason": reason})
            continue
        poses, seconds = _pose_image(predictor, color, depth, intr, masks, classes)
        records = [_record(c, p, predictor, instance=v) for v, c, p in zip(values, classes, poses)]
        frames.append({"image": str(prefix) + FRAME_SUFFIXES["color"], "intrinsics": list(intr),
                       "seconds": round(seconds, 4), "instances": records})  # fmt: skip
        _save_picture(viz_dir, prefix.name, color, poses, classes, intr, predictor)
    _log_time(len(frames), folder, time.perf_counter() - started)
    if skipped:
        log.warning("%d of %d frames of %s skipped (named above)", len(skipped), len(prefixes), folder)
    return frames, skipped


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
