"""Readers of scenes in the BOP layout (``data=bop``; the BOP toolkit's ``docs/bop_datasets_format.md``): your
own objects, rendered with BlenderProc or converted from a BOP dataset.

The tree (``layout: agpose.data.bop.BOPLayout`` in ``conf/data/bop.yaml``; the folder names are
``layout_options``)::

    models/models_info.json, models/obj_OOOOOO.ply     meshes in millimetres (ASCII or binary PLY)
    <split>/<scene>/scene_camera.json                   per image: cam_K (row-wise), depth_scale (x -> mm)
    <split>/<scene>/scene_gt.json                       per image: obj_id, cam_R_m2c (row-wise), cam_t_m2c (mm)
    <split>/<scene>/scene_gt_info.json                  per image: bbox_visib (x, y, w, h), visib_fract, ...
    <split>/<scene>/rgb/IIIIII.png, depth/IIIIII.png, mask_visib/IIIIII_GGGGGG.png
    categories.yaml                                     obj_id -> category (of the dataset's category set)

What a NOCS label is, read from BOP: a model is normalised as the NOCS models are (centred on its tight box,
the box diagonal 1: ``p_nocs = (p_mm - c) / d``), so an instance's NOCS pose is ``R = cam_R_m2c``,
``t = (R c + cam_t_m2c) / 1000``, scale ``d / 1000`` m and metric size the box extents / 1000; its model points
are 1,024 farthest points of 3,072 area-weighted samples of the mesh (seeded by the object id). Training draws
one instance among those with ``visib_fract >= min_visib_fract`` and a category; its crop is the square window
of its ``bbox_visib``, its pixels those of its visible mask. Test frames take the annotated instances as the
detections (score 1), as HouseCat6D's labels are, or with ``layout_options.detections`` a BOP results file of 2D
detections (``scene_id``, ``image_id``, ``category_id`` = object id, ``score``, ``segmentation`` as COCO RLE, the
compressed string or the run list: :func:`rle_decode`); each is kept with more than ``min_pixels`` valid pixels.
The ground truth is every annotation of the image.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import yaml

from agpose.data import depth as dp
from agpose.data import preprocess as pp
from agpose.data.datasets import DATASETS, DataConfig, data_config_node, reader_options
from agpose.data.layout import Check, Layout, Report, problems_line, spread
from agpose.data.meshes import farthest_points, sample_surface
from agpose.data.reader import (
    BadFrameError,
    DataError,
    Detections,
    ReaderOptions,
    TestFrame,
    TestReader,
    TrainReader,
    load_color,
    load_depth,
    load_mask,
    window_of,
)
from agpose.geometry import AXIS_NAMES, CATEGORY_SETS, rotation_group

__all__ = [
    "BOPLayout",
    "BOPTestDataset",
    "BOPTrainDataset",
    "CATEGORIES_FILE",
    "FIX",
    "Categories",
    "Model",
    "check_symmetries",
    "load_ply",
    "read_categories",
    "read_detections",
    "rle_counts",
    "rle_decode",
]

log = logging.getLogger(__name__)

#: the file of a BOP root that maps object ids to categories
CATEGORIES_FILE = "categories.yaml"
OPTIONS_OF = "bop"
PREPARE_HINT = "check the data root with `python -m agpose.data.prepare ROOT --dataset bop`"
#: the fix of a bad file of a BOP tree
FIX = "re-create the file from the BOP dataset (or regenerate the synthetic tree)"
MODEL_POINTS = 1024


# ------------------------------------------------------------------------------------------- files
def read_json(path: Path, what: str) -> Any:
    """A JSON file of the tree; :class:`DataError` naming it when missing or unreadable."""
    if not path.is_file():
        raise DataError(f"missing {what}: {path}; {PREPARE_HINT}.")
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise DataError(f"unreadable {what} {path} ({err}); {FIX}.") from None


_PLY_TYPES = {
    "char": "i1", "uchar": "u1", "short": "i2", "ushort": "u2", "int": "i4", "uint": "u4", "float": "f4",
    "double": "f8", "int8": "i1", "uint8": "u1", "int16": "i2", "uint16": "u2", "int32": "i4", "uint32": "u4",
    "float32": "f4", "float64": "f8",
}  # fmt: skip


def _ply_header(data: bytes, path: Path) -> tuple[str, list[tuple[str, int, list[tuple[str, ...]]]], int]:
    """The format, the elements ``(name, count, properties)`` and the byte offset of the body."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise DataError(f"{path}: not a PLY file (no 'ply' ... 'end_header'); {FIX}.")
    fmt, elements = "", list[tuple[str, int, list[tuple[str, ...]]]]()
    for line in data[:end].decode("ascii", "replace").splitlines()[1:]:
        words = line.split()
        if words[:1] == ["format"]:
            fmt = words[1]
        elif words[:1] == ["element"]:
            elements.append((words[1], int(words[2]), []))
        elif words[:1] == ["property"] and elements:
            elements[-1][2].append(tuple(words[1:]))
    return fmt, elements, data.index(b"\n", end) + 1


