"""Synthetic CAMERA25 / REAL275 look-alike: procedural objects, exact ray-cast rendering, NOCS layout.

(``--layout housecat6d`` / ``generate(..., layout="housecat6d")`` writes a HouseCat6D look-alike in that
dataset's layout instead, with the same renderer: :mod:`agpose.data.synthetic_housecat6d`. What follows is the
NOCS layout, the default, whose output does not depend on that option's existence.)

``generate(root, n_train, n_test, seed)`` (or ``python -m agpose.data.synthetic ROOT --n-train N
--n-test M --seed S``) writes, under ``root``, the tree the NOCS readers expect
(``docs: nocs-data-format.md`` sections 1-5)::

    camera/{train,val}/NNNNN/FFFF_{color,depth,mask,coord}.png, FFFF_meta.txt, FFFF_label.pkl
    camera/{train,val}_list_all.txt, camera/{train,val}_list.txt
    camera_full_depths/{train,val}/NNNNN/FFFF_composed.png
    real/train/scene_1..7/FFFF_*, real/test/scene_1..6/FFFF_*
    real/{train,test}_list_all.txt, real/{train,test}_list.txt
    obj_models/{camera_train,camera_val,real_train,real_test}.pkl      (name -> float64 (1024, 3))
    segmentation_results/CAMERA25/results_val_NNNNN_FFFF.pkl
    segmentation_results/REAL275/results_test_scene_K_FFFF.pkl
    .agpose_synthetic.json                                              (marker: arguments, version)

Sizes: ``n_train`` frames in each training split (``camera/train`` and ``real/train``) and ``n_test``
frames in each test split (``camera/val`` and ``real/test``); the defaults give 300 training and 100
test frames in all. Object models: ``n_models_train`` / ``n_models_test`` procedural instances per
category and domain; test splits only use their held-out instances (unseen shapes).

Scenes: 1-5 objects standing on a support plane (random yaw, tilt <= 5 degrees), seen from a random
viewpoint (elevation 15-65 degrees) with the CAMERA intrinsics (``camera``) or the REAL intrinsics
(``real``). CAMERA-like frames are independent scenes with a random metric scale per object and,
with probability ``DISTRACTOR_PROB``, a box-like distractor (class 0 in ``_meta.txt``, an id in the
mask after the category objects, coord 0, no label entry). REAL-like frames share one object layout
per scene folder (only the viewpoint changes) and every REAL instance has a fixed metric size. Rendering ray-casts the analytic shapes at every pixel centre, so the coord
map holds the exact surface point (8-bit quantised) and depth is exact before noise:

* REAL ``_depth.png``: objects and support plane, with depth-dependent Gaussian noise (about 1-2 mm
  at 0.6-1 m), missing pixels at depth discontinuities, at grazing angles and at random, 0 beyond 2.6 m.
* CAMERA ``_depth.png``: the objects only, exact (rounded to mm), background 0; ``_composed.png``:
  the same objects over the noisy support plane (like NOCS' synthetic objects on real depth).
* ``_mask.png``: 8-bit instance ids 1..n in ``_meta.txt`` order, background 255. ``_coord.png``:
  R, G, B = 255 (x + 0.5), 255 (y + 0.5), 255 (0.5 - z). ``_color.png``: per-instance part colours,
  Lambertian plus a little specular shading, textured support plane, sensor noise.

Every instance keeps >= 100 pixels with depth, >= 55 % of its unoccluded silhouette, lies fully inside
the image, and has a box of at most 420 x 580 pixels. Mug handle visibility is 1 when at least
``HANDLE_MIN_PIXELS`` handle pixels survive in the rendering. Labels follow the DPDN variant
(section 3); test-split labels add ``poses`` and ``handle_visibility`` (class_ids then an array).
The result pkls carry GT fields and detections made from the GT masks (mask jitter, misses, class
confusions, false positives, scores), sorted by score. Mugs are *not* re-centred on their body axis
(no SPD ``mug_meta`` shift): models, coord maps and labels share one NOCS frame.

The marker's ``complete`` flag turns true only when the whole tree is written (readers may test it).
Re-running: a folder holding the marker written with the same arguments by a completed run is left
as it is (``generate`` returns at once) unless ``overwrite=True``; a folder with the marker of another
or an unfinished run is cleared (only the paths listed above) and regenerated. A non-empty folder
without the marker is never touched: ``FileExistsError`` names it.

Randomness: every frame draws from its own ``numpy.random.Generator`` seeded with
``SeedSequence(seed, spawn_key=(domain, split, 0, index))`` (REAL scene layouts with
``(domain, split, 1, scene)``, models with ``(9, domain, split, category, i)``), so a frame does not
depend on the others, on ``workers`` or on the order they are made in.
"""

from __future__ import annotations

import argparse
import colorsys
import json
import os
import pickle
import re
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image

from agpose import __version__
from agpose.data.constants import (
    CAMERA_INTRINSICS,
    DEPTH_SCALE,
    HOUSECAT6D_MODEL_DIR,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    MASK_BACKGROUND,
    REAL_INTRINSICS,
    SYNSETS,
)
from agpose.data.shapes import Shape, build_shape, make_distractor, rot_y
from agpose.geometry import CATEGORIES, box_corners
from agpose.ops.points import farthest_point_sample

__all__ = [
    "generate",
    "existing_run",
    "build_models",
    "render_frame",
    "write_frame",
    "frame_tasks",
    "MARKER",
    "ModelInstance",
    "main",
]

MARKER = ".agpose_synthetic.json"
GENERATOR_VERSION = 1
#: Top-level paths written by the generator (the only ones cleared on regeneration).
WRITTEN = ("camera", "camera_full_depths", "real", "obj_models", "segmentation_results", MARKER)

