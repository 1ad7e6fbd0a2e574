"""Synthetic HouseCat6D look-alike: procedural objects of its ten categories, ray-cast, in its distributed layout.

``python -m agpose.data.synthetic ROOT --layout housecat6d`` (or ``agpose.data.synthetic.generate(root,
layout="housecat6d")``) writes, under ``root``, the tree :mod:`agpose.data.housecat6d` reads
(``docs/nocs-data-format.md`` section 7)::

    scene01/ ... scene<T>/            training scenes (``n_train_scenes``, ``n_train`` frames each)
    val_scene1/ ... val_scene<V>/     validation scenes (``n_val_scenes``; not read by AG-Pose)
    test_scene1/ ... test_scene<E>/   test scenes (``n_test_scenes``, ``n_test`` frames each)
        rgb/NNNNNN.png, depth/NNNNNN.png (uint16 mm), instance/NNNNNN.png (uint8 ids 1..n, background 0),
        labels/NNNNNN_label.pkl, intrinsics.txt (3x3), meta.txt (``inst_id class_id <class>-<name>``)
    obj_models_small_size_final/<class>/<class>-<name>.obj     metric meshes in the object frame
    .agpose_synthetic.json                                      marker (arguments, version, complete)

Images are 852 x 1096. Each scene has its own intrinsics, drawn around ``BASE_INTRINSICS`` (focal lengths
within 3 %, principal point within 6 pixels), and one layout of 1-5 objects standing on a support plane
(random yaw, tilt <= 5 degrees), seen from a new viewpoint in every frame, like the REAL-like scenes of the
NOCS generator; training scenes draw from ``n_models_train`` instances per category, validation and test
scenes from ``n_models_test`` others (unseen shapes). The shapes are :mod:`agpose.data.shapes_housecat6d`;
bottle, can and glass are symmetric about y. Every object of a scene is in every frame's label, with at least
100 pixels of valid depth, 55 % of its unoccluded silhouette, a box of at most 440 x 440 pixels (the crop
cap of the released reader) inside the image.

Labels (the keys the released reader reads): ``instance_ids`` (list, ``1..n`` in ``meta.txt`` order, so the
arrays are indexed by instance id - 1 as the toolbox does), ``class_ids`` (list, 1..10), ``bboxes`` int32 (n, 4)
``[y1, x1, y2, x2]`` of the rendered instance map (exclusive maxima), ``gt_scales`` float32 (n, 3) metric box
extents, ``rotations`` float32 (n, 3, 3) object -> camera (OpenCV camera), ``translations`` float32 (n, 3)
metres: ``x_cam = R x_obj + t`` for a mesh vertex ``x_obj``. Depth carries the REAL-like sensor noise and holes
of :func:`agpose.data.scenes.noisy_depth`.

Randomness: scene ``k`` of a split draws its intrinsics and layout from ``SeedSequence(seed, spawn_key=(20,
split, 1, k))``, its frame ``j`` from ``(20, split, 0, k, j)``, model ``i`` of a category from ``(29, split,
category, i)``: a frame depends on nothing else, so the output does not depend on ``workers``.
"""

from __future__ import annotations

import json
import os
import pickle
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from agpose import __version__
from agpose.data import scenes as sim
from agpose.data.constants import HOUSECAT6D_IMAGE_HEIGHT, HOUSECAT6D_IMAGE_WIDTH, HOUSECAT6D_MODEL_DIR
from agpose.data.shapes_housecat6d import build_housecat6d_shape, shape_mesh
from agpose.geometry import HOUSECAT6D_CATEGORIES

__all__ = ["generate", "build_models", "make_scenes", "render_frame", "write_frame", "DEFAULTS", "BASE_INTRINSICS"]

