"""What the synthetic generators share: object instances, scene sampling, exact ray-cast rendering, sensor
noise, the frame checks and the marker of a generated tree.

:mod:`agpose.data.synthetic` (the NOCS layout) and :mod:`agpose.data.synthetic_housecat6d` (the HouseCat6D
layout) build on this module; it knows neither layout's files. Scenes: objects standing on the plane
``y_world = 0`` (world y is up), seen by a pinhole camera; rendering ray-casts the analytic shapes of
:mod:`agpose.data.shapes` at every pixel centre, so depth and the NOCS surface point are exact before noise.

The marker (:data:`MARKER`, a JSON file at the tree's root) holds the generator's arguments, its version and
``complete``, which turns true only when the whole tree is written. :func:`check_output_root` decides whether a
run writes (a new or empty folder, or the marker of another or an unfinished run, whose paths it clears) or
leaves a completed identical run as it is; a non-empty folder without the marker is never touched.
"""

from __future__ import annotations

import colorsys
import json
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agpose.data.constants import DEPTH_SCALE, HOUSECAT6D_MODEL_DIR, IMAGE_HEIGHT, IMAGE_WIDTH, SYNSETS
from agpose.data.shapes import Shape, make_distractor, rot_y
from agpose.geometry import CATEGORIES, box_corners

MARKER = ".agpose_synthetic.json"


GENERATOR_VERSION = 1


#: Top-level paths written by the generator (the only ones cleared on regeneration).
WRITTEN = ("camera", "camera_full_depths", "real", "obj_models", "segmentation_results", MARKER)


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


def distractor(rng: np.random.Generator) -> ModelInstance:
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
        chosen.append(distractor(rng))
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
    plane, tp, plane_xz, up = _support_plane(rays, plane_rot, plane_centre, obj)
    depth = np.where(obj, obj_depth, tp)
    ur = _unit_rays(intr, image_shape)
    cos_obj = np.abs(normal[..., 0] * ur[..., 0] + normal[..., 1] * ur[..., 1] + normal[..., 2] * ur[..., 2])
    cos_view = np.where(obj, cos_obj, np.abs(ur @ up.astype(np.float32))).astype(np.float32)
    return Render(depth, obj_depth, inst, nocs, normal, albedo, handle, unocc, plane, plane_xz, up, cos_view)


def _support_plane(
    rays: np.ndarray, plane_rot: np.ndarray, plane_centre: np.ndarray, obj: np.ndarray
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray], np.ndarray]:
    """The support plane y_world = 0 where no object is seen: its mask, ray depth (0 elsewhere), world x and z
    and the world up axis in camera coordinates (a camera point x maps to world R_wc^T x + C)."""
    up = plane_rot[:, 1]
    denom = rays @ up
    with np.errstate(divide="ignore", invalid="ignore"):
        tp = -plane_centre[1] / denom
    plane = (tp > 0) & (tp < MAX_DEPTH) & ~obj
    tp = np.where(plane, tp, 0.0)
    plane_xz = (plane_centre[0] + tp * (rays @ plane_rot[:, 0]), plane_centre[2] + tp * (rays @ plane_rot[:, 2]))
    return plane, tp, plane_xz, up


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


def written_paths(root: Path) -> list[str]:
    """The top-level paths of ``root`` that a generator run wrote, of either layout: :data:`WRITTEN` and the
    HouseCat6D layout's scene folders (``scene<N>``, ``val_scene<N>``, ``test_scene<N>``) and model folder."""
    pattern = re.compile(r"(scene|val_scene|test_scene)\d+")
    scenes = sorted(p.name for p in root.iterdir() if p.is_dir() and pattern.fullmatch(p.name))
    return [*WRITTEN, HOUSECAT6D_MODEL_DIR, *scenes]


def same_run(info: dict | None, args: dict) -> bool:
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
    if same_run(info, args) and not overwrite:
        return False
    extra: tuple[str, ...] = ()
    if (info.get("args") or {}).get("layout") == "nocs-raw":  # a raw tree's own folders, and a build's in it
        extra = ("gts", "results", "oracle", ".agpose_prepare", "prepare_report.tsv")
    elif (info.get("args") or {}).get("layout") == "bop":  # the BOP layout's folders
        extra = ("models", "train", "test", "categories.yaml")
    for name in [*written_paths(root), *extra]:
        p = root / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    return True


def existing_run(root: str | os.PathLike) -> dict | None:
    """The marker of a generated tree in ``root`` (arguments, version, ``complete``), or None."""
    try:
        return json.loads((Path(root) / MARKER).read_text())
    except (OSError, ValueError):
        return None
