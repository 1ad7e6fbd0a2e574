"""From the NOCS downloads to the tree the readers read: ``python -m agpose.data.prepare ROOT --build``.

The released recipe's preprocessing (facts sheet ``raw-nocs-preprocessing.md``; Self-DPDN ``data_processing.py``
for the lists and labels, SPD ``shape_data.py`` for the model pickles), rebuilt with its filters and quirks:

* S1, models (:mod:`agpose.data.meshes`): ``obj_models/{camera_train,camera_val,real_train,real_test}.pkl``
  and ``mug_meta.pkl``;
* S2, lists: ``camera/{train,val}_list_all.txt`` (all ``10 n`` paths of the ``n`` folders, present or not, as
  the reference) and ``real/{train,test}_list_all.txt`` (the sorted ``*_color.png`` of the sorted scenes);
* S3, frame parsing: a frame needs its ``_color, _coord, _depth, _mask, _meta`` files; the meta lines in
  file order, less distractors (class 0), ids absent from the mask and the blacklisted mug; the NOCS extents
  from ``bbox.txt`` (CAMERA) or ``txt / (|txt| + 1e-10)`` (REAL); a box wider than 600 or taller than 440 px
  drops the whole frame; fewer than 64 mask pixels with depth drop the instance; no instance left, the frame;
* S4, CAMERA training labels: RANSAC + Umeyama of the coord map on the object depth (:mod:`agpose.data.align`),
  ``scale = s / 1000``, ``t / 1000``;
* S5, REAL training labels: PnP (``cv2.solvePnP``, iterative) of ``s (coord - 0.5)`` at every mask pixel,
  ``s = |<model>_norm.txt|``;
* S6, behind ``test_labels``: the test frames' labels from SPD's ``results/nocs_results`` (the matched GT pose,
  the handle visibility, the sizes of the model points) and ``camera/val_list.txt``, ``real/test_list.txt``.

Where the reference crashes (a mask without background 255, a RANSAC inlier ratio below 0.1, an unreadable
mesh, a 3-channel depth under NumPy 2, a missing size file, an unmatched test instance), the frame, instance or
model is skipped and named. Every drop, of a reference filter or of bad input, is a row of
``prepare_report.tsv`` (frame, instance, what, reason) and counted in the summary.

Files and state: the outputs go where the reference writes them (labels beside the frames). Nothing the user
wrote is overwritten: a label is written where none is, where this command wrote it (its journal says so) or
where the file is already what it would write; an existing output that is none of these is kept and
reported (a label) or stops the build at start (a list or pickle). ``.agpose_prepare/`` holds the
settings, a journal of finished frames per shard and the model points per shard: a killed run resumes
where it stopped, with the same files as an unbroken run; ``shard=(K, N)`` labels every N-th frame and model
from the K-th (0-based) so that an array job splits the work, and a final run with ``merge=True`` (or a plain
run, which does what is left) writes the lists, the pickles and the report.

Randomness: by default every model and frame draws from its own generator, ``SeedSequence(seed,
spawn_key=(stage, crc32(name)))``, so the outputs do not depend on ``workers`` or ``shard``. With ``draws``
(:class:`ReferenceDraws`) the build runs in one process and takes its draws from two shared generators in the
reference's order (S1: 3 uniforms per surface sample, models in SPD's order, the blacklisted mug included;
S4: 5 indices per RANSAC iteration, instances in frame order, frames in list order), which is how a seeded
run of the reference scripts is matched (``tests/data/raw_nocs``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pickle
import sys
import time
import zlib
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from agpose.data import png
from agpose.data.align import AlignmentError, fit_columns
from agpose.data.constants import CAMERA_INTRINSICS, MASK_BACKGROUND, REAL_INTRINSICS
from agpose.data.meshes import BLACKLISTED_MUG, CAMERA_SYNSETS, MUG_SYNSET, MeshError, model_points
from agpose.data.reader import BadFrameError, load_depth, load_mask

__all__ = ["BuildError", "ReferenceDraws", "BuildSummary", "build", "SPLITS", "STATE_DIR", "REPORT"]

STATE_DIR = ".agpose_prepare"
REPORT = "prepare_report.tsv"
BUILD_VERSION = 1
MUG_FRAMES = ("spd", "nocs")
FRAME_FILES = ("_color.png", "_coord.png", "_depth.png", "_mask.png", "_meta.txt")
MIN_DEPTH_PIXELS = 64
MAX_BOX = (600, 440)  # width, height: a larger instance box is a rendering error, the frame is dropped
MATCH_L1 = 5  # S6: largest L1 distance between a parsed and a NOCS-results box


class BuildError(ValueError):
    """The build cannot start or finish (the message names the file or option and the fix)."""


@dataclass(frozen=True)
class Split:
    """An image split the build labels: its folder ``source/subset``, the meshes folder its models come from
    (``obj_models/<models>``) and its model pickle."""

    source: str
    subset: str
    models: str
    pickle: str
    download: str

    @property
    def name(self) -> str:
        return f"{self.source}/{self.subset}"

    @property
    def test(self) -> bool:
        return self.subset != "train"

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        return CAMERA_INTRINSICS if self.source == "camera" else REAL_INTRINSICS


#: The four splits in the reference's model order (S1) and frame order (S4/S5, then S6: REAL test first).
SPLITS = {
    "camera/train": Split("camera", "train", "train", "camera_train", "camera_train.zip (NOCS: CAMERA training)"),
    "camera/val": Split("camera", "val", "val", "camera_val", "camera_val25K.zip (NOCS: CAMERA validation)"),
    "real/train": Split("real", "train", "real_train", "real_train", "real_train.zip (NOCS: Real training)"),
    "real/test": Split("real", "test", "real_test", "real_test", "real_test.zip (NOCS: Real test)"),
}
_TRAIN_ORDER = ("camera/train", "real/train")
_TEST_ORDER = ("real/test", "camera/val")
_MESH_DOWNLOAD = "obj_models.zip (NOCS: object models)"
_RESULTS_DOWNLOAD = "SPD's deformnet_eval.zip (its nocs_results/ unpacked as results/nocs_results/)"


@dataclass
class ReferenceDraws:
    """Shared generators for a run that matches a seeded run of the reference scripts (see the module
    docstring); ``real_order``: per REAL mesh folder (``real_train``, ``real_test``), the model names in the
    order the reference globbed them (its pickle's key order), else this file system's ``glob`` order."""

    models: np.random.Generator
    ransac: np.random.Generator
    real_order: dict[str, list[str]] = field(default_factory=dict)


@dataclass
class BuildSummary:
    """What a build wrote and dropped: frames listed per split, report rows per (what, reason); wall seconds of
    the whole build and of its model (S1) and frame (S2-S6) stages, with the models and frames they did."""

    listed: dict[str, int]
    dropped: Counter
    report: Path
    seconds: float = 0.0
    stages: dict[str, tuple[int, float]] = field(default_factory=dict)


# ------------------------------------------------------------------------------------------------ S2 lists
def list_all(root: Path, split: Split) -> list[str] | None:
    """The reference's ``<subset>_list_all.txt`` lines of a split, or None when its folder is absent."""
    folder = root / split.source / split.subset
    if not folder.is_dir():
        return None
    subdirs = [p for p in os.listdir(folder) if (folder / p).is_dir()]
    if split.source == "camera":
        return [f"{split.subset}/{i // 10:05d}/{i % 10:04d}" for i in range(10 * len(subdirs))]
    lines = []
    for scene in sorted(subdirs):
        stems = sorted(p.name.split("_")[0] for p in (folder / scene).glob("*_color.png"))
        lines += [f"{split.subset}/{scene}/{s}" for s in stems]
    return lines


# ------------------------------------------------------------------------------------------------ S1 models
def model_jobs(root: Path, real_order: dict[str, list[str]] | None = None) -> list[tuple[str, str, Path, bool]]:
    """Every mesh in SPD's order: ``(split key, model name, mesh path, is_mug)``; CAMERA folders by synset then
    sorted name, REAL ``*.obj`` in ``real_order`` (else ``glob`` order when reproducing draws, sorted otherwise)."""
    models = root / "obj_models"
    jobs = []
    for key in ("camera/train", "camera/val"):
        for synset in CAMERA_SYNSETS:
            d = models / SPLITS[key].models / synset
            if d.is_dir():
                jobs += [(key, n, d / n / "model.obj", synset == MUG_SYNSET) for n in sorted(os.listdir(d))]
    for key in ("real/train", "real/test"):
        d = models / SPLITS[key].models
        if not d.is_dir():
            continue
        if real_order is not None and SPLITS[key].models in real_order:
            names = real_order[SPLITS[key].models]
        else:
            found = [Path(p).name.split(".")[0] for p in _glob(d, "*.obj")]
            names = found if real_order is not None else sorted(found)
        jobs += [(key, n, d / f"{n}.obj", "mug" in n) for n in names]
    return jobs


def _glob(d: Path, pattern: str) -> list[str]:
    import glob

    return glob.glob(os.path.join(str(d), pattern))


def _model(root: Path, job: tuple[str, str, Path, bool], rng: np.random.Generator, mug_frame: str) -> dict:
    """One mesh -> ``{"split", "name", "points" | "reason", "mug_meta"}``."""
    key, name, mesh, mug = job
    out: dict[str, Any] = {"split": key, "name": name}
    camera = key.startswith("camera")
    extents = None
    try:
        if not camera:
            txt = mesh.with_suffix(".txt")
            if not txt.is_file():
                out["reason"] = f"missing size file: {txt} (from {_MESH_DOWNLOAD})"
                return out
            extents = np.loadtxt(txt)
        pts, meta = model_points(mesh, rng, camera=camera, name=name, mug=mug, extents=extents, mug_frame=mug_frame)
    except (MeshError, ValueError, OSError) as e:
        out["reason"] = f"unreadable mesh: {e}"
        return out
    if camera and mug and name == BLACKLISTED_MUG:
        out["reason"] = "blacklisted mug model: SPD and DPDN leave it out (sampled first, as SPD does)"
        return out
    out["points"] = pts
    if meta is not None:
        out["mug_meta"] = [meta[0], meta[1]]
    return out


# ------------------------------------------------------------------------------------------------ S3 frames
@dataclass
class Parsed:
    """The kept instances of a frame (S3), in meta order, with their pixels."""

    class_ids: list[int]
    instance_ids: list[int]
    model_list: list[str]
    bboxes: np.ndarray  # (n, 4) int32 [y1, x1, y2, x2], exclusive max
    sizes: np.ndarray  # (n, 3) float32 NOCS extents
    pixels: list[np.ndarray]  # flat (row-major) pixel indices of each instance mask, ascending
    depths: list[np.ndarray]  # each instance's uint16 depth (mm) at those pixels
    coord: np.ndarray  # (480, 640, 3) uint8 RGB coord map
    depth: np.ndarray  # (480, 640) uint16 mm


class Drop(Exception):
    """A frame the build leaves out, with its reason."""


def _extents(root: Path, split: Split, info: list[str], cache: dict) -> np.ndarray:
    """The NOCS extents of a meta line's model (S3), read as the reference reads them (from ``root/obj_models``,
    not from beside a script); raises ``LookupError`` naming a missing or bad file. ``cache``: by model."""
    key = (split.subset, *info[2:])
    if key not in cache:
        if len(info) == 3:
            path = root / "obj_models" / f"real_{split.subset}" / f"{info[2]}.txt"
        else:
            path = root / "obj_models" / split.subset / info[2] / info[3] / "bbox.txt"
        try:
            arr = np.loadtxt(path)
            if len(info) == 3:
                cache[key] = (arr / (np.linalg.norm(arr) + 1e-10)).reshape(3)
            else:
                cache[key] = (arr[0, :] - arr[1, :]).reshape(3)
        except (OSError, ValueError, IndexError) as e:
            what = "missing" if not path.is_file() else f"unreadable ({type(e).__name__})"
            cache[key] = LookupError(f"{what} size file: {path} (from {_MESH_DOWNLOAD})")
    if isinstance(cache[key], LookupError):
        raise cache[key]
    return cache[key]


def parse_frame(root: Path, split: Split, rel: str, skipped: list, cache: dict) -> Parsed:
    """S3 of one frame; appends ``(instance id, reason)`` of every instance left out to ``skipped``; raises
    :class:`Drop` for a frame left out."""
    base = root / split.source / rel
    depth, mask, coord = _read_frame_images(base)
    flat = mask.ravel()
    pixels = _pixels_by_id(flat)
    if sum(len(v) for v in pixels.values()) == flat.size:  # no background pixel
        raise Drop(f"mask without background 255 (the reference asserts): {base}_mask.png")
    meta = _read_meta(base)
    out = Parsed([], [], [], np.zeros((0, 4), np.int32), np.zeros((0, 3), np.float32), [], [], coord, depth)
    boxes, sizes = [], []
    depth_flat, width = depth.ravel(), mask.shape[1]
    for inst_id, cls_id, info in meta:
        if cls_id == 0:
            skipped.append((inst_id, "distractor (class 0)"))
            continue
        if inst_id not in pixels:
            skipped.append((inst_id, "id not in the mask"))
            continue
        try:
            size = _extents(root, split, info, cache)
        except LookupError as e:
            skipped.append((inst_id, str(e)))
            continue
        model = info[2] if len(info) == 3 else info[3]
        if model == BLACKLISTED_MUG:
            skipped.append((inst_id, "blacklisted mug model"))
            continue
        idx = pixels[inst_id]
        cols = idx % width
        y1, y2, x1, x2 = idx[0] // width, idx[-1] // width + 1, cols.min(), cols.max() + 1
        if x2 - x1 > MAX_BOX[0] or y2 - y1 > MAX_BOX[1]:
            raise Drop(f"box over 600 x 440 px (a rendering error): instance {inst_id}, {x2 - x1} x {y2 - y1} px")
        z = np.take(depth_flat, idx)
        n_depth = int(np.count_nonzero(z))
        if n_depth < MIN_DEPTH_PIXELS:
            skipped.append((inst_id, f"fewer than {MIN_DEPTH_PIXELS} mask pixels with depth: {n_depth}"))
            continue
        out.class_ids.append(cls_id)
        out.instance_ids.append(inst_id)
        out.model_list.append(model)
        out.pixels.append(idx)
        out.depths.append(z)
        boxes.append([y1, x1, y2, x2])
        sizes.append(size)
    if not out.instance_ids:
        raise Drop("no instance left")
    out.bboxes = np.array(boxes, np.int32)
    out.sizes = np.array(sizes, np.float64).astype(np.float32)
    return out


def _read_frame_images(base: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A frame's depth, mask and RGB coord map (S3); raises :class:`Drop` for a missing or bad file."""
    missing = [s for s in FRAME_FILES if not os.path.exists(f"{base}{s}")]
    if missing:
        raise Drop(f"missing frame files: {', '.join(m.lstrip('_') for m in missing)}")
    try:
        depth = load_depth(f"{base}_depth.png")
        mask = load_mask(f"{base}_mask.png")
    except BadFrameError as e:
        raise Drop(f"bad frame file: {e.reason} {e.path}") from None
    coord = png.imread(f"{base}_coord.png", cv2.IMREAD_UNCHANGED, rgb=True)  # 8-bit RGB(A): OpenCV's, reversed
    if coord is not None and coord.ndim == 3 and coord.dtype == np.uint8 and coord.shape[2] == 4:
        coord = np.ascontiguousarray(coord[:, :, :3])
    if coord is None or coord.shape != (*mask.shape, 3) or coord.dtype != np.uint8:
        raise Drop(f"bad frame file: unreadable or mis-sized coord map {base}_coord.png")
    return depth, mask, coord


def _read_meta(base: Path) -> list[tuple[int, int, list[str]]]:
    """A frame's meta lines as ``(instance id, class id, fields)``, in file order; raises :class:`Drop`."""
    try:
        lines = [ln.split() for ln in open(f"{base}_meta.txt").read().splitlines() if ln.strip()]
        meta = [(int(x[0]), int(x[1]), x) for x in lines if len(x) in (3, 4)]
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise Drop(f"bad frame file: unreadable meta file {base}_meta.txt ({type(e).__name__})") from None
    if len(meta) != len(lines):
        raise Drop(f"bad frame file: {base}_meta.txt has lines of other than 3 or 4 fields")
    return meta


def _pixels_by_id(flat: np.ndarray) -> dict[int, np.ndarray]:
    """``id -> flat pixel indices`` of every non-background id of a flattened mask, ascending (the row-major
    order of ``np.nonzero(mask == id)``), from one stable sort instead of a pass over the image per id."""
    fg = np.flatnonzero(flat != MASK_BACKGROUND)
    ids = flat[fg]
    fg = fg[np.argsort(ids, kind="stable")]
    counts = np.bincount(ids, minlength=256)
    present = np.flatnonzero(counts)
    ends = np.cumsum(counts[present])
    return {int(i): fg[b - n : b] for i, n, b in zip(present, counts[present], ends)}


#: The reference's float32 decoding of an 8-bit coord value, minus 0.5, for x and y (``v / 255 - 0.5``) and for
#: z (``(1 - v / 255) - 0.5``), tabulated over the 256 values.
_COORD_XY = (np.arange(256, dtype=np.float32) / 255 - 0.5).astype(np.float64)
_COORD_Z = ((1 - np.arange(256, dtype=np.float32) / 255) - 0.5).astype(np.float64)


def _nocs_columns(coord: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``_nocs(coord, idx) - 0.5`` as ``(3, N)`` float64: the same float32 values, looked up per channel."""
    # np.take: a quarter of fancy indexing's time on rows of 3 bytes; then the channels as contiguous rows
    c = np.ascontiguousarray(np.take(coord.reshape(-1, 3), idx, axis=0).T)
    out = np.empty((3, len(idx)))
    np.take(_COORD_XY, c[0], out=out[0])
    np.take(_COORD_XY, c[1], out=out[1])
    np.take(_COORD_Z, c[2], out=out[2])
    return out


_OFFSETS: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]] = {}


def _pixel_offsets(shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Flat ``(u - cx, v - cy)`` of every pixel (CAMERA intrinsics) as float64, the values the reference's
    ``idxs[1] - cx`` / ``idxs[0] - cy`` take; made once a process."""
    if shape not in _OFFSETS:
        _, _, cx, cy = CAMERA_INTRINSICS
        h, w = shape
        _OFFSETS[shape] = (np.tile(np.arange(w) - cx, h), np.repeat(np.arange(h) - cy, w))
    return _OFFSETS[shape]


def _nocs(coord: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The reference's coord decoding at flat pixels: RGB / 255 in float32, z -> 1 - z -> ``(N, 3)``."""
    c = np.take(coord.reshape(-1, 3), idx, axis=0).astype(np.float32) / 255
    c[:, 2] = 1 - c[:, 2]
    return c  # in [0, 1] by construction: the reference's clip changes nothing


# ------------------------------------------------------------------------------------------------ S4-S6 labels
def camera_train_label(p: Parsed, rng: np.random.Generator) -> dict:
    """S4: RANSAC + Umeyama per instance; raises :class:`Drop` when a fit fails (the reference drops the frame
    on an exception and crashes on an inlier ratio below 0.1)."""
    n = len(p.instance_ids)
    scales, rots, trans = np.zeros(n), np.zeros((n, 3, 3)), np.zeros((n, 3))
    fx, fy, _, _ = CAMERA_INTRINSICS
    col_cx, row_cy = _pixel_offsets(p.depth.shape)
    for i, (idx, z) in enumerate(zip(p.pixels, p.depths)):
        if not z.all():
            keep = z > 0
            idx, z = idx[keep], z[keep]
        # (3, N) mm: the reference's back-projection (u - cx) z / fx, (v - cy) z / fy, z of integer pixels
        target = np.empty((3, len(idx)))
        target[2] = z
        np.take(col_cx, idx, out=target[0])
        np.take(row_cy, idx, out=target[1])
        target[:2] *= target[2]
        target[0] /= fx
        target[1] /= fy
        try:
            s, rot, t = fit_columns(_nocs_columns(p.coord, idx), target, rng)
        except (AlignmentError, cv2.error) as e:
            raise Drop(f"similarity fit failed: instance {p.instance_ids[i]}, {e}") from None
        scales[i], rots[i], trans[i] = s / 1000.0, rot, t / 1000.0
    return _train_label(p, scales, rots, trans)


def real_train_label(p: Parsed, scale_factors: dict[str, np.floating]) -> dict:
    """S5: PnP of the scaled NOCS points at every mask pixel (no depth), REAL intrinsics, no distortion."""
    fx, fy, cx, cy = REAL_INTRINSICS
    intr = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    n = len(p.instance_ids)
    scales, rots, trans = np.zeros(n), np.zeros((n, 3, 3)), np.zeros((n, 3))
    width = p.depth.shape[1]
    for i, idx in enumerate(p.pixels):
        s = scale_factors.get(p.model_list[i])
        if s is None:
            raise Drop(f"missing size file: obj_models/real_train/{p.model_list[i]}_norm.txt (from {_MESH_DOWNLOAD})")
        rows, cols = np.divmod(idx, width)
        obj = (s * (_nocs(p.coord, idx) - 0.5))[:, :, None]
        img = np.array([cols, rows]).transpose()[:, :, None].astype(float)
        try:
            ok, rvec, tvec = cv2.solvePnP(obj, img, intr, np.zeros((4, 1)))
        except cv2.error as e:
            raise Drop(f"PnP failed: instance {p.instance_ids[i]}, {str(e).strip().splitlines()[-1]}") from None
        if not ok:
            raise Drop(f"PnP failed: instance {p.instance_ids[i]}, solvePnP found no pose")
        scales[i], rots[i], trans[i] = s, cv2.Rodrigues(rvec)[0], np.squeeze(tvec)
    return _train_label(p, scales, rots, trans)


def _train_label(p: Parsed, scales: np.ndarray, rots: np.ndarray, trans: np.ndarray) -> dict:
    """The reference's training label dict, its keys in its order and its dtypes."""
    return {
        "class_ids": p.class_ids,
        "bboxes": p.bboxes,
        "scales": scales.astype(np.float32),
        "sizes": p.sizes,
        "rotations": rots.astype(np.float32),
        "translations": trans.astype(np.float32),
        "instance_ids": p.instance_ids,
        "model_list": p.model_list,
    }


def results_file(root: Path, split: Split, rel: str) -> Path:
    """SPD's NOCS results pickle of a test frame (``results/nocs_results/{val,real_test}/...``)."""
    a, b = rel.split("/")[-2:]
    if split.source == "camera":
        return root / "results" / "nocs_results" / "val" / f"results_val_{a}_{b}.pkl"
    return root / "results" / "nocs_results" / "real_test" / f"results_test_{a}_{b}.pkl"


def test_label(root: Path, split: Split, rel: str, p: Parsed, model_sizes: dict[str, np.ndarray]) -> dict:
    """S6: each instance matched to the first NOCS-results GT of its class within an L1 box distance of 5."""
    path = results_file(root, split, rel)
    try:
        with open(path, "rb") as f:
            nocs = pickle.load(f)
        gt_cls, gt_box, gt_srt, gt_hv = (
            nocs[k] for k in ("gt_class_ids", "gt_bboxes", "gt_RTs", "gt_handle_visibility")
        )
    except (OSError, pickle.UnpicklingError, EOFError, KeyError) as e:
        raise Drop(f"no NOCS results: {path} ({type(e).__name__}; from {_RESULTS_DOWNLOAD})") from None
    matched: list[int] = []
    for i, inst in enumerate(p.instance_ids):
        j = next(
            (j for j in range(len(gt_cls)) if gt_cls[j] == p.class_ids[i] and np.sum(np.abs(p.bboxes[i] - gt_box[j])) <= MATCH_L1),
            -1,
        )  # fmt: skip
        if j < 0 or j in matched:
            raise Drop(f"no unique NOCS-results match: instance {inst}, {'none' if j < 0 else 'a duplicate'} in {path}")
        matched.append(j)
    n = len(matched)
    sizes, poses = np.zeros((n, 3)), np.zeros((n, 4, 4))
    scales, rots, trans = np.zeros(n), np.zeros((n, 3, 3)), np.zeros((n, 3))
    for i, j in enumerate(matched):
        if p.model_list[i] not in model_sizes:
            raise Drop(f"model without points: {p.model_list[i]} (its report row says why)")
        sizes[i] = model_sizes[p.model_list[i]]
        srt = gt_srt[j]
        s = np.cbrt(np.linalg.det(srt[:3, :3]))
        rot = srt[:3, :3] / s
        scales[i], rots[i], trans[i] = s, rot, srt[:3, 3]
        pose = np.identity(4, dtype=np.float32)
        pose[:3, :3] = s * rot
        pose[:3, 3] = srt[:3, 3]
        poses[i] = pose
    return {
        "class_ids": np.array(p.class_ids),
        "bboxes": p.bboxes,
        "instance_ids": p.instance_ids,
        "model_list": p.model_list,
        "sizes": sizes,
        "scales": scales.astype(np.float32),
        "rotations": rots.astype(np.float32),
        "translations": trans.astype(np.float32),
        "poses": poses.astype(np.float32),
        "handle_visibility": gt_hv[matched],
    }


# ------------------------------------------------------------------------------------------------ one frame
def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _file_sha(path: Path) -> str | None:
    try:
        return _sha(path.read_bytes())
    except OSError:
        return None


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def frame_rng(seed: int, stage: int, name: str) -> np.random.Generator:
    """The generator of one frame or model in the default (seeded, order-free) mode."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stage, zlib.crc32(name.encode()))))


def label_frame(ctx: dict, key: str, rel: str, rng: np.random.Generator | None) -> dict:
    """Parse and label one frame, write its label (if allowed); returns its journal entry."""
    root, split = ctx["root"], SPLITS[key]
    frame = f"{split.source}/{rel}"
    entry: dict[str, Any] = {"f": frame, "s": "ok", "i": []}
    try:
        p = parse_frame(root, split, rel, entry["i"], ctx["cache"])
        if split.test:
            label = test_label(root, split, rel, p, ctx["model_sizes"])
        elif split.source == "camera":
            label = camera_train_label(p, rng if rng is not None else frame_rng(ctx["seed"], 2, frame))
        else:
            label = real_train_label(p, ctx["scale_factors"])
    except Drop as e:
        entry.update(s="dropped", r=str(e))
        return entry
    data = pickle.dumps(label)
    sha = _sha(data)
    path = root / split.source / f"{rel}_label.pkl"
    old = _file_sha(path)
    if old is not None and old != sha and old != ctx["owned"].get(frame):
        entry.update(s="kept", r=f"existing label not written by this command: kept {path}")
        return entry
    if old != sha:
        _write_atomic(path, data)
    entry["h"] = sha
    return entry


_CTX: dict = {}


def _init(ctx: dict) -> None:
    _CTX.clear()
    _CTX.update(ctx)
    png.reuse_freed_buffers()  # a frame's buffers reused, not faulted in again (a third of a frame's time here)


def _frame_task(task: tuple[str, str]) -> dict:
    return label_frame(_CTX, task[0], task[1], None)


def _model_task(job: tuple[str, str, Path, bool]) -> dict:
    rng = frame_rng(_CTX["seed"], 1, f"{job[0]}/{job[1]}")
    return _model(_CTX["root"], job, rng, _CTX["mug_frame"])


# ------------------------------------------------------------------------------------------------ the build
def _spelling(root: Path, log) -> None:
    """Accept the ``CAMERA/`` and ``Real/`` spellings of the NOCS README: link ``camera``/``real`` to them."""
    for lower, upper in (("camera", "CAMERA"), ("real", "Real")):
        if not (root / lower).exists() and (root / upper).is_dir():
            (root / lower).symlink_to(upper, target_is_directory=True)
            log(f"{root / lower} -> {upper} (the readers read the lower-case names)")


def _outputs(splits: list[Split], test_labels: bool) -> list[str]:
    names = [f"obj_models/{s.pickle}.pkl" for s in SPLITS.values()] + ["obj_models/mug_meta.pkl", REPORT]
    names += [f"{s.name}_list_all.txt" for s in SPLITS.values()]
    names += [f"{s.name}_list.txt" for s in splits if not s.test or test_labels]
    return names


def _check_outputs(root: Path, names: list[str], owned: dict[str, str]) -> None:
    foreign = [n for n in names if (root / n).exists() and _file_sha(root / n) != owned.get(n)]
    if foreign:
        raise BuildError(
            f"{root / foreign[0]} exists and was not written by `prepare --build`"
            + (f" (nor {len(foreign) - 1} more: {', '.join(foreign[1:4])}{' ...' if len(foreign) > 4 else ''})" if len(foreign) > 1 else "")
            + "; agpose never overwrites a file it did not write: move it away (or delete it) and rerun"
        )  # fmt: skip


def _read_journals(state: Path) -> tuple[dict[str, dict], dict[str, dict]]:
    """Finished frames and models of earlier runs (every shard): frame -> entry, ``split/name`` -> entry."""
    frames: dict[str, dict] = {}
    for path in sorted(state.glob("journal-*.jsonl")):
        for line in path.read_text().splitlines():
            try:
                e = json.loads(line)
            except ValueError:  # a line cut by a kill
                continue
            frames[e["f"]] = e
    models: dict[str, dict] = {}
    for path in sorted(state.glob("models-*.pkl")):
        with open(path, "rb") as f:
            for e in pickle.load(f):
                models[f"{e['split']}/{e['name']}"] = e
    return frames, models


@contextlib.contextmanager
def _workers(workers: int, n_tasks: int, ctx: dict):
    """A pool of ``workers`` processes set up with ``ctx`` (None: one worker or one task, run in this process),
    open for every batch of one stage: the workers start, and warm up, once."""
    if workers <= 1 or n_tasks < 2:
        _init(ctx)
        yield None
        return
    import multiprocessing as mp

    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    with mp.get_context(method).Pool(workers, initializer=_init, initargs=(ctx,)) as pool:
        yield pool


def _run(tasks: list, fn, pool, workers: int, desc: str, unit: str, progress: bool) -> Iterator[dict]:
    """``fn`` of every task, in any order, by the ``workers`` processes of ``pool`` (None: in this process),
    with a progress bar. Chunks of at most 8 tasks: a short tail, where one worker ends its last chunk alone."""
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), desc=desc, unit=unit, disable=not progress or not tasks, dynamic_ncols=True)
    try:
        if pool is None:
            for t in tasks:
                yield fn(t)
                bar.update()
        else:
            chunk = max(1, min(8, len(tasks) // (8 * workers)))
            for out in pool.imap_unordered(fn, tasks, chunksize=chunk):
                yield out
                bar.update()
    finally:
        bar.close()


def build(
    root: str | os.PathLike,
    *,
    workers: int | None = None,
    shard: tuple[int, int] | None = None,
    merge: bool = False,
    test_labels: bool = False,
    mug_frame: str = "spd",
    seed: int = 0,
    draws: ReferenceDraws | None = None,
    progress: bool = True,
    log=print,
) -> BuildSummary | None:
    """Build the preprocessed NOCS tree in ``root`` from the downloads unpacked there (module docstring).

    ``workers``: processes (default: the cores); ``shard=(K, N)``: this run's share (no merge: returns None);
    ``merge``: only merge finished shards (an error names what is unfinished); ``test_labels``: S6 too;
    ``mug_frame``: ``"spd"`` (the released pairing) or ``"nocs"``; ``draws``: reproduce a seeded reference
    run (one process, no shard). Raises :class:`BuildError` for bad input.
    """
    t0 = time.time()
    root = Path(root)
    _check_args(root, shard, draws, workers, mug_frame)
    workers = (os.cpu_count() or 1) if workers is None else max(1, int(workers))
    k, n_shards = shard if shard is not None else (0, 1)
    _spelling(root, log)
    state, owned_outputs = _open_state(root, _settings(seed, mug_frame, draws))
    lists = _find_lists(root, log)
    active = [SPLITS[k] for k in (*_TRAIN_ORDER, *(_TEST_ORDER if test_labels else ())) if k in lists]
    outputs = _outputs(active, test_labels)
    _check_outputs(root, outputs, owned_outputs)
    if not (root / "obj_models").is_dir():
        raise BuildError(f"{root / 'obj_models'} not found: unpack {_MESH_DOWNLOAD} there")
    done_frames, done_models = ({}, {}) if draws is not None else _read_journals(state)
    ctx: dict[str, Any] = {"root": root, "seed": int(seed), "mug_frame": mug_frame, "cache": {}, "workers": workers}
    ctx["progress"], ctx["state"], ctx["shard"] = progress, state, (k, n_shards)

    # S1: the models (this shard's share; every test model when the test labels need their sizes)
    jobs = model_jobs(root, draws.real_order if draws is not None else None)
    t_models = time.perf_counter()
    results = [] if merge else _model_stage(ctx, jobs, done_models, draws, test_labels)
    model_results = {f"{e['split']}/{e['name']}": e for e in [*done_models.values(), *results]}
    stages = {"models": (len(results), time.perf_counter() - t_models)}
    _frame_context(ctx, root, model_results, done_frames)

    # S3-S6: the frames, in list order
    tasks = [(key, rel) for key in (s.name for s in active) for rel in lists[key]]
    t_frames = time.perf_counter()
    entries = {} if merge else _frame_stage(ctx, tasks, active, done_frames, draws, stages)
    stages["frames"] = (len(entries), time.perf_counter() - t_frames)
    if shard is not None and not merge:
        log(f"shard {k + 1}/{n_shards} done ({len(entries)} frames labelled now); merge with --build --merge")
        return None

    # merge: every frame and model must be finished
    frames = {**done_frames, **entries} if draws is None else entries
    _check_finished(tasks, frames, jobs, model_results)
    summary = _write_outputs(root, state, jobs, model_results, lists, active, frames, outputs, owned_outputs, log)
    summary.seconds, summary.stages = time.time() - t0, stages
    return summary


def _check_finished(tasks: list, frames: dict[str, dict], jobs: list, models: dict[str, dict]) -> None:
    """Before the merge: every frame and model must be finished, else a :class:`BuildError` names the first."""
    unfinished = [f"{SPLITS[key].source}/{rel}" for key, rel in tasks if f"{SPLITS[key].source}/{rel}" not in frames]
    no_model = [f"{j[0]}/{j[1]}" for j in jobs if f"{j[0]}/{j[1]}" not in models]
    if unfinished or no_model:
        raise BuildError(
            f"{len(unfinished)} frames and {len(no_model)} models are not built yet (first: "
            f"{(unfinished or no_model)[0]}): run the missing shards (`--build --shard K/N`) before --merge"
        )


def _check_args(root: Path, shard, draws, workers, mug_frame: str) -> None:
    if mug_frame not in MUG_FRAMES:
        raise BuildError(f"--mug-frame must be one of {MUG_FRAMES}, got {mug_frame!r}")
    if not root.is_dir():
        raise BuildError(f"data root {root} does not exist: unpack the NOCS downloads there (README, 'Data')")
    if shard is not None and not (shard[1] >= 1 and 0 <= shard[0] < shard[1]):
        raise BuildError(f"--shard K/N needs 1 <= K <= N, got {shard[0] + 1}/{shard[1]}")
    if draws is not None and (shard is not None or (workers or 1) > 1):
        raise BuildError("reproducing the reference's draws runs in one process: no workers, no shard")


def _settings(seed: int, mug_frame: str, draws: ReferenceDraws | None) -> dict:
    """The settings a resumed or merging run must share with the runs before it."""
    return {
        "version": BUILD_VERSION,
        "seed": int(seed),
        "mug_frame": mug_frame,
        "reference_draws": draws is not None,
    }


def _open_state(root: Path, settings: dict) -> tuple[Path, dict[str, str]]:
    """The state folder (settings checked against an earlier run's) and the outputs this command wrote."""
    state = root / STATE_DIR
    state.mkdir(exist_ok=True)
    settings_file = state / "settings.json"
    if settings_file.is_file():
        old = json.loads(settings_file.read_text())
        if old != settings:
            raise BuildError(
                f"{settings_file} holds an earlier build's settings {old}, this run's are {settings}: rerun with "
                f"the same, or delete {state} to start over"
            )
    else:
        settings_file.write_text(json.dumps(settings, indent=2))
    owned_file = state / "outputs.json"
    return state, (json.loads(owned_file.read_text()) if owned_file.is_file() else {})


def _find_lists(root: Path, log) -> dict[str, list[str]]:
    """S2 of every split found; a missing split is named with its download."""
    lists: dict[str, list[str]] = {}
    for key, split in SPLITS.items():
        lines = list_all(root, split)
        if lines is None:
            log(f"{root / split.name}: not found, skipped (its frames come from {split.download})")
        else:
            lists[key] = lines
    if not lists:
        raise BuildError(
            f"{root} holds none of camera/train, camera/val, real/train, real/test: unpack the NOCS zips there"
        )
    return lists


def _model_stage(ctx: dict, jobs: list, done: dict[str, dict], draws: ReferenceDraws | None, test: bool) -> list[dict]:
    """S1 of this run's models (its shard's share, and every test model when test labels need their sizes);
    a sharded run's results are kept in the state folder for the merge."""
    if draws is not None:
        from tqdm import tqdm

        return [_model(ctx["root"], j, draws.models, ctx["mug_frame"]) for j in tqdm(jobs, desc="models", unit="model", disable=not ctx["progress"])]  # fmt: skip
    k, n_shards = ctx["shard"]
    share = [j for i, j in enumerate(jobs) if i % n_shards == k or (test and SPLITS[j[0]].test)]
    todo = [j for j in share if f"{j[0]}/{j[1]}" not in done]
    results = [done[f"{j[0]}/{j[1]}"] for j in share if f"{j[0]}/{j[1]}" in done]
    with _workers(ctx["workers"], len(todo), ctx) as pool:
        results += list(_run(todo, _model_task, pool, ctx["workers"], "models", "model", ctx["progress"]))
    if todo:
        path = ctx["state"] / f"models-{k + 1}of{n_shards}.pkl"
        with open(path.with_suffix(".tmp"), "wb") as f:
            pickle.dump(results, f)
        os.replace(path.with_suffix(".tmp"), path)
    return results


def _frame_context(ctx: dict, root: Path, models: dict[str, dict], done_frames: dict[str, dict]) -> None:
    """What the frames need besides their files: the test models' sizes (S6), REAL scales (S5), own labels."""
    ctx["model_sizes"] = {
        e["name"]: 2 * np.amax(np.abs(e["points"]), axis=0)
        for e in models.values()
        if "points" in e and SPLITS[e["split"]].test
    }
    ctx["scale_factors"] = {
        p.name.split(".")[0]: np.linalg.norm(np.loadtxt(p))  # np.float64: float64 PnP points, as the reference
        for p in sorted((root / "obj_models" / "real_train").glob("*_norm.txt"))
    }
    ctx["owned"] = {f: e["h"] for f, e in done_frames.items() if "h" in e}


def _frame_stage(
    ctx: dict, tasks: list, active: list[Split], done: dict[str, dict], draws: ReferenceDraws | None, stages: dict
) -> dict[str, dict]:
    """S3-S6 of this run's frames (its shard's share, less those finished before), journaled as they end."""
    entries: dict[str, dict] = {}
    if draws is not None:
        from tqdm import tqdm

        _init(ctx)
        for key, rel in tqdm(tasks, desc="frames", unit="frame", disable=not ctx["progress"]):
            e = label_frame(ctx, key, rel, draws.ransac if key == "camera/train" else None)
            entries[e["f"]] = e
        return entries
    k, n_shards = ctx["shard"]
    todo = [
        t for i, t in enumerate(tasks)
        if i % n_shards == k and not _finished(ctx["root"], done.get(f"{SPLITS[t[0]].source}/{t[1]}"))
    ]  # fmt: skip
    journal_path = ctx["state"] / f"journal-{k + 1}of{n_shards}.jsonl"
    t_split = time.perf_counter()  # the first split's time includes the pool's start
    with open(journal_path, "a") as journal, _workers(ctx["workers"], len(todo), ctx) as pool:
        for split in active:  # one pool for all; a bar and a rate in the stages a split
            todo_split = [t for t in todo if t[0] == split.name]
            bar = (f"frames {split.name}", "frame", ctx["progress"])
            for e in _run(todo_split, _frame_task, pool, ctx["workers"], *bar):
                journal.write(json.dumps(e) + "\n")
                journal.flush()
                entries[e["f"]] = e
            stages[f"frames {split.name}"] = (len(todo_split), time.perf_counter() - t_split)
            t_split = time.perf_counter()
    return entries


def _finished(root: Path, entry: dict | None) -> bool:
    """A journaled frame that needs no work: dropped or kept, or labelled with its label file as written."""
    if entry is None:
        return False
    if entry["s"] != "ok":
        return True
    return _file_sha(root / f"{entry['f']}_label.pkl") == entry.get("h")


def _canonical(a: np.ndarray) -> np.ndarray:
    """A float64 array rebuilt in this process: one that came through a pickle (a worker, the state folder) carries
    its own dtype object, which pickles into other bytes than the shared one (the values are the same)."""
    return np.frombuffer(np.asarray(a, np.float64).tobytes(), np.float64).reshape(np.shape(a)).copy()


def _write_outputs(
    root: Path,
    state: Path,
    jobs: list,
    models: dict[str, dict],
    lists: dict[str, list[str]],
    active: list[Split],
    frames: dict[str, dict],
    outputs: list[str],
    owned: dict[str, str],
    log,
) -> BuildSummary:
    """The merge: model pickles, lists, the report; records what it wrote in ``outputs.json``."""
    rows: list[tuple[str, str, str, str]] = []
    files = _model_files(root, jobs, models, rows)
    listed = _list_files(lists, active, frames, rows, files)
    report = "frame\tinstance\twhat\treason\n" + "".join("\t".join(r) + "\n" for r in rows)
    files[REPORT] = report.encode()
    for name, data in files.items():
        if name in outputs:
            path = root / name
            path.parent.mkdir(parents=True, exist_ok=True)
            sha = _sha(data)
            if _file_sha(path) != sha:
                _write_atomic(path, data)
            owned[name] = sha
    (state / "outputs.json").write_text(json.dumps(owned, indent=1, sort_keys=True))
    dropped = Counter((what, reason.split(": ")[0]) for _, _, what, reason in rows)
    log(f"built {root}: " + ", ".join(f"{k}_list.txt {v} frames" for k, v in listed.items()))
    for (what, kind), count in sorted(dropped.items()):
        log(f"  {count:6d}  {what}: {kind}")
    log(f"  every row: {root / REPORT}")
    return BuildSummary(listed, dropped, root / REPORT)


def _model_files(root: Path, jobs: list, models: dict[str, dict], rows: list) -> dict[str, bytes]:
    """The model pickles of every split and ``mug_meta.pkl``; appends a report row per model skipped."""
    files: dict[str, bytes] = {}
    mug_meta: dict[str, list] = {}
    for split in SPLITS.values():
        pts = {}
        for key, name, mesh, _ in jobs:
            if key != split.name:
                continue
            e = models[f"{key}/{name}"]
            if "points" in e:
                pts[name] = _canonical(e["points"])
                if "mug_meta" in e:
                    mug_meta[name] = [_canonical(e["mug_meta"][0]), np.float64(e["mug_meta"][1])]
            else:
                rows.append((str(mesh.relative_to(root)), "-", "model skipped", e["reason"]))
        files[f"obj_models/{split.pickle}.pkl"] = pickle.dumps(pts)
    files["obj_models/mug_meta.pkl"] = pickle.dumps(mug_meta)
    return files


def _list_files(
    lists: dict[str, list[str]], active: list[Split], frames: dict[str, dict], rows: list, files: dict[str, bytes]
) -> dict[str, int]:
    """Adds the ``_list_all.txt`` and ``_list.txt`` files to ``files`` and a report row per instance skipped,
    frame dropped and label kept; returns the frames listed per split."""
    listed: dict[str, int] = {}
    for key, lines in lists.items():
        files[f"{key}_list_all.txt"] = "".join(f"{ln}\n" for ln in lines).encode()
    for split in active:
        kept = []
        for rel in lists[split.name]:
            e = frames[f"{split.source}/{rel}"]
            for inst, reason in e["i"]:
                rows.append((e["f"], str(inst), "instance skipped", reason))
            if e["s"] == "dropped":
                rows.append((e["f"], "-", "frame dropped", e["r"]))
            else:
                kept.append(rel)
                if e["s"] == "kept":
                    rows.append((e["f"], "-", "label kept", e["r"]))
        files[f"{split.name}_list.txt"] = "".join(f"{ln}\n" for ln in kept).encode()
        listed[split.name] = len(kept)
    return listed


def parse_shard(text: str) -> tuple[int, int]:
    """``"K/N"`` (1-based K) -> ``(K - 1, N)``."""
    try:
        a, b = (int(x) for x in text.split("/"))
    except ValueError:
        raise BuildError(f"--shard takes K/N (e.g. 3/8), got {text!r}") from None
    return a - 1, b


if __name__ == "__main__":  # pragma: no cover
    sys.exit("run it as `python -m agpose.data.prepare ROOT --build`")