LAYOUT = "housecat6d"
IMAGE_SHAPE = (HOUSECAT6D_IMAGE_HEIGHT, HOUSECAT6D_IMAGE_WIDTH)
#: (fx, fy, cx, cy) around which every scene draws its own (a plausible camera for 852 x 1096 images).
BASE_INTRINSICS = (700.0, 700.0, 548.0, 426.0)
MAX_BOX = (440, 440)
#: Metric box diagonal (metres) of the instances of each category (0-based order).
SCALE_RANGE = {
    "box": (0.12, 0.28),
    "bottle": (0.20, 0.32),
    "can": (0.12, 0.20),
    "cup": (0.11, 0.17),
    "remote": (0.15, 0.24),
    "teapot": (0.18, 0.27),
    "cutlery": (0.15, 0.22),
    "glass": (0.10, 0.18),
    "shoe": (0.25, 0.33),
    "tube": (0.12, 0.20),
}
#: split -> (seed key, scene folder name pattern)
SPLITS = {"train": (0, "scene{:02d}"), "val": (1, "val_scene{}"), "test": (2, "test_scene{}")}
#: The defaults of :func:`generate` (small: about 20 frames, generated in seconds).
DEFAULTS = {
    "n_train": 4,
    "n_test": 3,
    "n_models_train": 1,
    "n_models_test": 1,
    "n_train_scenes": 3,
    "n_val_scenes": 1,
    "n_test_scenes": 2,
}
N_POINTS = 1024  # surface samples per model, used to stand objects on the plane


@dataclass
class Scene:
    name: str  # scene01, val_scene1, test_scene1
    split: str  # train | val | test
    number: int  # 1-based within the split
    intrinsics: tuple[float, float, float, float]
    layout: list[sim.Placed]


def build_models(seed: int, n_models_train: int, n_models_test: int) -> dict[str, list[sim.ModelInstance]]:
    """``n_models_*`` procedural instances per category for the training (``train``) and the other scenes
    (``test``); each named ``<class>-syn_<pool><i>`` and of a fixed metric size."""
    out: dict[str, list[sim.ModelInstance]] = {"train": [], "test": []}
    for split_id, (pool, n) in enumerate((("train", n_models_train), ("test", n_models_test))):
        for cat, cname in enumerate(HOUSECAT6D_CATEGORIES):
            for i in range(n):
                rng = sim.scene_rng(seed, 29, split_id, cat, i)
                shape = build_housecat6d_shape(cat, rng)
                pts = shape.sample_surface(N_POINTS, rng)
                scale = float(rng.uniform(*SCALE_RANGE[cname]))
                out[pool].append(sim.ModelInstance(f"{cname}-syn_{pool}{i:02d}", cat, shape, pts, scale))
    return out