N_MODEL_POINTS = 1024
HANDLE_MIN_PIXELS = 10
MIN_VALID_PIXELS = 100
MIN_VISIBLE_FRACTION = 0.55
MAX_BOX_ROWS, MAX_BOX_COLS = 420, 580
MAX_DEPTH = 2.6  # metres; farther support-plane pixels read as missing
#: Probability that a CAMERA-like frame holds a distractor (class 0 in _meta.txt, id in the mask only).
DISTRACTOR_PROB = 0.3
DISTRACTOR_SYNSETS = ("00000000", "02954340", "02992529", "03211117")

#: Metric box diagonal (metres) of the real objects of each category (0-based order).
SCALE_RANGE = {
    "bottle": (0.20, 0.32),
    "bowl": (0.14, 0.24),
    "camera": (0.13, 0.22),
    "can": (0.12, 0.20),
    "laptop": (0.34, 0.50),
    "mug": (0.11, 0.17),
}

DOMAINS = ("camera", "real")
#: (domain, split) -> (domain id, split id) for seeding, model split, intrinsics
_SPLITS = {
    ("camera", "train"): (0, 0, "camera_train", CAMERA_INTRINSICS),
    ("camera", "val"): (0, 1, "camera_val", CAMERA_INTRINSICS),
    ("real", "train"): (1, 0, "real_train", REAL_INTRINSICS),
    ("real", "test"): (1, 1, "real_test", REAL_INTRINSICS),
}
_N_SCENES = {("real", "train"): 7, ("real", "test"): 6}


# ------------------------------------------------------------------------------------------------
# Models
# ------------------------------------------------------------------------------------------------
@dataclass
class ModelInstance:
    name: str  # key in the obj_models pkl and in _meta.txt / model_list
    category: int  # 0-based; -1 for a distractor
    shape: Shape
    points: np.ndarray  # (1024, 3) float64 NOCS surface samples
    scale: float  # fixed metric diagonal (REAL instances); CAMERA frames draw their own
    distractor_synset: str = ""

    @property
    def synset(self) -> str:
        return self.distractor_synset if self.category < 0 else SYNSETS[self.category + 1]


def scene_rng(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=tuple(int(k) for k in key)))


def _model_jobs(n_models_train: int, n_models_test: int) -> list[tuple[str, int, int, int, int]]:
    return [
        (key, dom_id, split_id, cat, i)
        for (_, _), (dom_id, split_id, key, _) in _SPLITS.items()
        for cat in range(len(CATEGORIES))
        for i in range(n_models_train if split_id == 0 else n_models_test)
    ]


def _build_model(seed: int, job: tuple[str, int, int, int, int]) -> ModelInstance:
    _, dom_id, split_id, cat, i = job
    cname = CATEGORIES[cat]
    rng = scene_rng(seed, 9, dom_id, split_id, cat, i)
    shape = build_shape(cat, rng)
    dense = shape.sample_surface(3 * N_MODEL_POINTS, rng)
    # plain FPS in float64 from index 0 (no kernel skip rule): the generator's model points since version 1
    idx = farthest_point_sample(torch.from_numpy(dense)[None], N_MODEL_POINTS, dtype=torch.float64, min_sq_norm=None)
    pts = dense[idx[0].numpy()].astype(np.float64)
    scale = float(rng.uniform(*SCALE_RANGE[cname]))
    if dom_id == 0:  # CAMERA: ShapeNet-like hash
        name = rng.bytes(16).hex()
    else:
        name = f"{cname}_syn_{'train' if split_id == 0 else 'test'}{i:02d}_norm"
    return ModelInstance(name, cat, shape, pts, scale)


def build_models(
    seed: int, n_models_train: int = 5, n_models_test: int = 3, *, pool=None
) -> dict[str, list[ModelInstance]]:
    """Procedural instances per model split (``camera_train``, ``camera_val``, ``real_train``,
    ``real_test``), ``n_models_*`` per category. Deterministic in ``seed`` (each model has its own
    generator); ``pool`` (a ``multiprocessing`` pool) builds them in parallel."""
    jobs = _model_jobs(n_models_train, n_models_test)
    if pool is None:
        insts = [_build_model(seed, job) for job in jobs]
    else:
        insts = pool.starmap(_build_model, [(seed, job) for job in jobs])
    out: dict[str, list[ModelInstance]] = {key: [] for (_, _, key, _) in _SPLITS.values()}
    for job, inst in zip(jobs, insts):
        out[job[0]].append(inst)
    return out


# ------------------------------------------------------------------------------------------------
# Scenes
# ------------------------------------------------------------------------------------------------
@dataclass
class Placed:
    inst: ModelInstance
    scale: float
    rot_w: np.ndarray  # object (NOCS) -> world
    pos_w: np.ndarray  # object origin in world (metres)


def _axis_angle(axis: np.ndarray, ang: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K


def _distractor(rng: np.random.Generator) -> ModelInstance:
    shape = make_distractor(rng)
    return ModelInstance(
        rng.bytes(16).hex(),
        -1,
        shape,
        shape.sample_surface(256, rng),
        float(rng.uniform(0.08, 0.25)),
        str(rng.choice(DISTRACTOR_SYNSETS)),
    )


def sample_layout(rng: np.random.Generator, pool: list[ModelInstance], domain: str) -> list[Placed]:
    """1-5 non-overlapping objects standing on the plane y_world = 0 (world y is up); CAMERA-like
    layouts may end with a distractor (category -1)."""
    n = int(rng.choice([1, 2, 3, 4, 5], p=[0.1, 0.2, 0.25, 0.25, 0.2]))
    chosen = [pool[int(k)] for k in rng.choice(len(pool), size=min(n, len(pool)), replace=False)]
    if domain == "camera" and rng.random() < DISTRACTOR_PROB:
        chosen.append(_distractor(rng))
    placed: list[Placed] = []
    for inst in chosen:
        if inst.category < 0 or domain == "real":
            s = inst.scale
        else:
            s = float(rng.uniform(*SCALE_RANGE[CATEGORIES[inst.category]]))
        yaw = rng.uniform(0, 2 * np.pi)
        tilt_axis = np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), 0.0, np.sin(a)])
        rot = _axis_angle(tilt_axis, np.deg2rad(rng.uniform(0, 5))) @ rot_y(yaw)
        radius = 0.5 * s * float(np.hypot(inst.shape.sizes[0], inst.shape.sizes[2]))
        for attempt in range(200):
            half = 0.12 + 0.004 * attempt + 0.08 * len(placed)
            xz = rng.uniform(-half, half, 2)
            ok = all(
                np.hypot(*(xz - p.pos_w[[0, 2]]))
                > radius + 0.5 * p.scale * float(np.hypot(p.inst.shape.sizes[0], p.inst.shape.sizes[2])) + 0.01
                for p in placed
            )
            if ok:
                break
        else:
            continue
        lift = -float(((inst.points * s) @ rot.T)[:, 1].min())  # lowest surface sample touches the plane
        placed.append(Placed(inst, s, rot, np.array([xz[0], lift, xz[1]])))
    return placed


