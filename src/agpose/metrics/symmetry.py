"""The symmetries of a category set of your own in the metric: a continuous axis other than y, a discrete group.

The NOCS protocol knows one symmetry, continuous about the object's y axis (the yaw search of the IoU, the y-axis
angle of the rotation error). A :class:`agpose.geometry.CategorySet` of your own may give a category another axis
or a discrete group (``conf/categories/*.yaml``); this module scores them by the same rules:

* **axis x or z**: both boxes of every row of such a class are written in the object frame relabelled so that the
  axis is y (:func:`agpose.geometry.axis_permutation`: the rotation's columns and the extents permuted, the same
  box, exactly); the protocol's y rules then apply as they are.
* **discrete group G**: a pair's IoU is the best over the prediction's equivalent poses ``R g`` (``g`` in G), its
  rotation error the least geodesic angle to the GT's ``R g``.

The built-in sets have neither, so their evaluation runs none of this. Class ids are 1-based, as in
:mod:`agpose.metrics.functional`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from agpose.geometry import CategorySet, axis_permutation
from agpose.metrics.boxes import IouMethod, pair_iou
from agpose.metrics.pose_errors import rotation_error_deg

__all__ = ["discrete_pair_iou", "discrete_rotation_error_deg", "in_axis_frames"]


def in_axis_frames(
    RTs: NDArray[np.floating], scales: NDArray[np.floating], class_ids: NDArray[np.int64], category_set: CategorySet
) -> tuple[NDArray[np.floating], NDArray[np.floating]]:
    """``RTs`` ``(N, 4, 4)`` and ``scales`` ``(N, 3)`` with the rows of each class whose symmetry axis is x or z
    relabelled so that it is y (copies; the inputs when no class has such an axis)."""
    if not category_set.axes:
        return RTs, scales
    RTs, scales = RTs.copy(), scales.copy()
    for c, axis in category_set.axes:
        rows = class_ids == c + 1
        perm = axis_permutation(axis)
        RTs[rows, :3, :3] = RTs[rows][:, :3, perm]
        scales[rows] = scales[rows][:, perm]
    return RTs, scales


def _rotated(RTs: NDArray[np.floating], g: NDArray[np.float64]) -> NDArray[np.float64]:
    """``RTs`` ``(K, 4, 4)`` with their ``sR`` block times ``g`` ``(3, 3)`` on the right (an equivalent pose)."""
    out = RTs.astype(np.float64)
    out[:, :3, :3] = out[:, :3, :3] @ g
    return out


def _discrete_rows(
    gt_cls: NDArray[np.int64], category_set: CategorySet
) -> list[tuple[NDArray[np.bool_], NDArray[np.float64]]]:
    """``(pairs of the class, its group (G, 3, 3))`` for every class of ``gt_cls`` ``(K,)`` with a discrete group."""
    out = []
    for c, _ in category_set.groups:
        rows = gt_cls == c + 1
        if rows.any():
            group = category_set.group(c)
            assert group is not None
            out.append((rows, group))
    return out


def discrete_pair_iou(
    pair_iou_values: NDArray[np.floating],
    pred_RTs: NDArray[np.floating],
    pred_scales: NDArray[np.floating],
    gt_RTs: NDArray[np.floating],
    gt_scales: NDArray[np.floating],
    gt_cls: NDArray[np.int64],
    category_set: CategorySet,
    method: IouMethod,
) -> NDArray[np.floating]:
    """``pair_iou_values`` ``(K,)`` of aligned pairs (``(K, 4, 4)`` RTs, ``(K, 3)`` scales, GT class ``(K,)``), each
    pair of a class with a discrete group raised to its best IoU over the prediction's ``R g``."""
    out = pair_iou_values
    for rows, group in _discrete_rows(gt_cls, category_set):
        out = out.copy()
        no_yaw = np.zeros(int(rows.sum()), dtype=bool)
        for g in group[1:]:
            iou = pair_iou(_rotated(pred_RTs[rows], g), pred_scales[rows], gt_RTs[rows], gt_scales[rows], no_yaw,
                           method)  # fmt: skip
            out[rows] = np.maximum(out[rows], iou)
    return out


def discrete_rotation_error_deg(
    degrees: NDArray[np.float64],
    pred_RTs: NDArray[np.floating],
    gt_RTs: NDArray[np.floating],
    gt_cls: NDArray[np.int64],
    category_set: CategorySet,
) -> NDArray[np.float64]:
    """``degrees`` ``(K,)`` of aligned pairs, each pair of a class with a discrete group lowered to its least
    geodesic angle to the GT's ``R g``."""
    out = degrees
    for rows, group in _discrete_rows(gt_cls, category_set):
        out = out.copy()
        no_axis = np.zeros(int(rows.sum()), dtype=bool)
        for g in group[1:]:
            out[rows] = np.minimum(out[rows], rotation_error_deg(pred_RTs[rows], _rotated(gt_RTs[rows], g), no_axis))
    return out