def scene_intrinsics(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A scene's (fx, fy, cx, cy): ``BASE_INTRINSICS`` with focal lengths within 3 % and the principal point within
    6 pixels, rounded to 1e-4 (what ``intrinsics.txt`` holds is exactly what was rendered with)."""
    fx0, fy0, cx0, cy0 = BASE_INTRINSICS
    f = rng.uniform(0.97, 1.03)
    vals = (fx0 * f, fy0 * f * rng.uniform(0.997, 1.003), cx0 + rng.uniform(-6, 6), cy0 + rng.uniform(-6, 6))
    fx, fy, cx, cy = (round(float(v), 4) for v in vals)
    return fx, fy, cx, cy


def make_scenes(seed: int, models: dict[str, list[sim.ModelInstance]], counts: dict[str, int]) -> list[Scene]:
    """The scenes of every split (``counts``: split -> number of scenes), with intrinsics and object layout."""
    scenes = []
    for split, (split_id, pattern) in SPLITS.items():
        pool = models["train" if split == "train" else "test"]
        for k in range(1, counts[split] + 1):
            rng = sim.scene_rng(seed, 20, split_id, 1, k)
            intr = scene_intrinsics(rng)
            scenes.append(Scene(pattern.format(k), split, k, intr, sim.sample_layout(rng, pool, "real")))
    return scenes


def render_frame(scene: Scene, index: int, seed: int) -> dict[str, Any]:
    """Render frame ``index`` of ``scene`` (nothing written): images and the label."""
    rng = sim.scene_rng(seed, 20, SPLITS[scene.split][0], 0, scene.number, index)
    layout, intr = scene.layout, scene.intrinsics
    n = len(layout)
    for _ in range(400):
        rot_wc, centre = sim.sample_camera(rng, layout)
        centre = centre - rng.uniform(0.0, 0.3) * rot_wc[2]  # a step back: these objects fill more pixels
        if not sim.in_view(layout, rot_wc, centre, intr, IMAGE_SHAPE):
            continue
        poses = [(p.inst.shape, p.scale, rot_wc @ p.rot_w, rot_wc @ (p.pos_w - centre)) for p in layout]
        r = sim.render(poses, intr, rot_wc, centre, IMAGE_SHAPE)
        depth = sim.noisy_depth(rng, r, r.depth > 0)
        if sim.frame_is_valid(r, depth, n, MAX_BOX):
            break
    else:  # pragma: no cover - the sampling ranges make this practically unreachable
        raise RuntimeError(f"could not sample a valid view of {scene.name} for frame {index}")
    light_w = np.array([rng.uniform(-0.6, 0.6), 1.0, rng.uniform(-0.6, 0.6)])
    color = sim.shade(rng, r, intr, rot_wc @ (light_w / np.linalg.norm(light_w)))
    obj = r.inst >= 0
    instance = np.zeros(r.inst.shape, np.uint8)
    instance[obj] = (r.inst[obj] + 1).astype(np.uint8)
    label = {
        "instance_ids": list(range(1, n + 1)),
        "class_ids": [p.inst.category + 1 for p in layout],
        "bboxes": np.stack([sim.mask_bbox(r.inst == i) for i in range(n)]).astype(np.int32),
        "gt_scales": np.stack([p.scale * p.inst.shape.sizes for p in layout]).astype(np.float32),
        "rotations": np.stack([pp[2] for pp in poses]).astype(np.float32),
        "translations": np.stack([pp[3] for pp in poses]).astype(np.float32),
    }
    return {"rgb": color, "depth": depth, "instance": instance, "label": label}


def write_scene(root: Path, scene: Scene) -> None:
    """A scene's folders, ``intrinsics.txt`` (3x3) and ``meta.txt``."""
    base = root / scene.name
    for sub in ("rgb", "depth", "instance", "labels"):
        (base / sub).mkdir(parents=True, exist_ok=True)
    fx, fy, cx, cy = scene.intrinsics
    (base / "intrinsics.txt").write_text(f"{fx:.4f} 0.0 {cx:.4f}\n0.0 {fy:.4f} {cy:.4f}\n0.0 0.0 1.0\n")
    lines = [f"{i} {p.inst.category + 1} {p.inst.name}\n" for i, p in enumerate(scene.layout, start=1)]
    (base / "meta.txt").write_text("".join(lines))


def write_frame(root: Path, scene: Scene, index: int, seed: int) -> str:
    """Render and write one frame; returns ``<scene>/<frame>``."""
    fr = render_frame(scene, index, seed)
    base, stem = root / scene.name, f"{index:06d}"
    for sub in ("rgb", "depth", "instance"):
        Image.fromarray(fr[sub]).save(base / sub / f"{stem}.png", compress_level=1)
    with open(base / "labels" / f"{stem}_label.pkl", "wb") as f:
        pickle.dump(fr["label"], f, protocol=4)
    return f"{scene.name}/{stem}"


def write_models(root: Path, models: dict[str, list[sim.ModelInstance]]) -> None:
    """Every instance's metric mesh as ``<model dir>/<class>/<class>-<name>.obj``."""
    for inst in (m for pool in models.values() for m in pool):
        verts, faces = shape_mesh(inst.shape)
        folder = root / HOUSECAT6D_MODEL_DIR / HOUSECAT6D_CATEGORIES[inst.category]
        folder.mkdir(parents=True, exist_ok=True)
        text = [f"# agpose synthetic HouseCat6D model {inst.name}: metres, object frame\n"]
        text += [f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in verts * inst.scale]
        text += [f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces]
        (folder / f"{inst.name}.obj").write_text("".join(text))


_WORKER: dict = {}


def _init_worker(root: str, scenes: list[Scene], seed: int) -> None:
    _WORKER.update(root=Path(root), scenes=scenes, seed=seed)


def _work(task: tuple[int, int]) -> str:
    return write_frame(_WORKER["root"], _WORKER["scenes"][task[0]], task[1], _WORKER["seed"])


def generator_arguments(seed: int, **counts: int) -> dict[str, Any]:
    args: dict[str, Any] = {"layout": LAYOUT, "seed": int(seed)}
    for key, default in DEFAULTS.items():
        value = counts.get(key)
        args[key] = int(default if value is None else value)
        low = 0 if key == "n_val_scenes" else 1
        if args[key] < low:
            raise ValueError(f"{key} must be >= {low}, got {args[key]}")
    return args


def generate(
    root: str | os.PathLike,
    seed: int = 0,
    *,
    workers: int | None = None,
    progress: bool = True,
    overwrite: bool = False,
    **counts: int | None,
) -> Path:
    """Write a synthetic HouseCat6D tree under ``root`` and return its path.

    ``counts``: ``n_train`` / ``n_test`` frames per training / validation-and-test scene, ``n_train_scenes``,
    ``n_val_scenes``, ``n_test_scenes``, ``n_models_train`` / ``n_models_test`` instances per category; None or
    absent takes :data:`DEFAULTS`. ``workers``, ``overwrite`` and a non-empty ``root`` as
    :func:`agpose.data.synthetic.generate`.
    """
    unknown = set(counts) - set(DEFAULTS)
    if unknown:
        raise TypeError(f"unknown argument(s) {sorted(unknown)} of the {LAYOUT} layout; expected {sorted(DEFAULTS)}")
    root = Path(root)
    args = generator_arguments(seed, **{k: v for k, v in counts.items() if v is not None})
    if not sim.check_output_root(root, args, overwrite):
        return root
    root.mkdir(parents=True, exist_ok=True)
    marker = {"generator": "agpose.data.synthetic", "generator_version": sim.GENERATOR_VERSION}
    marker |= {"agpose_version": __version__, "args": args, "complete": False}
    (root / sim.MARKER).write_text(json.dumps(marker, indent=2))
    t0 = time.time()
    models = build_models(args["seed"], args["n_models_train"], args["n_models_test"])
    write_models(root, models)
    scenes = make_scenes(args["seed"], models, {s: args[f"n_{s}_scenes"] for s in SPLITS})
    tasks = []
    for k, scene in enumerate(scenes):
        write_scene(root, scene)
        tasks += [(k, j) for j in range(args["n_train"] if scene.split == "train" else args["n_test"])]
    _write_frames(root, scenes, tasks, args["seed"], workers, progress)
    marker |= {"complete": True, "seconds": round(time.time() - t0, 2), "frames": len(tasks)}
    (root / sim.MARKER).write_text(json.dumps(marker, indent=2))
    return root


def _write_frames(
    root: Path, scenes: list[Scene], tasks: list[tuple[int, int]], seed: int, workers: int | None, progress: bool
) -> None:
    from tqdm import tqdm

    workers = min(2, os.cpu_count() or 1) if workers is None else max(1, int(workers))
    with tqdm(total=len(tasks), desc="synthetic HouseCat6D frames", unit="frame", disable=not progress) as bar:
        if workers == 1:
            for k, j in tasks:
                write_frame(root, scenes[k], j, seed)
                bar.update()
            return
        import multiprocessing as mp

        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        with ctx.Pool(workers, initializer=_init_worker, initargs=(str(root), scenes, seed)) as pool:
            for _ in pool.imap_unordered(_work, tasks, chunksize=2):
                bar.update()