def sample_camera(rng: np.random.Generator, layout: list[Placed]) -> tuple[np.ndarray, np.ndarray]:
    """World -> camera rotation (rows: x right, y down, z forward) and camera centre."""
    pos = np.stack([p.pos_w for p in layout])
    spread = max(
        float(np.max(np.hypot(pos[:, 0] - pos[:, 0].mean(), pos[:, 2] - pos[:, 2].mean())))
        + max(p.scale for p in layout) * 0.5,
        0.1,
    )
    target = np.array([pos[:, 0].mean(), rng.uniform(0.0, 0.06), pos[:, 2].mean()])
    target[[0, 2]] += rng.normal(0, 0.02, 2)
    elev = np.deg2rad(rng.uniform(15, 65))
    azim = rng.uniform(0, 2 * np.pi)
    dist = rng.uniform(0.3, 0.55) + 1.3 * spread
    centre = target + dist * np.array([np.cos(elev) * np.sin(azim), np.sin(elev), np.cos(elev) * np.cos(azim)])
    f = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross(f, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(f, x)
    roll = np.deg2rad(rng.uniform(-6, 6))
    x, y = np.cos(roll) * x + np.sin(roll) * y, -np.sin(roll) * x + np.cos(roll) * y
    return np.stack([x, y, f]), centre


# ------------------------------------------------------------------------------------------------
# Rendering
# ------------------------------------------------------------------------------------------------
_RAYS: dict[tuple, np.ndarray] = {}


#: (rows, columns) of the NOCS frames, the default image size of the renderer.
NOCS_SHAPE = (IMAGE_HEIGHT, IMAGE_WIDTH)


def pixel_rays(intr: tuple[float, float, float, float], shape: tuple[int, int] = NOCS_SHAPE) -> np.ndarray:
    """(H, W, 3) camera rays through pixel centres (u, v) with z = 1, so ray parameter = depth."""
    key = (tuple(intr), tuple(shape))
    if key not in _RAYS:
        fx, fy, cx, cy = intr
        v, u = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
        _RAYS[key] = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1)
    return _RAYS[key]


def _unit_rays(intr, shape: tuple[int, int] = NOCS_SHAPE) -> np.ndarray:
    key = ("unit", tuple(intr), tuple(shape))
    if key not in _RAYS:
        r = pixel_rays(intr, shape)
        _RAYS[key] = (r / np.linalg.norm(r, axis=-1, keepdims=True)).astype(np.float32)
    return _RAYS[key]


@dataclass
class Render:
    depth: np.ndarray  # (H, W) metres, objects and plane, exact (0 = none)
    obj_depth: np.ndarray  # (H, W) metres, objects only
    inst: np.ndarray  # (H, W) int, 0-based object index, -1 background
    nocs: np.ndarray  # (H, W, 3) exact NOCS surface point of object pixels
    normal: np.ndarray  # (H, W, 3) camera-frame normal of object pixels, facing the camera
    albedo: np.ndarray  # (H, W, 3) object albedo (0 elsewhere)
    handle: np.ndarray  # (H, W) bool, mug-handle pixels
    unoccluded: np.ndarray  # (n,) silhouette pixel count of each object alone
    plane: np.ndarray  # (H, W) bool, support-plane pixels (within MAX_DEPTH)
    plane_xz: tuple  # world x, z of the plane point of every pixel (H, W) each
    up: np.ndarray  # (3,) world up (the plane normal) in the camera frame
    cos_view: np.ndarray  # (H, W) |cos| of the angle between surface normal and viewing ray