def load_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(V, 3)`` float64 (the file's units) and triangles ``(F, 3)`` int64 of a PLY mesh (ASCII or
    binary little-endian; polygons fanned into triangles); :class:`DataError` naming the file otherwise."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise DataError(f"missing object model: {path} ({err.strerror}); {FIX}.") from None
    fmt, elements, offset = _ply_header(data, path)
    if fmt not in ("ascii", "binary_little_endian"):
        raise DataError(f"{path}: PLY format {fmt!r}; agpose reads ascii and binary_little_endian. {FIX}.")
    tokens = data[offset:].split() if fmt == "ascii" else None
    pos, verts, faces = 0, np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    for name, count, props in elements:
        if fmt == "ascii":
            assert tokens is not None
            table, pos = _ascii_element(tokens, pos, count, props)
        else:
            table, offset = _binary_element(data, offset, count, props)
        if name == "vertex":
            verts = np.stack([np.asarray(table[k], np.float64) for k in ("x", "y", "z")], axis=1)
        elif name == "face":
            faces = np.asarray(
                [(p[0], p[j], p[j + 1]) for p in table["vertex_indices"] for j in range(1, len(p) - 1)], np.int64
            ).reshape(-1, 3)
    if len(faces) == 0 or faces.min() < 0 or faces.max() >= len(verts):
        raise DataError(f"{path}: {len(verts)} vertices and {len(faces)} triangles (indices outside them); {FIX}.")
    return verts, faces


def _ascii_element(tokens: list[bytes], pos: int, count: int, props: list[tuple[str, ...]]):
    table: dict[str, list] = {p[-1]: [] for p in props}
    for _ in range(count):
        for p in props:
            if p[0] == "list":
                n = int(tokens[pos])
                table[p[-1]].append([int(t) for t in tokens[pos + 1 : pos + 1 + n]])
                pos += 1 + n
            else:
                table[p[-1]].append(float(tokens[pos]))
                pos += 1
    return table, pos


def _binary_element(data: bytes, offset: int, count: int, props: list[tuple[str, ...]]):
    if not any(p[0] == "list" for p in props):
        dtype = np.dtype([(p[-1], "<" + _PLY_TYPES[p[0]]) for p in props])
        rows = np.frombuffer(data, dtype, count, offset)
        return {p[-1]: rows[p[-1]] for p in props}, offset + count * dtype.itemsize
    table: dict[str, list] = {p[-1]: [] for p in props}
    for _ in range(count):
        for p in props:
            if p[0] == "list":
                nt, it = np.dtype("<" + _PLY_TYPES[p[1]]), np.dtype("<" + _PLY_TYPES[p[2]])
                n = int(np.frombuffer(data, nt, 1, offset)[0])
                table[p[-1]].append(np.frombuffer(data, it, n, offset + nt.itemsize).tolist())
                offset += nt.itemsize + n * it.itemsize
            else:
                t = np.dtype("<" + _PLY_TYPES[p[0]])
                table[p[-1]].append(float(np.frombuffer(data, t, 1, offset)[0]))
                offset += t.itemsize
    return table, offset


@dataclass(frozen=True)
class Model:
    """An object model read as NOCS: ``points (1024, 3)`` float32 in the unit-diagonal box frame, the box
    ``centre`` (3,) and ``diagonal`` in millimetres, and the box ``extents`` (3,) in millimetres."""

    points: np.ndarray
    centre: np.ndarray
    diagonal: float
    extents: np.ndarray


