"""Object geometry that data, metrics, visualisation and the network share: categories, symmetry, boxes.

The one convention: category ids are **0-based** (``CATEGORIES`` order) in tensors, arrays and code. NOCS files
(``*_label.pkl``, the evaluation pickles) store them **1-based**; the derived view ``nocs_id`` (and the
``NOCS_*`` constants) is the only place that adds the 1. This module imports numpy, torch and YAML only, so
every package of ``agpose`` may import it.

Category sets (:data:`CATEGORY_SETS`, ``data.category_set``): the built-in ``nocs`` and ``housecat6d``, and one
per file of ``conf/categories/`` (your own objects' categories, :func:`read_category_sets`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

__all__ = [
    "AXIS_NAMES",
    "BUILT_IN_SETS",
    "CATEGORIES",
    "CATEGORIES_DIR",
    "CATEGORY_SETS",
    "HOUSECAT6D_CATEGORIES",
    "HOUSECAT6D_SYMMETRIC_IDS",
    "CategorySet",
    "CORNER_SIGNS",
    "MAX_GROUP_ORDER",
    "MUG_ID",
    "SYMMETRIC_IDS",
    "axis_permutation",
    "box_corners",
    "canonical_rotation",
    "canonicalize_symmetric",
    "named_rotation",
    "nocs_id",
    "read_category_sets",
    "rotation_group",
    "symmetric_ids",
]

#: Category names in 0-based id order.
CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")
#: 0-based ids of the categories that are rotationally symmetric about their y axis (bottle, bowl, can).
SYMMETRIC_IDS: tuple[int, ...] = (0, 1, 3)
#: 0-based id of the mug: symmetric too when its handle is not visible.
MUG_ID: int = 5


@dataclass(frozen=True)
class CategorySet:
    """The categories of a benchmark: names in 0-based id order, the ids with a continuous symmetry axis
    (``symmetric_ids``: their label's rotation about it is canonicalised in training and ignored by the metric),
    the id (if any) that is symmetric only when its handle is hidden (the NOCS mug), the axis of each symmetric id
    whose axis is not y (``axes``: ``(id, 0 for x or 2 for z)``) and the discrete rotation group of each id that
    has one (``groups``: ``(id, rotations)``, the ``(G, 3, 3)`` group flattened row-major, the identity first)."""

    name: str
    categories: tuple[str, ...]
    symmetric_ids: tuple[int, ...]
    handle_id: int | None
    axes: tuple[tuple[int, int], ...] = ()
    groups: tuple[tuple[int, tuple[float, ...]], ...] = ()

    def is_symmetric(self, category: int) -> bool:
        """Whether ``category`` has a symmetry to canonicalise (an axis or a group; the handle rule aside)."""
        return category in self.symmetric_ids or any(c == category for c, _ in self.groups)

    def axis(self, category: int) -> int | None:
        """The continuous symmetry axis of ``category`` (0 x, 1 y, 2 z), or None."""
        if category not in self.symmetric_ids:
            return None
        return dict(self.axes).get(category, 1)

    def group(self, category: int) -> np.ndarray | None:
        """The discrete symmetry group ``(G, 3, 3)`` of ``category`` (identity first), or None."""
        flat = dict(self.groups).get(category)
        return None if flat is None else np.asarray(flat, dtype=np.float64).reshape(-1, 3, 3)


#: HouseCat6D's categories in its files' order (1-based there): box, bottle, can, cup, remote, teapot,
#: cutlery, glass, shoe, tube. The released code treats bottle, can and glass as y-symmetric in training.
HOUSECAT6D_CATEGORIES: tuple[str, ...] = (
    "box",
    "bottle",
    "can",
    "cup",
    "remote",
    "teapot",
    "cutlery",
    "glass",
    "shoe",
    "tube",
)
HOUSECAT6D_SYMMETRIC_IDS: tuple[int, ...] = (1, 2, 7)

BUILT_IN_SETS: dict[str, CategorySet] = {
    "nocs": CategorySet("nocs", CATEGORIES, SYMMETRIC_IDS, MUG_ID),
    "housecat6d": CategorySet("housecat6d", HOUSECAT6D_CATEGORIES, HOUSECAT6D_SYMMETRIC_IDS, None),
}
#: the folder of the category sets of your own
CATEGORIES_DIR = Path(__file__).resolve().parents[2] / "conf" / "categories"


#: The continuous symmetry axes a category file may name, by their index in the object frame.
AXIS_NAMES: tuple[str, ...] = ("x", "y", "z")
#: The largest discrete group a category may have (the icosahedron's rotations).
MAX_GROUP_ORDER = 60


def named_rotation(name: str) -> np.ndarray:
    """The rotation ``(3, 3)`` float64 that ``name`` names: an axis and a whole number of degrees that divides 360
    (``x180``, ``z90``, ``y120``); ValueError otherwise."""
    axis, degrees = name[:1], name[1:]
    if axis not in AXIS_NAMES or not degrees.isdigit() or int(degrees) == 0 or 360 % int(degrees):
        raise ValueError(f"{name!r} is not a rotation name: write an axis and degrees that divide 360, e.g. z180")
    a = np.deg2rad(int(degrees))
    c, s = np.cos(a), np.sin(a)
    i, j = [k for k in range(3) if k != AXIS_NAMES.index(axis)]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    if axis == "y":  # right-handed about y: z -> x
        R[i, j], R[j, i] = s, -s
    R[np.abs(R) < 1e-15] = 0.0
    return R


def rotation_group(generators: Sequence[np.ndarray], tol: float = 1e-6) -> np.ndarray:
    """The finite rotation group ``(G, 3, 3)`` float64 that ``generators`` (each ``(3, 3)``) generate, the identity
    first, then in order of discovery; ValueError for a matrix that is not a rotation, or a group over
    :data:`MAX_GROUP_ORDER` (the generators do not close: not exact symmetries)."""
    group = [np.eye(3)]
    for g in generators:
        g = np.asarray(g, dtype=np.float64)
        if g.shape != (3, 3) or not np.allclose(g @ g.T, np.eye(3), atol=tol) or np.linalg.det(g) < 0:
            raise ValueError(f"{np.asarray(g).tolist()} is not a rotation matrix")
    frontier = [np.asarray(g, dtype=np.float64) for g in generators]
    while frontier:
        new: list[np.ndarray] = []
        for g in frontier:
            if any(np.abs(g - h).max() < tol for h in group):
                continue
            group.append(g)
            new.extend(g @ h for h in group)
            new.extend(h @ g for h in group)
            if len(group) > MAX_GROUP_ORDER:
                raise ValueError(f"the rotations do not close into a group of at most {MAX_GROUP_ORDER} elements")
        frontier = new
    return np.stack(group)


def _symmetry_of(value: object) -> tuple[int | None, np.ndarray | None]:
    """One ``symmetry:`` entry: ``none``, an axis name (continuous), or a list of rotations (discrete: names as
    :func:`named_rotation`'s, 3x3 nested lists or 9 numbers row-major) -> ``(axis, group)``."""
    if value is None or value == "none":
        return None, None
    if isinstance(value, str):
        if value not in AXIS_NAMES:
            raise ValueError(f"{value!r} is not an axis ({', '.join(AXIS_NAMES)})")
        return AXIS_NAMES.index(value), None
    if not isinstance(value, list) or not value:
        raise ValueError(f"{value!r} is neither none, an axis nor a list of rotations")
    rotations = [named_rotation(r) if isinstance(r, str) else np.asarray(r, dtype=np.float64).reshape(3, 3)
                 for r in value]  # fmt: skip
    return None, rotation_group(rotations)


def _category_set(name: str, doc: dict[str, Any]) -> CategorySet:
    """The :class:`CategorySet` of one category file's ``doc`` (see :func:`read_category_sets`)."""
    names = tuple(str(c) for c in doc["categories"])
    symmetric = [str(c) for c in doc.get("symmetric") or ()]
    entries = {str(k): v for k, v in (doc.get("symmetry") or {}).items()}
    if not names or len(set(names)) != len(names) or not set(symmetric) | set(entries) <= set(names):
        raise ValueError(f"got categories {list(names)}, symmetric {symmetric}, symmetry {list(entries)}")
    if set(symmetric) & set(entries):
        raise ValueError(f"{sorted(set(symmetric) & set(entries))} are in both `symmetric` and `symmetry`")
    axes = {names.index(c): 1 for c in symmetric}
    groups = {}
    for category, value in entries.items():
        axis, group = _symmetry_of(value)
        if axis is not None:
            axes[names.index(category)] = axis
        if group is not None:
            groups[names.index(category)] = tuple(group.reshape(-1).tolist())
    return CategorySet(
        name,
        names,
        tuple(sorted(axes)),
        None,
        tuple((c, a) for c, a in sorted(axes.items()) if a != 1),
        tuple(sorted(groups.items())),
    )


def read_category_sets(folder: str | Path = CATEGORIES_DIR) -> dict[str, CategorySet]:
    """One :class:`CategorySet` per ``<folder>/<name>.yaml``: ``categories`` (names in 0-based id order),
    ``symmetric`` (those continuously symmetric about their model's y axis) and ``symmetry`` (per category:
    ``none``, a continuous axis ``x``/``y``/``z``, or a list of the rotations that map its models onto themselves,
    closed into their group: :func:`_symmetry_of`); ValueError naming the file for a bad one."""
    out = {}
    for path in sorted(Path(folder).glob("*.yaml")):
        fix = (f"{path}: write `categories: [name, ...]`, `symmetric: [...]` (a subset of them) and "
               "`symmetry: {name: none | x | y | z | [rotation, ...]}`")  # fmt: skip
        if path.stem in BUILT_IN_SETS:
            raise ValueError(f"{path}: {path.stem!r} is a built-in category set; name the file otherwise")
        try:
            out[path.stem] = _category_set(path.stem, yaml.safe_load(path.read_text()) or {})
        except (OSError, KeyError, TypeError, AttributeError, yaml.YAMLError) as err:
            raise ValueError(f"{fix} ({type(err).__name__}: {err})") from None
        except ValueError as err:
            raise ValueError(f"{fix}: {err}") from None
    return out


CATEGORY_SETS: dict[str, CategorySet] = {**BUILT_IN_SETS, **read_category_sets()}


def nocs_id(category: int) -> int:
    """The 1-based id that NOCS files store for the 0-based ``category``."""
    return category + 1


def symmetric_ids(handle_visible: bool = True) -> tuple[int, ...]:
    """0-based ids treated as y-symmetric: bottle, bowl, can, and the mug when its handle is hidden."""
    return SYMMETRIC_IDS if handle_visible else (*SYMMETRIC_IDS, MUG_ID)


# Corner order of the NOCS reference (``get_3d_bbox``) and the official visualisation: the +y face
# (+x,+z), (+x,-z), (-x,+z), (-x,-z), then the same for the -y face.
# Edges: +y face 0-1, 1-3, 3-2, 2-0; -y face 4-5, 5-7, 7-6, 6-4; pillars i-(i+4).
CORNER_SIGNS = np.array(
    [[1, 1, 1], [1, 1, -1], [-1, 1, 1], [-1, 1, -1], [1, -1, 1], [1, -1, -1], [-1, -1, 1], [-1, -1, -1]],
    dtype=np.int8,
)


def box_corners(scales: np.ndarray) -> np.ndarray:
    """Corners ``(±x/2, ±y/2, ±z/2)`` of origin-centred boxes with extents ``scales``, in the reference order.

    Args:
        scales: ``(..., 3)`` box extents (metric, or NOCS-normalised for a NOCS-frame box).
    Returns:
        ``(..., 8, 3)`` corners, in the float dtype of ``scales`` (float64 for integer input).
    """
    scales = np.asarray(scales)
    dtype = scales.dtype if np.issubdtype(scales.dtype, np.floating) else np.dtype(np.float64)
    scales = scales.astype(dtype, copy=False)
    corners: np.ndarray = (scales / 2)[..., None, :] * CORNER_SIGNS.astype(dtype)
    return corners


def canonicalize_symmetric(
    R: torch.Tensor,
    category: torch.Tensor,
    symmetric_ids: Sequence[int] = SYMMETRIC_IDS,
    eps: float = 1e-6,
) -> torch.Tensor:
    """Remove the free rotation about the object y axis for y-symmetric categories.

    Official rule (``provider/nocs_dataset.py``): ``θx = R00 + R22``, ``θy = R02 - R20``,
    ``(c, s) = (θx, θy) / |(θx, θy)|`` and ``R <- R @ M`` with
    ``M = [[c, 0, -s], [0, 1, 0], [s, 0, c]]`` (that is, ``M = rotation_about_y(-atan2(θy, θx))``).
    The y column of ``R`` is unchanged, the result satisfies ``R02 == R20`` and ``R00 + R22 >= 0``,
    the map is idempotent, and ``R @ rotation_about_y(a)`` gives the same result for every ``a``.
    Samples whose category is not in ``symmetric_ids`` are returned unchanged.

    Degenerate case: ``|(θx, θy)| = 0`` happens exactly when the object's y axis points along the
    camera's -y (``R11 = -1``); then every rotation about y gives the same ``(θx, θy) = (0, 0)`` and
    no canonical yaw can be read off. The official code divides by zero there (NaN). Here, when
    ``|(θx, θy)| < eps``, ``M`` is the identity (``R`` is returned unchanged), which keeps the result a
    finite rotation with the correct y axis.

    Args:
        R: ``(B, 3, 3)`` rotations.
        category: ``(B,)`` 0-based category ids.
        symmetric_ids: 0-based ids of the y-symmetric categories (default bottle, bowl, can).
        eps: threshold for the degenerate case.

    Returns:
        ``(B, 3, 3)``.
    """
    if R.dim() != 3 or R.shape[-2:] != (3, 3):
        raise ValueError(f"R must have shape (B, 3, 3), got {tuple(R.shape)}")
    category = torch.as_tensor(category, device=R.device).reshape(-1)
    if category.shape[0] != R.shape[0]:
        raise ValueError(f"category must have shape ({R.shape[0]},), got {tuple(category.shape)}")
    theta_x = R[:, 0, 0] + R[:, 2, 2]
    theta_y = R[:, 0, 2] - R[:, 2, 0]
    norm = torch.sqrt(theta_x**2 + theta_y**2)
    ok = norm >= eps
    safe = torch.where(ok, norm, torch.ones_like(norm))
    c = torch.where(ok, theta_x / safe, torch.ones_like(norm))
    s = torch.where(ok, theta_y / safe, torch.zeros_like(norm))
    one, zero = torch.ones_like(c), torch.zeros_like(c)
    M = torch.stack(
        [
            torch.stack([c, zero, -s], dim=-1),
            torch.stack([zero, one, zero], dim=-1),
            torch.stack([s, zero, c], dim=-1),
        ],
        dim=-2,
    )
    sym = torch.isin(category, torch.as_tensor(list(symmetric_ids), dtype=category.dtype, device=R.device))
    return torch.where(sym[:, None, None], R @ M, R)


def axis_permutation(axis: int) -> np.ndarray:
    """Column order ``perm`` ``(3,)`` of the cyclic relabelling of the object axes that makes ``axis`` (0 x, 2 z)
    the y axis: ``R' = R[:, perm]`` (``R P^T``, a proper rotation) and extents ``s' = s[perm]`` describe the same
    box, and a rotation about ``axis`` becomes one about y. ``axis`` 1 gives the identity order."""
    k = (1 - axis) % 3
    return np.array([(j - k) % 3 for j in range(3)])


def canonical_rotation(
    R: torch.Tensor, category: torch.Tensor, category_set: CategorySet, handle_visible: bool = True
) -> torch.Tensor:
    """``R`` ``(B, 3, 3)`` with each sample's symmetry (by its 0-based ``category`` ``(B,)`` in ``category_set``)
    removed: the one representative of its class ``{R g}`` that every symmetric pose maps to.

    * continuous about y (and the handle class when ``handle_visible`` is False):
      :func:`canonicalize_symmetric`, the official rule, bit for bit;
    * continuous about x or z: the same rule in the relabelled frame of :func:`axis_permutation`;
    * discrete group ``G``: ``R g*`` with ``g* = argmax_g trace(R g)``, the element nearest the identity (the y
      rule's choice too: its yaw maximises the trace).
    """
    category = torch.as_tensor(category, device=R.device).reshape(-1)
    y_ids = [c for c in category_set.symmetric_ids if category_set.axis(c) == 1]
    if category_set.handle_id is not None and not handle_visible:
        y_ids.append(category_set.handle_id)
    out = canonicalize_symmetric(R, category, y_ids) if y_ids else R
    for c, axis in category_set.axes:
        rows = category == c
        if rows.any():
            perm = torch.as_tensor(axis_permutation(axis), device=R.device)
            inverse = torch.argsort(perm)
            relabelled = canonicalize_symmetric(out[rows][:, :, perm], category[rows], (c,))
            out = out.clone()
            out[rows] = relabelled[:, :, inverse]
    for c, _ in category_set.groups:
        rows = category == c
        if rows.any():
            group = torch.as_tensor(category_set.group(c), dtype=R.dtype, device=R.device)  # (G, 3, 3)
            candidates = out[rows][:, None] @ group[None]  # (b, G, 3, 3)
            best = candidates.diagonal(dim1=-2, dim2=-1).sum(-1).argmax(-1)
            out = out.clone()
            out[rows] = candidates[torch.arange(len(best)), best]
    return out