def render(
    poses: list[tuple[Shape, float, np.ndarray, np.ndarray]],
    intr,
    plane_rot: np.ndarray,
    plane_centre: np.ndarray,
    image_shape: tuple[int, int] = NOCS_SHAPE,
) -> Render:
    """Ray-cast objects ``(shape, s, R, t)`` (x_cam = s R p + t) and the plane y_world = 0 seen by a
    camera with world->camera rotation ``plane_rot`` and centre ``plane_centre``; images of ``image_shape``
    (rows, columns)."""
    H, W = image_shape
    rays = pixel_rays(intr, image_shape)
    fx, fy, cx, cy = intr
    zbuf = np.full((H, W), np.inf)
    inst = np.full((H, W), -1, np.int64)
    nocs = np.zeros((H, W, 3))
    normal = np.zeros((H, W, 3))
    albedo = np.zeros((H, W, 3))
    handle = np.zeros((H, W), bool)
    unocc = np.zeros(len(poses), np.int64)
    for i, (shape, s, R, t) in enumerate(poses):
        cam = (s * box_corners(shape.sizes)) @ R.T + t
        u = cam[:, 0] / cam[:, 2] * fx + cx
        v = cam[:, 1] / cam[:, 2] * fy + cy
        u0, u1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())) + 1, W)
        v0, v1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())) + 1, H)
        if u1 <= u0 or v1 <= v0:
            continue
        d = rays[v0:v1, u0:u1].reshape(-1, 3)
        d_n = (d @ R) / s
        o_n = -(R.T @ t) / s
        th, nn, part = shape.raycast(o_n, d_n)
        hit = np.isfinite(th)
        unocc[i] = int(hit.sum())
        zb = zbuf[v0:v1, u0:u1].reshape(-1)
        idx = np.nonzero(hit & (th < zb))[0]
        rr, cc = idx // (u1 - u0) + v0, idx % (u1 - u0) + u0
        tw = th[idx]
        zbuf[rr, cc] = tw
        inst[rr, cc] = i
        nocs[rr, cc] = o_n + tw[:, None] * d_n[idx]
        nc = nn[idx] @ R.T
        nc[np.einsum("ij,ij->i", nc, d[idx]) > 0] *= -1
        normal[rr, cc] = nc
        albedo[rr, cc] = shape.part_colors[part[idx]]
        handle[rr, cc] = part[idx] == shape.handle_part
    obj = inst >= 0
    obj_depth = np.where(obj, zbuf, 0.0)
    # support plane y_world = 0; a camera point x maps to world R_wc^T x + C
    up = plane_rot[:, 1]
    denom = rays @ up
    with np.errstate(divide="ignore", invalid="ignore"):
        tp = -plane_centre[1] / denom
    plane = (tp > 0) & (tp < MAX_DEPTH) & ~obj
    tp = np.where(plane, tp, 0.0)
    plane_xz = (plane_centre[0] + tp * (rays @ plane_rot[:, 0]), plane_centre[2] + tp * (rays @ plane_rot[:, 2]))
    depth = np.where(obj, obj_depth, tp)
    ur = _unit_rays(intr, image_shape)
    cos_obj = np.abs(normal[..., 0] * ur[..., 0] + normal[..., 1] * ur[..., 1] + normal[..., 2] * ur[..., 2])
    cos_view = np.where(obj, cos_obj, np.abs(ur @ up.astype(np.float32))).astype(np.float32)
    return Render(depth, obj_depth, inst, nocs, normal, albedo, handle, unocc, plane, plane_xz, up, cos_view)


def noisy_depth(rng: np.random.Generator, r: Render, where: np.ndarray) -> np.ndarray:
    """Exact depth -> uint16 mm; on the pixels in ``where`` add sensor-like noise (sigma about
    0.6 + 1.2 z^2 mm) and holes (depth jumps > 2 cm, grazing angles, random); others are rounded."""
    z = r.depth
    sigma_mm = 0.6 + 1.2 * z * z
    out = z * DEPTH_SCALE + rng.standard_normal(z.shape) * sigma_mm * where
    valid = z > 0
    zz = np.where(valid, z, 10.0)
    jump = np.zeros_like(valid)
    dz = np.abs(np.diff(zz, axis=0)) > 0.02
    jump[1:] |= dz
    jump[:-1] |= dz
    dz = np.abs(np.diff(zz, axis=1)) > 0.02
    jump[:, 1:] |= dz
    jump[:, :-1] |= dz
    u = rng.random(z.shape, dtype=np.float32)
    drop = (jump & (u < 0.6)) | ((r.cos_view < 0.12) & (u < 0.7)) | (u > 1 - rng.uniform(0.002, 0.015))
    keep = valid & ~(drop & where)
    return np.where(keep, np.clip(np.rint(out), 1, 65535), 0).astype(np.uint16)


def shade(rng: np.random.Generator, r: Render, intr, light_c: np.ndarray) -> np.ndarray:
    """8-bit RGB: albedo x (ambient + Lambert) + specular; textured plane; far wall; sensor noise."""
    H, W = r.inst.shape
    f32 = np.float32
    obj, plane = r.inst >= 0, r.plane
    wall = ~obj & ~plane
    ur = _unit_rays(intr, (H, W))
    lc = light_c.astype(f32)
    # support-plane texture: two-tone checker or wavy stripes (computed everywhere, used on the plane)
    px, pz = r.plane_xz[0].astype(f32), r.plane_xz[1].astype(f32)
    base = np.array(_hsv(rng.random(), rng.uniform(0.1, 0.5), rng.uniform(0.35, 0.8)), f32)
    alt = base * f32(rng.uniform(0.6, 0.9))
    freq = f32(rng.uniform(8, 30))
    if rng.random() < 0.5:
        pat = (np.floor(px * (freq / 3)) + np.floor(pz * (freq / 3))) % 2
    else:
        pat = 0.5 + 0.5 * np.sin(px * freq + 3 * np.sin(pz * (freq * f32(0.3))))
    wall_c = np.array(_hsv(rng.random(), rng.uniform(0.0, 0.3), rng.uniform(0.4, 0.9)), f32)
    vgrad = np.linspace(1.0, 0.8, H, dtype=f32)[:, None]
    # per-pixel n.l and n.v (plane: world up; wall: faces the viewer)
    up = r.up.astype(f32)
    n = r.normal
    ndl_obj = (n @ light_c).astype(f32)
    ndv_obj = -(n[..., 0] * ur[..., 0] + n[..., 1] * ur[..., 1] + n[..., 2] * ur[..., 2]).astype(f32)
    vdl = -(ur @ lc)
    ndl = np.where(obj, ndl_obj, np.where(plane, f32(up @ lc), vdl))
    ndv = np.where(obj, ndv_obj, np.where(plane, -(ur @ up), f32(1.0)))
    ambient = f32(rng.uniform(0.25, 0.45))
    light = ambient + (1 - ambient) * np.clip(ndl, 0, None)
    # Blinn-Phong with h = (l + v) / |l + v|: n.h = (n.l + n.v) / sqrt(2 + 2 l.v)
    ndh = np.clip((ndl + ndv) / np.sqrt(np.clip(2 + 2 * vdl, 1e-6, None)), 0, 1)
    spec = ndh ** f32(rng.uniform(12, 40)) * f32(rng.uniform(0.05, 0.3)) * np.where(obj, f32(1), f32(0.3))
    gain = f32(rng.uniform(0.85, 1.15))
    sigma = f32(rng.uniform(0.01, 0.04))
    objf, planef, wallf = obj.astype(f32), plane.astype(f32), wall.astype(f32)
    img = np.empty((H, W, 3), np.uint8)
    for c in range(3):
        alb = (
            r.albedo[..., c].astype(f32) * objf
            + (base[c] + (alt[c] - base[c]) * pat) * planef
            + (wall_c[c] * vgrad) * wallf
        )
        ch = (alb * light + spec) * gain + (rng.random((H, W), dtype=f32) - f32(0.5)) * sigma
        img[..., c] = (np.clip(ch, 0, 1) * 255 + 0.5).astype(np.uint8)
    return img