def read_model(path: Path, obj_id: int, n: int = MODEL_POINTS) -> Model:
    """:class:`Model` of ``models/obj_<obj_id>.ply``: ``n`` farthest of ``3 n`` area-weighted samples, drawn
    from ``default_rng(obj_id)`` (the same points in every process)."""
    verts, faces = load_ply(path)
    lo, hi = verts.min(0), verts.max(0)
    centre, extents = (lo + hi) / 2, hi - lo
    diagonal = float(np.linalg.norm(extents))
    if diagonal <= 0:
        raise DataError(f"{path}: the mesh has an empty box; {FIX}.")
    dense = sample_surface(verts, faces, 3 * n, np.random.default_rng(obj_id))
    pts = (dense[farthest_points(dense, n)] - centre) / diagonal
    return Model(pts.astype(np.float32), centre, diagonal, extents)


@dataclass(frozen=True)
class Categories:
    """``categories.yaml`` of a BOP root: each object id's 0-based category in ``category_set``."""

    path: Path
    category_set: str
    of_object: dict[int, int]


def read_categories(root: Path, category_set: str, name: str = CATEGORIES_FILE) -> Categories:
    """``root/name`` (``objects: {obj_id: category}``), checked against ``category_set``'s categories."""
    path = root / name
    known = CATEGORY_SETS[category_set].categories
    fix = f"write it as `objects: {{1: {known[0]}, 2: ...}}` with categories of {', '.join(known)}"
    if not path.is_file():
        raise DataError(f"missing category map: {path}; {fix}")
    try:
        doc = yaml.safe_load(path.read_text()) or {}
        objects = {int(k): str(v) for k, v in dict(doc["objects"]).items()}
    except (OSError, ValueError, TypeError, KeyError, yaml.YAMLError) as err:
        raise DataError(f"unreadable category map {path} ({type(err).__name__}: {err}); {fix}") from None
    if doc.get("category_set", category_set) != category_set:
        raise DataError(f"{path} maps to the {doc['category_set']!r} categories, the run to {category_set!r}: set "
                        f"data.category_set={doc['category_set']}")  # fmt: skip
    unknown = sorted({c for c in objects.values() if c not in known})
    if unknown:
        raise DataError(f"{path}: categories {unknown} are not in the {category_set} set ({', '.join(known)})")
    return Categories(path, category_set, {o: known.index(c) for o, c in objects.items()})


def _object_symmetries(entry: dict[str, Any]) -> tuple[list[np.ndarray], np.ndarray]:
    """The continuous axes (unit 3-vectors) and the discrete group ``(G, 3, 3)`` that one ``models_info.json``
    entry lists (``symmetries_continuous``: ``axis``; ``symmetries_discrete``: 4x4 row-major, rotation part)."""
    axes = [np.asarray(s["axis"], dtype=np.float64) for s in entry.get("symmetries_continuous") or ()]
    axes = [a / np.linalg.norm(a) for a in axes]
    discrete = [np.asarray(m, dtype=np.float64).reshape(4, 4)[:3, :3] for m in entry.get("symmetries_discrete") or ()]
    return axes, rotation_group(discrete, tol=1e-3)


def _describe(category_set: Any, c: int) -> str:
    axis = category_set.axis(c)
    return f"continuous about {AXIS_NAMES[axis]}" if axis is not None else f"{len(category_set.group(c))} rotations"


def check_symmetries(root: Path, categories: Categories) -> None:
    """Hold each symmetric category of ``categories`` against the symmetries that ``models/models_info.json``
    lists for its objects: a DataError naming the object when one lacks its category's (a continuous axis, or a
    rotation of the group that is neither listed nor about one of the object's axes); a warning with the object
    ids when an object lists none (the category's is used)."""
    cs = CATEGORY_SETS[categories.category_set]
    path = root / "models" / "models_info.json"
    info = json.loads(path.read_text()) if path.is_file() else {}
    unlisted = []
    for obj_id, c in sorted(categories.of_object.items()):
        axis, group = cs.axis(c), cs.group(c)
        entry = info.get(str(obj_id), {})
        if (axis is None and group is None) or not {"symmetries_continuous", "symmetries_discrete"} & set(entry):
            unlisted += [obj_id] if axis is not None or group is not None else []
            continue
        try:
            axes, own = _object_symmetries(entry)
        except (KeyError, TypeError, ValueError) as err:
            raise DataError(
                f"{path}: object {obj_id}'s symmetries do not read ({type(err).__name__}: {err}); {FIX}"
            ) from None
        wanted = [np.eye(3)[axis]] if axis is not None else []
        missing = [a for a in wanted if not any(abs(a @ b) > 1 - 1e-3 for b in axes)]
        for g in group if group is not None else ():
            if not any(np.abs(g - h).max() < 1e-3 for h in own) and not any(
                np.allclose(g @ a, a, atol=1e-3) for a in axes
            ):
                missing.append(g)
        if missing:
            raise DataError(
                f"{path}: object {obj_id} ({cs.categories[c]}) does not list its category's symmetry "
                f"({_describe(cs, c)}, conf/categories/{cs.name}.yaml); lacking {np.round(missing, 3).tolist()}: "
                "map the object to a category it has the symmetries of, or correct the category's `symmetry:`"
            )
    if unlisted:
        log.warning("%s lists no symmetry for objects %s of symmetric categories: their category's is used", path,
                    unlisted)  # fmt: skip


