"""Which benchmark the metric scores: its categories, symmetric classes and default shift grid.

A benchmark is a :class:`agpose.geometry.CategorySet` (``"nocs"``, the default, or ``"housecat6d"``), given by name
or as the object. What the released evaluators take from it:

* **NOCS** (``utils/evaluation_utils.py``): bottle, bowl, can are y-symmetric, and a mug whose GT handle is
  hidden; shifts 2 and 5 cm.
* **HouseCat6D** (``utils/housecat6d_eval_utils.py``, ``evaluate_housecat``): ten classes; bottle, can and glass
  are y-symmetric (its lists are ``['bottle', 'bowl', 'can', 'glass']`` for the IoU and ``['bottle', 'can',
  'bowl', 'glass']`` for the pose errors, and it has no bowl), the same classes as in training (``sym_ids``
  1, 2, 7); no handle rule (every handle visibility is set to 1); shifts 2, 5 and 10 cm.

So the evaluation's symmetric classes are ``CategorySet.symmetric_ids`` in both benchmarks, and the handle
rule applies to ``CategorySet.handle_id``. Ids here are 1-based, as in the result files.
"""

from __future__ import annotations

from agpose.geometry import CATEGORY_SETS, CategorySet

__all__ = [
    "BENCHMARK_SHIFT_THRESHOLDS",
    "CategorySetLike",
    "default_shift_thresholds",
    "handle_class_id",
    "resolve_category_set",
    "symmetric_class_ids",
]

CategorySetLike = str | CategorySet

#: The shift thresholds (cm) each released evaluator passes to ``compute_independent_mAP``; 100 is appended.
BENCHMARK_SHIFT_THRESHOLDS: dict[str, tuple[float, ...]] = {"nocs": (2, 5), "housecat6d": (2, 5, 10)}


def resolve_category_set(category_set: CategorySetLike) -> CategorySet:
    """``category_set`` itself, or the :data:`agpose.geometry.CATEGORY_SETS` entry of that name."""
    if isinstance(category_set, CategorySet):
        return category_set
    found = CATEGORY_SETS.get(category_set) if isinstance(category_set, str) else None
    if found is None:
        raise ValueError(f"category_set must be one of {tuple(CATEGORY_SETS)} or a CategorySet, got {category_set!r}")
    return found


def symmetric_class_ids(category_set: CategorySet) -> tuple[int, ...]:
    """1-based ids of the classes whose pairs are always scored as y-symmetric."""
    return tuple(c + 1 for c in category_set.symmetric_ids)


def handle_class_id(category_set: CategorySet) -> int | None:
    """1-based id of the class that is symmetric when its GT handle is hidden (the NOCS mug), or None."""
    return None if category_set.handle_id is None else category_set.handle_id + 1


def default_shift_thresholds(category_set: CategorySet) -> tuple[float, ...]:
    """The benchmark's shift grid (cm) without the appended 100; NOCS's ``(2, 5)`` for a set of another name."""
    return BENCHMARK_SHIFT_THRESHOLDS.get(category_set.name, BENCHMARK_SHIFT_THRESHOLDS["nocs"])