def _hsv(h, s, v):
    return colorsys.hsv_to_rgb(h, s, v)


# ------------------------------------------------------------------------------------------------
# One frame
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FrameTask:
    domain: str  # camera | real
    split: str  # train | val | test
    index: int  # frame index within the split
    rel: str  # frame path relative to the domain folder, e.g. "train/00000/0000"
    scene: int  # REAL scene number (1-based), 0 for CAMERA


def mask_bbox(mask: np.ndarray) -> np.ndarray:
    rows = np.nonzero(mask.any(1))[0]
    cols = np.nonzero(mask.any(0))[0]
    return np.array([rows[0], cols[0], rows[-1] + 1, cols[-1] + 1], np.int32)


def frame_is_valid(
    r: Render, depth_png: np.ndarray, n: int, max_box: tuple[int, int] = (MAX_BOX_ROWS, MAX_BOX_COLS)
) -> bool:
    """Every one of the first ``n`` objects is seen enough, with valid depth, fully inside the image, with a box
    of at most ``max_box`` (rows, columns)."""
    height, width = r.inst.shape
    for i in range(n):
        m = r.inst == i
        vis = int(m.sum())
        if r.unoccluded[i] == 0 or vis < MIN_VALID_PIXELS or vis < MIN_VISIBLE_FRACTION * r.unoccluded[i]:
            return False
        if int((m & (depth_png > 0)).sum()) < MIN_VALID_PIXELS:
            return False
        y1, x1, y2, x2 = mask_bbox(m)
        if y2 - y1 > max_box[0] or x2 - x1 > max_box[1]:
            return False
        if y1 == 0 or x1 == 0 or y2 == height or x2 == width:
            return False
    return True


def in_view(
    layout: list[Placed], rot_wc: np.ndarray, centre: np.ndarray, intr, image_shape: tuple[int, int] = NOCS_SHAPE
) -> bool:
    fx, fy, cx, cy = intr
    for p in layout:
        cam = ((p.scale * box_corners(p.inst.shape.sizes)) @ p.rot_w.T + p.pos_w - centre) @ rot_wc.T
        if cam[:, 2].min() < 0.25 or cam[:, 2].max() > MAX_DEPTH - 0.2:
            return False
        u = cam[:, 0] / cam[:, 2] * fx + cx
        v = cam[:, 1] / cam[:, 2] * fy + cy
        if u.min() < 4 or u.max() > image_shape[1] - 5 or v.min() < 4 or v.max() > image_shape[0] - 5:
            return False
    return True


def render_frame(task: FrameTask, models: dict[str, list[ModelInstance]], seed: int) -> dict[str, Any]:
    """Render one frame; returns arrays and annotations (nothing written)."""
    dom_id, split_id, model_key, intr = _SPLITS[(task.domain, task.split)]
    pool = models[model_key]
    rng = scene_rng(seed, dom_id, split_id, 0, task.index)
    layout = None
    if task.domain == "real":
        layout = sample_layout(scene_rng(seed, dom_id, split_id, 1, task.scene), pool, "real")
    for attempt in range(400):
        if layout is None or (attempt % 10 == 0 and (task.domain == "camera" or attempt >= 40)):
            layout = sample_layout(rng, pool, task.domain)
        rot_wc, centre = sample_camera(rng, layout)
        n = sum(p.inst.category >= 0 for p in layout)  # category objects come first
        if n == 0 or not in_view(layout[:n], rot_wc, centre, intr):
            continue
        poses = [(p.inst.shape, p.scale, rot_wc @ p.rot_w, rot_wc @ (p.pos_w - centre)) for p in layout]
        r = render(poses, intr, rot_wc, centre)
        noisy_where = (r.depth > 0) if task.domain == "real" else r.plane
        depth_png = noisy_depth(rng, r, noisy_where)
        if frame_is_valid(r, depth_png, n):
            break
    else:  # pragma: no cover - the sampling ranges make this practically unreachable
        raise RuntimeError(f"could not sample a valid frame for {task}")
    light_w = np.array([rng.uniform(-0.6, 0.6), 1.0, rng.uniform(-0.6, 0.6)])
    light_c = rot_wc @ (light_w / np.linalg.norm(light_w))
    color = shade(rng, r, intr, light_c)
    mask = np.full(r.inst.shape, MASK_BACKGROUND, np.uint8)
    obj = r.inst >= 0
    mask[obj] = (r.inst[obj] + 1).astype(np.uint8)
    coord = np.zeros(r.inst.shape + (3,), np.uint8)
    cat_obj = obj & (r.inst < n)  # distractors have no NOCS frame: coord 0
    q = r.nocs[cat_obj]
    coord[cat_obj] = np.clip(np.rint(255 * np.stack([q[:, 0] + 0.5, q[:, 1] + 0.5, 0.5 - q[:, 2]], 1)), 0, 255)
    out: dict[str, Any] = {"color": color, "mask": mask, "coord": coord}
    if task.domain == "real":
        out["depth"] = depth_png
    else:
        out["composed"] = depth_png
        out["depth"] = np.where(obj, np.rint(r.obj_depth * DEPTH_SCALE), 0).astype(np.uint16)
    out["meta"] = [(i + 1, p.inst.category + 1, p.inst.synset, p.inst.name) for i, p in enumerate(layout)]
    layout, poses = layout[:n], poses[:n]
    out["class_ids"] = [p.inst.category + 1 for p in layout]
    out["instance_ids"] = list(range(1, n + 1))
    out["bboxes"] = np.stack([mask_bbox(r.inst == i) for i in range(n)]).astype(np.int32)
    out["scales"] = np.array([pp[1] for pp in poses], np.float32)
    out["sizes"] = np.stack([p.inst.shape.sizes for p in layout]).astype(np.float32)
    out["rotations"] = np.stack([pp[2] for pp in poses]).astype(np.float32)
    out["translations"] = np.stack([pp[3] for pp in poses]).astype(np.float32)
    out["model_list"] = [p.inst.name for p in layout]
    out["handle_visibility"] = np.array(
        [
            int((r.handle & (r.inst == i)).sum() >= HANDLE_MIN_PIXELS) if layout[i].inst.category == 5 else 1
            for i in range(n)
        ],
        np.int32,
    )
    return out