def rle_counts(counts: str | list[int]) -> list[int]:
    """The run lengths of a COCO RLE: a list as is, or the compressed string of ``pycocotools``' ``rleFrString``
    (6-bit groups from ``'0'``, 5 data bits each, sign-extended, each run after the second a delta on the one
    two before)."""
    if not isinstance(counts, str):
        return [int(c) for c in counts]
    out: list[int] = []
    p = 0
    while p < len(counts):
        x, k, more = 0, 0, True
        while more:
            c = ord(counts[p]) - 48
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p, k = p + 1, k + 1
            if not more and c & 0x10:
                x |= -1 << (5 * k)
        out.append(x + out[-2] if len(out) > 2 else x)
    return out


def rle_decode(segmentation: dict[str, Any]) -> np.ndarray:
    """``(H, W)`` bool mask of a COCO RLE ``{"counts", "size": [H, W]}``: runs of 0s and 1s in column-major order."""
    h, w = (int(v) for v in segmentation["size"])
    runs = rle_counts(segmentation["counts"])
    if sum(runs) != h * w or any(r < 0 for r in runs):
        raise ValueError(f"RLE runs sum to {sum(runs)}, not {h} x {w}")
    flat = np.repeat(np.arange(len(runs)) % 2 == 1, runs)
    return flat.reshape(w, h).T


def read_detections(path: Path, categories: Categories) -> dict[tuple[int, int], list[dict[str, Any]]]:
    """A BOP results file of 2D detections (BOP 2022 on: a JSON list of ``scene_id``, ``image_id``,
    ``category_id`` (the object id), ``score``, ``bbox``, ``segmentation`` (COCO RLE)), by (scene, image), each
    image's in descending score; DataError naming the file for a bad one or an object id without a category."""
    dets = read_json(path, "detections file")
    keys = ("scene_id", "image_id", "category_id", "score", "segmentation")
    if not isinstance(dets, list) or any(not isinstance(d, dict) or any(k not in d for k in keys) for d in dets):
        raise DataError(f"{path}: not a BOP detections file (a JSON list of {', '.join(keys)}, bbox, time)")
    unmapped = sorted({int(d["category_id"]) for d in dets} - set(categories.of_object))
    if unmapped:
        raise DataError(f"{path}: category ids {unmapped} are object ids that {categories.path} does not map")
    out: dict[tuple[int, int], list[dict[str, Any]]] = {}
    for d in dets:
        out.setdefault((int(d["scene_id"]), int(d["image_id"])), []).append(d)
    return {k: sorted(v, key=lambda d: -float(d["score"])) for k, v in out.items()}


