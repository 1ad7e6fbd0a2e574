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

import numpy as np
import torch
import yaml

__all__ = [
    "BUILT_IN_SETS",
    "CATEGORIES",
    "CATEGORIES_DIR",
    "CATEGORY_SETS",
    "HOUSECAT6D_CATEGORIES",
    "HOUSECAT6D_SYMMETRIC_IDS",
    "CategorySet",
    "CORNER_SIGNS",
    "MUG_ID",
    "SYMMETRIC_IDS",
    "box_corners",
    "canonicalize_symmetric",
    "nocs_id",
    "read_category_sets",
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
    """The categories of a benchmark: names in 0-based id order, the ids whose labels are y-symmetric in
    training, and the id (if any) that is symmetric only when its handle is hidden (the NOCS mug)."""

    name: str
    categories: tuple[str, ...]
    symmetric_ids: tuple[int, ...]
    handle_id: int | None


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


def read_category_sets(folder: str | Path = CATEGORIES_DIR) -> dict[str, CategorySet]:
    """One :class:`CategorySet` per ``<folder>/<name>.yaml``: ``categories`` (names in 0-based id order) and
    ``symmetric`` (those rotationally symmetric about their model's y axis: training canonicalises the label's
    rotation about y, the metric ignores it); ValueError naming the file for a bad one."""
    out = {}
    for path in sorted(Path(folder).glob("*.yaml")):
        fix = f"{path}: write `categories: [name, ...]` and `symmetric: [...]` (a subset of them)"
        try:
            doc = yaml.safe_load(path.read_text()) or {}
            names = tuple(str(c) for c in doc["categories"])
            symmetric = [str(c) for c in doc.get("symmetric") or ()]
        except (OSError, KeyError, TypeError, yaml.YAMLError) as err:
            raise ValueError(f"{fix} ({type(err).__name__}: {err})") from None
        if not names or len(set(names)) != len(names) or not set(symmetric) <= set(names):
            raise ValueError(f"{fix}: got categories {list(names)}, symmetric {symmetric}")
        if path.stem in BUILT_IN_SETS:
            raise ValueError(f"{path}: {path.stem!r} is a built-in category set; name the file otherwise")
        out[path.stem] = CategorySet(path.stem, names, tuple(names.index(c) for c in symmetric), None)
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