def _detections(rng: np.random.Generator, mask: np.ndarray, class_ids: np.ndarray) -> dict:
    """Mask R-CNN-like detections from the GT instance map: jittered masks, misses, confusions, FPs
    (on a distractor, or a blob anywhere)."""
    masks, classes, scores = [], [], []
    for extra in np.unique(mask[(mask > len(class_ids)) & (mask != MASK_BACKGROUND)]):
        if rng.random() < 0.5 and (mask == extra).sum() >= 32:
            masks.append(mask == extra)
            classes.append(int(rng.integers(1, 7)))
            scores.append(float(rng.uniform(0.1, 0.7)))
    ids = np.arange(1, len(class_ids) + 1)
    miss = rng.random(len(ids)) < 0.05
    if miss.all():
        miss[rng.integers(len(ids))] = False
    for i, c in zip(ids, class_ids):
        if miss[i - 1]:
            continue
        m = mask == i
        k = int(rng.integers(-2, 3))
        if k != 0:
            m2 = m.copy()
            for _ in range(abs(k)):
                sh = [np.roll(m2, s, a) for a in (0, 1) for s in (-1, 1)]
                m2 = np.logical_or.reduce([m2] + sh) if k > 0 else np.logical_and.reduce([m2] + sh)
            if m2.sum() >= 32:
                m = m2
        if rng.random() < 0.03:
            c = int(rng.choice([x for x in range(1, 7) if x != c]))
        masks.append(m)
        classes.append(int(c))
        scores.append(float(rng.uniform(0.6, 1.0)))
    n_fp = int(rng.random() < 0.2) + int(rng.random() < 0.05)
    for _ in range(n_fp):
        cy, cx = rng.uniform(60, IMAGE_HEIGHT - 60), rng.uniform(60, IMAGE_WIDTH - 60)
        ay, ax = rng.uniform(12, 50, 2)
        yy, xx = np.mgrid[0:IMAGE_HEIGHT, 0:IMAGE_WIDTH]
        masks.append(((yy - cy) / ay) ** 2 + ((xx - cx) / ax) ** 2 <= 1)
        classes.append(int(rng.integers(1, 7)))
        scores.append(float(rng.uniform(0.05, 0.6)))
    order = np.argsort(-np.array(scores), kind="stable")
    pm = np.stack([masks[j] for j in order], -1)
    return {
        "pred_class_ids": np.array([classes[j] for j in order], np.int32),
        "pred_bboxes": np.stack([mask_bbox(masks[j]) for j in order]).astype(np.int32),
        "pred_scores": np.array([scores[j] for j in order], np.float32),
        "pred_masks": pm,
    }


def _save_png(path: Path, arr: np.ndarray) -> None:
    Image.fromarray(arr).save(path, compress_level=1)


def write_frame(root: Path, task: FrameTask, models: dict[str, list[ModelInstance]], seed: int) -> str:
    """Render and write one frame (and its results pkl for test splits); returns its list line."""
    fr = render_frame(task, models, seed)
    base = root / task.domain / task.rel
    base.parent.mkdir(parents=True, exist_ok=True)
    _save_png(base.with_name(base.name + "_color.png"), fr["color"])
    _save_png(base.with_name(base.name + "_depth.png"), fr["depth"])
    _save_png(base.with_name(base.name + "_mask.png"), fr["mask"])
    _save_png(base.with_name(base.name + "_coord.png"), fr["coord"])
    if task.domain == "camera":
        comp = root / "camera_full_depths" / task.rel
        comp.parent.mkdir(parents=True, exist_ok=True)
        _save_png(comp.with_name(comp.name + "_composed.png"), fr["composed"])
    with open(base.with_name(base.name + "_meta.txt"), "w") as f:
        for i, c, syn, name in fr["meta"]:
            f.write(f"{i} {c} {syn} {name}\n" if task.domain == "camera" else f"{i} {c} {name}\n")
    label = {
        k: fr[k]
        for k in ("class_ids", "instance_ids", "bboxes", "scales", "sizes", "rotations", "translations", "model_list")
    }
    test = task.split != "train"
    n = len(fr["class_ids"])
    poses = np.zeros((n, 4, 4), np.float32)
    poses[:, :3, :3] = fr["rotations"] * fr["scales"][:, None, None]
    poses[:, :3, 3] = fr["translations"]
    poses[:, 3, 3] = 1.0
    if test:
        label["class_ids"] = np.array(fr["class_ids"], np.int32)
        label["poses"] = poses
        label["handle_visibility"] = fr["handle_visibility"]
    with open(base.with_name(base.name + "_label.pkl"), "wb") as f:
        pickle.dump(label, f, protocol=4)
    if test:
        dom_id, split_id, _, _ = _SPLITS[(task.domain, task.split)]
        rng = scene_rng(seed, dom_id, split_id, 2, task.index)
        res = {
            "image_path": f"data/{task.domain}/{task.rel}",
            "image_id": task.index,
            "gt_class_ids": np.array(fr["class_ids"], np.int32),
            "gt_bboxes": fr["bboxes"],
            "gt_RTs": poses,
            "gt_scales": fr["sizes"],
            "gt_handle_visibility": fr["handle_visibility"],
        }
        res.update(_detections(rng, fr["mask"], np.array(fr["class_ids"])))
        sub = "CAMERA25" if task.domain == "camera" else "REAL275"
        name = "results_" + task.rel.replace("/", "_") + ".pkl"
        with open(root / "segmentation_results" / sub / name, "wb") as f:
            pickle.dump(res, f, protocol=4)
    return task.rel