@dataclass
class Scene:
    """One scene folder: its images' cameras, annotations and visibility, keyed by image id."""

    path: Path
    camera: dict[int, dict[str, Any]]
    gt: dict[int, list[dict[str, Any]]]
    info: dict[int, list[dict[str, Any]]]
    size: tuple[int, int] | None = field(default=None)

    @classmethod
    def read(cls, path: Path) -> Scene:
        camera = read_json(path / "scene_camera.json", "scene cameras")
        gt = read_json(path / "scene_gt.json", "scene ground truth")
        info = read_json(path / "scene_gt_info.json", "scene ground-truth info")
        cams, gts, infos = ({int(k): v for k, v in d.items()} for d in (camera, gt, info))
        missing = sorted(set(gts) - set(cams) | set(gts) - set(infos))
        if missing:
            raise DataError(f"{path}: images {missing[:5]} of scene_gt.json lack a camera or gt info; {FIX}.")
        return cls(path, cams, gts, infos)

    def intrinsics(self, im_id: int) -> tuple[float, float, float, float]:
        k = np.asarray(self.camera[im_id]["cam_K"], np.float64).reshape(3, 3)
        return float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])

    def image_size(self, im_id: int) -> tuple[int, int]:
        """``(width, height)`` of the scene's images (read once, from the first one asked for)."""
        if self.size is None:
            depth = load_depth(self.path / "depth" / f"{im_id:06d}.png", size=None, fix=FIX)
            self.size = (int(depth.shape[1]), int(depth.shape[0]))
        return self.size

    def depth_mm(self, im_id: int) -> np.ndarray:
        """``(H, W)`` float32 depth in millimetres (the image times its ``depth_scale``)."""
        raw = load_depth(self.path / "depth" / f"{im_id:06d}.png", size=self.image_size(im_id), fix=FIX)
        return raw.astype(np.float32) * np.float32(self.camera[im_id].get("depth_scale", 1.0))

    def mask(self, im_id: int, gt_index: int) -> np.ndarray:
        path = self.path / "mask_visib" / f"{im_id:06d}_{gt_index:06d}.png"
        return load_mask(path, size=self.image_size(im_id), fix=FIX) > 0

    def box(self, im_id: int, gt_index: int) -> np.ndarray:
        """``[y1, x1, y2, x2]`` (exclusive ends) of the visible box: BOP's ``(x, y, w, h)`` has ``w = x_max - x``."""
        x, y, w, h = (int(v) for v in self.info[im_id][gt_index]["bbox_visib"])
        return np.array([y, x, y + h + 1, x + w + 1], np.int64)

    def nocs_pose(self, im_id: int, gt_index: int, model: Model) -> tuple[np.ndarray, np.ndarray, float]:
        """``(R (3,3), t (3,) m, scale m)`` of an instance in the NOCS form of its model."""
        gt = self.gt[im_id][gt_index]
        rot = np.asarray(gt["cam_R_m2c"], np.float64).reshape(3, 3)
        t = (rot @ model.centre + np.asarray(gt["cam_t_m2c"], np.float64).reshape(3)) / 1000.0
        return rot, t, model.diagonal / 1000.0


def scene_dirs(root: Path, split: str) -> list[Path]:
    """The scene folders of ``root/split`` (those with a ``scene_gt.json``), sorted."""
    return sorted(p.parent for p in (root / split).glob("*/scene_gt.json"))


def bop_settings(settings: dict[str, Any] | None, category_set: str | None) -> tuple[dict[str, Any], str]:
    """The BOP layout's settings (``layout_options`` of ``conf/data/bop.yaml``, ``settings`` over them) and the
    category set (``category_set``, else the file's); ValueError for a key the layout does not have."""
    node = data_config_node(OPTIONS_OF)
    known = dict(node["layout_options"])
    unknown = sorted(set(settings or {}) - set(known))
    if unknown:
        raise ValueError(f"layout_options: unknown key(s) {unknown} for the BOP layout ({', '.join(known)})")
    return {**known, **(settings or {})}, category_set or str(node["category_set"])


class _BOPReader:
    """What both BOP readers share: the scenes, the category map and the models (cached per object id)."""

    root: Path
    categories: Categories
    scenes: list[Scene]
    min_visib_fract: float

    def _open(self, root: str | os.PathLike, split: str, category_set: str, categories_file: str) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DataError(f"BOP data root {self.root} does not exist; {PREPARE_HINT}.")
        self.categories = read_categories(self.root, category_set, categories_file)
        check_symmetries(self.root, self.categories)
        self.scenes = [Scene.read(p) for p in scene_dirs(self.root, split)]
        if not self.scenes:
            raise DataError(f"no scene (*/scene_gt.json) in {self.root / split}: not the BOP layout? {PREPARE_HINT}.")
        for scene in self.scenes:
            ids = {int(gt["obj_id"]) for im in scene.gt.values() for gt in im}
            unmapped = sorted(ids - set(self.categories.of_object))
            if unmapped:
                raise DataError(
                    f"{scene.path / 'scene_gt.json'} has object ids {unmapped} that {self.categories.path} does not "
                    "map to a category: add them to its `objects:`"
                )
        self._models: dict[int, Model] = {}

    def model(self, obj_id: int) -> Model:
        if obj_id not in self._models:
            self._models[obj_id] = read_model(self.root / "models" / f"obj_{obj_id:06d}.ply", obj_id)
        return self._models[obj_id]

    def usable(self, scene: Scene, im_id: int) -> list[int]:
        """The annotations of an image with ``visib_fract >= min_visib_fract`` (every object id has a category)."""
        return [
            g
            for g, (gt, info) in enumerate(zip(scene.gt[im_id], scene.info[im_id]))
            if float(info.get("visib_fract", 1.0)) >= self.min_visib_fract
        ]


# -------------------------------------------------------------------------------------------- train
class BOPTrainDataset(_BOPReader, TrainReader):
    """Training images of a BOP split, one random instance per item (module doc).

    Args: ``root``, ``split`` (the folder of scenes), ``options`` and ``overrides`` as
    :class:`agpose.data.nocs.NOCSTrainDataset`'s (None: ``conf/data/bop.yaml``'s), ``category_set`` (the
    categories of ``categories.yaml``), ``min_visib_fract``, ``categories_file``, ``domain`` (0 rendered, 1 real).

    Item: the keys of :class:`~agpose.data.reader.TrainReader`; ``path`` ``<split>/<scene>/<image id>``.
    """

    fix = FIX
    hint = PREPARE_HINT

    def __init__(
        self,
        root: str | os.PathLike,
        split: str | None = None,
        options: ReaderOptions | None = None,
        *,
        settings: dict[str, Any] | None = None,
        category_set: str | None = None,
        **overrides: Any,
    ):
        bop, category_set = bop_settings(settings, category_set)
        split = split or bop["train_split"]
        super().__init__(reader_options(OPTIONS_OF, options, **overrides), f"BOPTrainDataset({root}/{split})")
        self.min_visib_fract, self.domain, self.split = float(bop["min_visib_fract"]), int(bop["domain"]), split
        self._open(root, split, category_set, bop["categories_file"])
        self.symmetry = CATEGORY_SETS[category_set]
        self.frames = [(s, im) for s, sc in enumerate(self.scenes) for im in sorted(sc.gt) if self.usable(sc, im)]
        dropped = sum(len(sc.gt) for sc in self.scenes) - len(self.frames)
        if dropped:
            log.info("%s: %d images without a usable instance left out", self._skips.name, dropped)
        if not self.frames:
            raise DataError(f"no image of {self.root / split} has an instance to train on; {PREPARE_HINT}.")

    def load(self, index: int, rng: np.random.Generator) -> dict[str, Any]:
        s, im = self.frames[index]
        scene = self.scenes[s]
        usable = self.usable(scene, im)
        g = usable[int(rng.integers(len(usable)))]
        obj_id = int(scene.gt[im][g]["obj_id"])
        width, height = scene.image_size(im)
        gt_path = scene.path / "scene_gt_info.json"
        window = window_of(scene.box(im, g), gt_path, height, width, FIX)
        mask_path = scene.path / "mask_visib" / f"{im:06d}_{g:06d}.png"
        inputs = self.instance_inputs(
            scene.depth_mm(im), scene.mask(im, g), window, lambda: load_color(scene.path / "rgb" / f"{im:06d}.png",
            size=(width, height), fix=FIX), scene.intrinsics(im), rng, mask_path, g,
        )  # fmt: skip
        model = self.model(obj_id)
        rot, t, _ = scene.nocs_pose(im, g, model)
        cat = self.categories.of_object[obj_id]
        path = f"{self.split}/{scene.path.name}/{im:06d}"
        return self.sample(
            inputs,
            cat,
            rot,
            t,
            model.extents / 1000.0,
            model.points,
            path,
            self.model_tree(obj_id, model.points),
        )