# ------------------------------------------------------------------------------------------------
# The whole tree
# ------------------------------------------------------------------------------------------------
def frame_tasks(n_train: int, n_test: int) -> list[FrameTask]:
    tasks = []
    for domain, split in _SPLITS:
        n = n_train if split == "train" else n_test
        if domain == "camera":
            tasks += [FrameTask(domain, split, i, f"{split}/{i // 10:05d}/{i % 10:04d}", 0) for i in range(n)]
        else:
            chunks = np.array_split(np.arange(n), min(_N_SCENES[(domain, split)], n)) if n else []
            for k, chunk in enumerate(chunks, start=1):
                tasks += [
                    FrameTask(domain, split, int(i), f"{split}/scene_{k}/{j:04d}", k) for j, i in enumerate(chunk)
                ]
    return tasks


_WORKER: dict = {}


def _init_worker(root: str, models, seed: int) -> None:
    _WORKER.update(root=Path(root), models=models, seed=seed)


def _work(task: FrameTask) -> tuple[FrameTask, str]:
    return task, write_frame(_WORKER["root"], task, _WORKER["models"], _WORKER["seed"])


def written_paths(root: Path) -> list[str]:
    """The top-level paths of ``root`` that a generator run wrote, of either layout: :data:`WRITTEN` and the
    HouseCat6D layout's scene folders (``scene<N>``, ``val_scene<N>``, ``test_scene<N>``) and model folder."""
    pattern = re.compile(r"(scene|val_scene|test_scene)\d+")
    scenes = sorted(p.name for p in root.iterdir() if p.is_dir() and pattern.fullmatch(p.name))
    return [*WRITTEN, HOUSECAT6D_MODEL_DIR, *scenes]


def _same_run(info: dict | None, args: dict) -> bool:
    return bool(
        info
        and info.get("complete")
        and info.get("args") == args
        and info.get("generator_version") == GENERATOR_VERSION
    )


def check_output_root(root: Path, args: dict, overwrite: bool) -> bool:
    """True if generation should proceed; False to skip (same completed run)."""
    if not root.exists():
        return True
    if not root.is_dir():
        raise NotADirectoryError(f"{root} exists and is not a directory")
    if not any(root.iterdir()):
        return True
    marker = root / MARKER
    if not marker.is_file():
        raise FileExistsError(
            f"refusing to write synthetic data into {root}: the folder is not empty and was not created by "
            f"agpose.data.synthetic (no {MARKER}); choose an empty or new folder"
        )
    try:
        info = json.loads(marker.read_text())
    except (OSError, ValueError):
        info = {}
    if _same_run(info, args) and not overwrite:
        return False
    for name in written_paths(root):
        p = root / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    return True


def _write_models(root: Path, models: dict[str, list[ModelInstance]]) -> dict[str, list[ModelInstance]]:
    (root / "obj_models").mkdir(exist_ok=True)
    for key, insts in models.items():
        with open(root / "obj_models" / f"{key}.pkl", "wb") as f:
            pickle.dump({m.name: m.points for m in insts}, f, protocol=4)
    for sub in ("CAMERA25", "REAL275"):
        (root / "segmentation_results" / sub).mkdir(parents=True, exist_ok=True)
    return models


def existing_run(root: str | os.PathLike) -> dict | None:
    """The marker of a generated tree in ``root`` (arguments, version, ``complete``), or None."""
    try:
        return json.loads((Path(root) / MARKER).read_text())
    except (OSError, ValueError):
        return None


def generate(
    root: str | os.PathLike,
    n_train: int | None = None,
    n_test: int | None = None,
    seed: int = 0,
    *,
    layout: str = "nocs",
    n_models_train: int | None = None,
    n_models_test: int | None = None,
    workers: int | None = None,
    progress: bool = True,
    overwrite: bool = False,
    **scenes: int | None,
) -> Path:
    """Write a synthetic CAMERA25/REAL275-style tree (``layout="nocs"``) or HouseCat6D-style tree
    (``layout="housecat6d"``, :mod:`agpose.data.synthetic_housecat6d`) under ``root`` and return its path.

    NOCS: ``n_train`` / ``n_test`` (default 150 / 50): frames per training / test split of each domain
    (CAMERA-like and REAL-like), so ``2 n_train`` training and ``2 n_test`` test frames in all;
    ``n_models_*`` (default 5 / 3) instances per category and domain. HouseCat6D: ``n_train`` / ``n_test``
    frames per training / test scene, ``scenes`` the keywords ``n_train_scenes``, ``n_val_scenes``,
    ``n_test_scenes`` (defaults: ``synthetic_housecat6d.DEFAULTS``). ``workers``: processes (default
    ``min(2, cpu_count)``); the output does not depend on it. See the module docstring for the layout and
    for what happens when ``root`` is not empty.
    """
    if layout == "housecat6d":
        from agpose.data import synthetic_housecat6d

        counts = dict(n_train=n_train, n_test=n_test, n_models_train=n_models_train, n_models_test=n_models_test)
        return synthetic_housecat6d.generate(
            root, seed, workers=workers, progress=progress, overwrite=overwrite, **counts, **scenes
        )
    if layout != "nocs":
        raise ValueError(f"layout must be 'nocs' or 'housecat6d', got {layout!r}")
    if scenes:
        raise TypeError(f"{sorted(scenes)}: scene counts are arguments of the housecat6d layout only")
    n_train, n_test = (150 if n_train is None else n_train), (50 if n_test is None else n_test)
    n_models_train = 5 if n_models_train is None else n_models_train
    n_models_test = 3 if n_models_test is None else n_models_test
    return _generate_nocs(root, n_train, n_test, seed, n_models_train, n_models_test, workers, progress, overwrite)