# --------------------------------------------------------------------------------------------- test
class BOPTestDataset(_BOPReader, TestReader):
    """Test images of a BOP split with the annotated instances as detections (module doc).

    Args: as :class:`BOPTrainDataset`, and ``max_frames`` (the first images only). The ground truth is every
    annotation (whatever its visibility: an unseen object counts as a miss); the detections are the annotations,
    or those of ``settings["detections"]`` (a BOP results file, relative to ``root``: :func:`read_detections`).

    Item: the keys of :class:`~agpose.data.reader.TestReader` (m = g), ``path`` ``<split>/<scene>/<image id>``,
    ``result_path`` the scene's ``scene_gt.json``.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split: str | None = None,
        options: ReaderOptions | None = None,
        *,
        max_frames: int | None = None,
        settings: dict[str, Any] | None = None,
        category_set: str | None = None,
        **overrides: Any,
    ):
        bop, category_set = bop_settings(settings, category_set)
        split = split or bop["test_split"]
        super().__init__(reader_options(OPTIONS_OF, options, **overrides), f"BOPTestDataset({split})")
        self.min_visib_fract, self.domain, self.split = 0.0, int(bop["domain"]), split  # every annotation is GT
        self.category_set = category_set
        self._open(root, split, category_set, bop["categories_file"])
        detections = bop.get("detections")
        self.detections = None if detections is None else read_detections(self.root / detections, self.categories)
        self.frames = [(s, im) for s, sc in enumerate(self.scenes) for im in sorted(sc.gt)]
        if max_frames is not None:
            self.frames = self.frames[: int(max_frames)]

    def frame(self, index: int) -> TestFrame:
        s, im = self.frames[index]
        scene = self.scenes[s]
        return TestFrame(
            result_path=scene.path / "scene_gt.json", intrinsics=scene.intrinsics(im),
            path=f"{self.split}/{scene.path.name}/{im:06d}", color_path=str(scene.path / "rgb" / f"{im:06d}.png"),
        )  # fmt: skip

    def ground_truth(self, scene: Scene, im: int, ids: list[int]) -> dict[str, np.ndarray]:
        """The NOCS result form (1-based ids, ``[sR | t]`` poses, normalised extents) of annotations ``ids``."""
        cls, boxes, poses, scales = [], [], [], []
        for g in ids:
            obj_id = int(scene.gt[im][g]["obj_id"])
            model = self.model(obj_id)
            rot, t, s = scene.nocs_pose(im, g, model)
            pose = np.eye(4, dtype=np.float32)
            pose[:3, :3], pose[:3, 3] = rot * s, t
            cls.append(self.categories.of_object[obj_id] + 1)
            boxes.append(scene.box(im, g))
            poses.append(pose)
            scales.append(model.extents / model.diagonal)
        n = len(ids)
        return {
            "gt_class_ids": np.asarray(cls, np.int64).reshape(n),
            "gt_bboxes": np.asarray(boxes, np.int64).reshape(n, 4),
            "gt_RTs": np.asarray(poses, np.float32).reshape(n, 4, 4),
            "gt_scales": np.asarray(scales, np.float32).reshape(n, 3),
            "gt_handle_visibility": np.ones(n, np.int64),
        }

    def read(self, index: int, frame: TestFrame, rng: np.random.Generator) -> Detections:
        s, im = self.frames[index]
        scene = self.scenes[s]
        ids = self.usable(scene, im)
        frame.gt = gt = self.ground_truth(scene, im, ids)
        width, height = scene.image_size(im)
        if self.detections is None:  # the annotations: their visible masks, classes and boxes, score 1
            masks = np.stack([scene.mask(im, g) for g in ids], -1) if ids else np.zeros((height, width, 0), bool)
            classes, boxes = gt["gt_class_ids"], gt["gt_bboxes"]
            scores = np.ones(len(ids), np.float32)
        else:
            masks, classes, boxes, scores = self._detected(scene, im, (height, width))
        frame.candidates = masks.shape[-1]
        windows = [window_of(b, frame.result_path, height, width, FIX) for b in boxes]
        depth = scene.depth_mm(im)
        if self.fill_holes and windows:
            depth = dp.fill_missing(depth, window=pp.union_window(windows))
        color = load_color(frame.color_path, size=(width, height), fix=FIX)
        kept, pts, rgbs, chooses = pp.prepare_detections(
            color, depth, masks, windows, frame.intrinsics, self.image_size, self.num_points, self.min_pixels, rng
        )
        return Detections(kept, pts, rgbs, chooses, classes[kept], boxes[kept], scores[kept])

    def _detected(self, scene: Scene, im: int, shape: tuple[int, int]):
        """The detections file's masks ``(H, W, m)``, 1-based classes, ``[y1, x1, y2, x2]`` boxes of the masks
        and scores for one image (an empty mask keeps a zero box: it has no pixel to keep)."""
        assert self.detections is not None
        dets = self.detections.get((int(scene.path.name), im), [])
        masks = [rle_decode(d["segmentation"]) for d in dets]
        if any(m.shape != shape for m in masks):
            raise BadFrameError(scene.path / "scene_gt.json", f"a detection's mask is not {shape[0]} x {shape[1]}", FIX)
        boxes = []
        for m in masks:
            rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
            boxes.append([rows[0], cols[0], rows[-1] + 1, cols[-1] + 1] if len(rows) else [0, 0, 0, 0])
        return (
            np.stack(masks, -1) if masks else np.zeros((*shape, 0), bool),
            np.asarray([self.categories.of_object[int(d["category_id"])] + 1 for d in dets], np.int64),
            np.asarray(boxes, np.int64).reshape(-1, 4),
            np.asarray([float(d["score"]) for d in dets], np.float32),
        )


# ------------------------------------------------------------------------------------------- layout
class BOPLayout(Layout):
    """BOP scenes: training on ``layout_options.train_split``, testing on ``test_split``, validating on
    ``val_split`` (``val_split: val``) or on the test split itself."""

    val_splits: ClassVar[tuple[str, ...]] = ("test", "val")
    root_fix = "point data.root at your BOP dataset's root (models/, the split folders, categories.yaml)"
    synthetic = "bop"

    def check(self, config: DataConfig) -> None:
        super().check(config)
        bop_settings(config.layout_options, config.category_set)
        if config.test_split is not None or config.train_categories is not None or config.sources:
            raise ValueError("test_split, train_categories and sources are NOCS settings: leave them empty for BOP")

    def train_sets(self, config: DataConfig) -> list[TrainReader]:
        return [
            BOPTrainDataset(
                config.root,
                None,
                config.reader_options(),
                settings=config.layout_options,
                category_set=config.category_set,
            )  # fmt: skip
        ]

    def test_set(self, config: DataConfig, split: str, max_frames: int | None) -> TestReader:
        bop, _ = bop_settings(config.layout_options, config.category_set)
        return BOPTestDataset(
            config.root, bop["val_split" if split == "val" else "test_split"], config.reader_options(test=True),
            max_frames=max_frames, settings=config.layout_options, category_set=config.category_set,
        )  # fmt: skip

    def check_root(self, root: Path, dataset: str, items: tuple[str, ...], frames: int) -> Report:
        node = data_config_node(dataset if dataset in DATASETS else OPTIONS_OF)
        bop, category_set = bop_settings(node["layout_options"], str(node["category_set"]))
        rep = Report(root, dataset, title="BOP data root")
        if not root.is_dir():
            rep.checks.append(Check("root", "data root", str(root), False, "does not exist", self.root_fix))
            return rep
        n_models = len(list((root / "models").glob("obj_*.ply")))
        rep.checks.append(
            Check("models", "object models", str(root / "models"), n_models > 0, f"{n_models} obj_*.ply", FIX)
        )
        cat = root / bop["categories_file"]
        try:
            detail, ok, fix = (
                f"{len(read_categories(root, category_set, bop['categories_file']).of_object)} objects",
                True,
                "",
            )
        except DataError as err:
            detail, ok, fix = "", False, str(err)
        rep.checks.append(Check("categories", "category map", str(cat), ok, detail, fix))
        for split in (bop["train_split"], bop["test_split"]):
            scenes = scene_dirs(root, split)
            n = sum(len(read_json(p / "scene_gt.json", "scene ground truth")) for p in scenes)
            rep.checks.append(
                Check(split, f"{split} scenes", str(root / split), n > 0, f"{len(scenes)} scenes, {n} images", FIX)
            )
            if scenes and frames > 0 and ok:
                rep.checks.append(self._sample_check(root, split, frames, bop, category_set))
        return rep

    def _sample_check(self, root: Path, split: str, frames: int, bop: dict[str, Any], category_set: str) -> Check:
        """``frames`` images of ``split`` read as the test reader reads them (each a one-line problem)."""
        problems, opened = [], 0
        try:
            ds = BOPTestDataset(
                root, split, settings=bop, category_set=category_set, on_bad_frame="raise", min_pixels=0
            )
            for i in spread(list(range(len(ds))), frames):
                opened += 1
                ds[i]
        except (DataError, BadFrameError) as err:
            problems.append(str(err).split(". Fix:")[0])
        return Check(
            f"{split}_sample", f"{split} sample images", f"{opened} opened", not problems, problems_line(problems), FIX
        )