def _generate_nocs(
    root: str | os.PathLike,
    n_train: int,
    n_test: int,
    seed: int,
    n_models_train: int,
    n_models_test: int,
    workers: int | None,
    progress: bool,
    overwrite: bool,
) -> Path:
    """:func:`generate` for the NOCS layout."""
    if n_train < 1 or n_test < 1:
        raise ValueError(f"n_train and n_test must be >= 1, got {n_train}, {n_test}")
    if n_models_train < 1 or n_models_test < 1:
        raise ValueError("n_models_train and n_models_test must be >= 1")
    root = Path(root)
    args = {
        "n_train": int(n_train),
        "n_test": int(n_test),
        "seed": int(seed),
        "n_models_train": int(n_models_train),
        "n_models_test": int(n_models_test),
    }
    if not check_output_root(root, args, overwrite):
        return root
    root.mkdir(parents=True, exist_ok=True)
    marker = {
        "generator": "agpose.data.synthetic",
        "generator_version": GENERATOR_VERSION,
        "agpose_version": __version__,
        "args": args,
        "complete": False,
    }
    (root / MARKER).write_text(json.dumps(marker, indent=2))
    t0 = time.time()
    tasks = frame_tasks(n_train, n_test)
    workers = min(2, os.cpu_count() or 1) if workers is None else max(1, int(workers))
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), desc="synthetic frames", unit="frame", disable=not progress)
    done: list[FrameTask] = []
    if workers == 1:
        models = _write_models(root, build_models(seed, n_models_train, n_models_test))
        for task in tasks:
            write_frame(root, task, models, seed)
            done.append(task)
            bar.update()
    else:
        import multiprocessing as mp

        # fork: cheap start, no re-import of __main__ (works from notebooks and stdin scripts)
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        with ctx.Pool(workers) as pool:
            models = _write_models(root, build_models(seed, n_models_train, n_models_test, pool=pool))
        with ctx.Pool(workers, initializer=_init_worker, initargs=(str(root), models, seed)) as pool:
            for task, _ in pool.imap_unordered(_work, tasks, chunksize=2):
                done.append(task)
                bar.update()
    bar.close()
    for domain in DOMAINS:
        for split in ("train", "val") if domain == "camera" else ("train", "test"):
            lines = sorted(t.rel for t in done if t.domain == domain and t.split == split)
            text = "".join(line + "\n" for line in lines)
            (root / domain / f"{split}_list_all.txt").write_text(text)
            (root / domain / f"{split}_list.txt").write_text(text)
    marker["complete"] = True
    marker["seconds"] = round(time.time() - t0, 2)
    marker["frames"] = len(tasks)
    (root / MARKER).write_text(json.dumps(marker, indent=2))
    return root


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m agpose.data.synthetic", description=__doc__.split("\n")[0])
    p.add_argument("root", help="output folder (new, empty, or made by this generator)")
    p.add_argument(
        "--layout",
        choices=("nocs", "housecat6d"),
        default="nocs",
        help="the tree to write: NOCS (CAMERA25/REAL275) or HouseCat6D (default nocs)",
    )
    p.add_argument(
        "--n-train", type=int, default=None, help="frames per training split and domain (nocs, default 150) or per "
        "training scene (housecat6d, default 4)",
    )  # fmt: skip
    p.add_argument(
        "--n-test", type=int, default=None, help="frames per test split and domain (nocs, default 50) or per test "
        "and validation scene (housecat6d, default 3)",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--n-models-train", type=int, default=None, help="training instances per category (and domain; default 5, "
        "housecat6d 1)",
    )  # fmt: skip
    p.add_argument(
        "--n-models-test", type=int, default=None, help="held-out instances per category (and domain; default 3, "
        "housecat6d 1)",
    )  # fmt: skip
    for split, default in (("train", 3), ("val", 1), ("test", 2)):
        p.add_argument(f"--{split}-scenes", type=int, default=None, help=f"housecat6d: {split} scenes ({default})")
    p.add_argument("--workers", type=int, default=None, help="processes (default: min(2, cpu count))")
    p.add_argument("--overwrite", action="store_true", help="regenerate even if the same run is complete")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    t0 = time.time()
    counts = {"n_train": a.n_train, "n_test": a.n_test, "n_models_train": a.n_models_train}
    counts["n_models_test"] = a.n_models_test
    scenes = {f"n_{s}_scenes": getattr(a, f"{s}_scenes") for s in ("train", "val", "test")}
    try:
        if a.layout == "housecat6d":
            from agpose.data.synthetic_housecat6d import generator_arguments

            args = generator_arguments(a.seed, **{k: v for k, v in {**counts, **scenes}.items() if v is not None})
        else:
            if any(v is not None for v in scenes.values()):
                raise ValueError("--train-scenes, --val-scenes, --test-scenes are options of --layout housecat6d")
            defaults = {"n_train": 150, "n_test": 50, "n_models_train": 5, "n_models_test": 3}
            args = {k: defaults[k] if v is None else v for k, v in counts.items()}
            args = {"n_train": args["n_train"], "n_test": args["n_test"], "seed": a.seed, **args}
            scenes = {}
        if _same_run(existing_run(a.root), args) and not a.overwrite:
            print(
                f"{a.root} already holds this synthetic tree (same arguments); nothing to do (--overwrite "
                "regenerates it)"
            )
            return 0
        root = generate(
            a.root, seed=a.seed, layout=a.layout, workers=a.workers, progress=not a.no_progress,
            overwrite=a.overwrite, **counts, **{k: v for k, v in scenes.items() if v is not None},
        )  # fmt: skip
    except (FileExistsError, NotADirectoryError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    what = "HouseCat6D" if a.layout == "housecat6d" else "NOCS"
    print(f"synthetic {what} data in {root} ({time.time() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
