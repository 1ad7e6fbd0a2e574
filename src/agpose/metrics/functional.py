"""Functional core of the NOCS pose evaluation (REAL275 / CAMERA25 mAP), vectorised numpy.

Everything here is a plain function on arrays. The protocol, with every quirk it reproduces, is written up
in ``docs/nocs-metric.md`` of the shared docs; the short version:

* 3D IoU (three variants, see :data:`agpose.metrics.boxes.IOU_METHODS`), stored as float32, with a 20-step
  search over rotations of the *prediction* about its own y axis for symmetric pairs (NOCS: bottle, bowl, can,
  and a mug whose GT handle is hidden; HouseCat6D: bottle, can, glass; a set of your own's other axes and
  discrete groups: :mod:`agpose.metrics.symmetry`);
* greedy matching per image and class, predictions by descending score, a match needs IoU strictly above
  the threshold (compared in float32);
* the pose metrics use only the predictions and GTs matched at IoU 0.10, matched again greedily by
  degrees + centimetres with inclusive thresholds (a NaN angle passes every degree threshold);
* VOC all-point AP with float32 recall, and a mean over the classes (six for NOCS, ten for HouseCat6D) that is
  not NaN-aware.

The box geometry is in :mod:`agpose.metrics.boxes` and the pose errors in :mod:`agpose.metrics.pose_errors`;
this module holds the matching and the AP protocol; the benchmark (``category_set``, default NOCS) is described
in :mod:`agpose.metrics.categories`. Conventions: class ids are 1-based in this module (NOCS: 1 bottle ... 6 mug;
HouseCat6D: 1 box ... 10 tube); ``RTs`` are 4x4 similarity transforms ``[s*R | t]`` (t in metres) whose last row
is exactly ``0, 0, 0, 1``; ``scales`` are the unit-norm box extents (the metric box is ``s * scales``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agpose.geometry import CATEGORY_SETS, CategorySet
from agpose.metrics.boxes import IouMethod, check_iou_method, is_symmetric_pair, pair_iou_by_index
from agpose.metrics.categories import (
    CategorySetLike,
    default_shift_thresholds,
    handle_class_id,
    resolve_category_set,
)
from agpose.metrics.pose_errors import rotation_error_deg, translation_error_cm
from agpose.metrics.symmetry import discrete_pair_iou, discrete_rotation_error_deg, in_axis_frames

__all__ = [
    "IOU_THRESHOLDS",
    "DEGREE_THRESHOLDS",
    "METRIC_NAMES",
    "ALL_METRIC_NAMES",
    "TEN_CM_METRIC_NAMES",
    "IOU_METRIC_NAMES",
    "POSE_METRIC_NAMES",
    "NOCSEvaluation",
    "greedy_match_by_iou",
    "greedy_match_by_pose",
    "average_precision",
    "nocs_evaluate",
    "to_flat_dict",
]

#: The thresholds AG-Pose's ``evaluate()`` passes; the evaluator appends 360 degrees and 100 cm. HouseCat6D's
#: ``evaluate_housecat`` passes the same but shifts ``(2, 5, 10)`` (:func:`default_shift_thresholds`).
IOU_THRESHOLDS: tuple[float, ...] = (0.10, 0.25, 0.50, 0.75)
DEGREE_THRESHOLDS: tuple[float, ...] = (5, 10)
NO_DEGREE_LIMIT = 360
NO_SHIFT_LIMIT = 100
POSE_IOU_THRESHOLD = 0.1

#: Flat metric names, in report order.
IOU_METRIC_NAMES: tuple[str, ...] = ("IoU10", "IoU25", "IoU50", "IoU75")
POSE_METRIC_NAMES: tuple[str, ...] = (
    "5deg2cm",
    "5deg5cm",
    "10deg2cm",
    "10deg5cm",
    "5deg",
    "10deg",
    "2cm",
    "5cm",
)
#: The columns of the papers' tables (AG-Pose's, and its released README's): what the console table shows.
TABLE_METRIC_NAMES: tuple[str, ...] = ("IoU25", "IoU50", "IoU75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm")
METRIC_NAMES: tuple[str, ...] = IOU_METRIC_NAMES + POSE_METRIC_NAMES
#: The pose metrics at 10 cm, present where the shift grid has 10 (HouseCat6D's default).
TEN_CM_METRIC_NAMES: tuple[str, ...] = ("5deg10cm", "10deg10cm", "10cm")
#: Every flat metric name, in report order (:func:`to_flat_dict` writes those whose thresholds are in the grids).
ALL_METRIC_NAMES: tuple[str, ...] = IOU_METRIC_NAMES + (
    "5deg2cm",
    "5deg5cm",
    "5deg10cm",
    "10deg2cm",
    "10deg5cm",
    "10deg10cm",
    "5deg",
    "10deg",
    "2cm",
    "5cm",
    "10cm",
)
#: (degree, cm) of each pose metric; 360 / 100 mean "no limit".
_POSE_METRIC_THRESHOLDS = {
    "5deg2cm": (5, 2),
    "5deg5cm": (5, 5),
    "10deg2cm": (10, 2),
    "10deg5cm": (10, 5),
    "5deg": (5, NO_SHIFT_LIMIT),
    "10deg": (10, NO_SHIFT_LIMIT),
    "2cm": (NO_DEGREE_LIMIT, 2),
    "5cm": (NO_DEGREE_LIMIT, 5),
    "5deg10cm": (5, 10),
    "10deg10cm": (10, 10),
    "10cm": (NO_DEGREE_LIMIT, 10),
}

#: Number of NOCS classes; AP rows are 0 background, 1..n the classes, n + 1 the mean (n = 10 for HouseCat6D).

_Index = NDArray[np.intp]
_ScalarT = TypeVar("_ScalarT", bound=np.generic)


# --------------------------------------------------------------------------------------------------
# Matching and AP
# --------------------------------------------------------------------------------------------------


def _greedy(order: _Index, eligible: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Greedy assignment in blocks of same-sized groups.

    order ``(B, nP, nG)``: for each prediction (rows already in processing order) the GT columns in the order
    they are tried; eligible ``(T, B, nP, nG)``: in that order, whether the GT would be taken if free.
    Each prediction takes the first free eligible GT. Returns pred_match ``(T, B, nP)`` (GT column or -1)
    and gt_match ``(T, B, nG)`` (prediction row or -1).
    """
    T, B, nP, nG = eligible.shape
    gt_match = np.full((T, B, nG), -1, dtype=np.int64)
    pred_match = np.full((T, B, nP), -1, dtype=np.int64)
    tt, bb = np.meshgrid(np.arange(T), np.arange(B), indexing="ij")
    for p in range(nP):
        tried = np.broadcast_to(order[:, p, :], (T, B, nG))
        free = np.take_along_axis(gt_match, tried, axis=-1) < 0
        cand = eligible[:, :, p, :] & free
        has = cand.any(axis=-1)
        g = tried[tt, bb, cand.argmax(axis=-1)]
        pred_match[:, :, p] = np.where(has, g, -1)
        gt_match[tt[has], bb[has], g[has]] = p
    return pred_match, gt_match


def greedy_match_by_iou(
    overlaps: ArrayLike, thresholds: Sequence[float]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The reference's IoU matching for a block of same-sized (image, class) groups.

    Args:
        overlaps: ``(B, nP, nG)`` float32 IoU, predictions already sorted by descending score.
        thresholds: IoU thresholds; compared in float32 (numpy >= 2 semantics), a match needs IoU > threshold.
    Returns:
        pred_match ``(T, B, nP)``, gt_match ``(T, B, nG)`` (indices into the group, -1 unmatched).
    """
    overlaps = np.asarray(overlaps, dtype=np.float32)
    order = np.argsort(overlaps, axis=-1)[..., ::-1]  # reversed default argsort, as the reference
    s = np.take_along_axis(overlaps, order, axis=-1)
    thr = np.asarray([np.float32(t) for t in thresholds], dtype=np.float32)
    # Walking down the sorted list: taken GTs are skipped, the first free one below the threshold stops the
    # walk, one equal to it is passed over. As the list is sorted, this takes the first free GT above it.
    eligible = s[None] > thr[:, None, None, None]
    return _greedy(order, eligible)


def greedy_match_by_pose(
    deg: NDArray[np.float64],
    cm: NDArray[np.float64],
    degree_thresholds: Sequence[float],
    shift_thresholds: Sequence[float],
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The reference's pose matching for a block of same-sized groups of kept pairs.

    Args:
        deg, cm: ``(B, k, k)`` errors, predictions sorted by descending score.
    Returns:
        pred_match ``(D, S, B, k)``, gt_match ``(D, S, B, k)``.
    """
    order = np.argsort(deg + cm, axis=-1)  # ascending deg + cm sum, NaN last
    sd = np.take_along_axis(deg, order, axis=-1)
    sc = np.take_along_axis(cm, order, axis=-1)
    D = np.asarray(degree_thresholds, dtype=np.float64)
    S = np.asarray(shift_thresholds, dtype=np.float64)
    # Inclusive thresholds that skip (not stop); NaN > x is False, so a NaN angle passes.
    ok_d = ~(sd[None] > D[:, None, None, None])  # (D, B, k, k)
    ok_s = ~(sc[None] > S[:, None, None, None])  # (S, B, k, k)
    eligible = (ok_d[:, None] & ok_s[None]).reshape((len(D) * len(S),) + deg.shape)
    pm, gm = _greedy(order, eligible)
    return pm.reshape(len(D), len(S), *pm.shape[1:]), gm.reshape(len(D), len(S), *gm.shape[1:])


def average_precision(tp: ArrayLike, scores: ArrayLike, n_gt: int) -> NDArray[np.float64]:
    """VOC all-point AP, exactly as ``compute_ap_from_matches_scores``.

    Args:
        tp: ``(T, n)`` bool, whether each prediction is a true positive, for T threshold settings.
        scores: ``(n,)`` scores (float64 ranking, reversed default argsort as the reference).
        n_gt: number of GTs (0 gives NaN when there are predictions, as the reference).
    Returns:
        ``(T,)`` AP.
    """
    tp = np.atleast_2d(np.asarray(tp, dtype=bool))
    order = np.argsort(np.asarray(scores, dtype=np.float64))[::-1]
    tp = tp[:, order]
    n = tp.shape[1]
    cum = np.cumsum(tp, axis=1)
    precision = cum / (np.arange(n) + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        recall = cum.astype(np.float32) / np.float32(n_gt)
    T = len(tp)
    precision = np.concatenate([np.zeros((T, 1)), precision, np.zeros((T, 1))], axis=1)
    recall = np.concatenate([np.zeros((T, 1)), recall, np.ones((T, 1))], axis=1)
    precision = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]
    out = np.empty(T)
    for t in range(T):
        r, p = recall[t], precision[t]
        i = np.where(r[:-1] != r[1:])[0] + 1
        out[t] = np.sum((r[i] - r[i - 1]) * p[i])
    return out


# --------------------------------------------------------------------------------------------------
# The whole protocol
# --------------------------------------------------------------------------------------------------


@dataclass
class NOCSEvaluation:
    """Output of :func:`nocs_evaluate`, in the reference's layout.

    ``iou_aps`` is ``(n + 2, T)`` and ``pose_aps`` ``(n + 2, D, S)`` for the n classes of ``category_set``: row 0
    background (0), rows 1..n the classes, row n + 1 the mean (NOCS: 8 rows, HouseCat6D: 12).
    ``degree_thresholds`` / ``shift_thresholds`` include the appended 360 / 100.
    With ``details``: global match indices per prediction / GT row (-1 unmatched, -2 not in the pose set)
    and every same-class (pred, GT) pair inside an image with its IoU (before float32 rounding) and errors.
    """

    iou_aps: NDArray[np.float64]
    pose_aps: NDArray[np.float64] | None
    iou_thresholds: NDArray[np.float64]
    degree_thresholds: NDArray[np.float64]
    shift_thresholds: NDArray[np.float64]
    details: dict[str, NDArray[np.generic]] = field(default_factory=dict)
    category_set: CategorySet = CATEGORY_SETS["nocs"]


@dataclass(frozen=True)
class _Grids:
    """Threshold grids of one evaluation: ``iou`` (T,), ``degrees`` (D,) and ``shifts`` (S,) with the
    appended 360 / 100, and ``pose_index``, the position in ``iou`` of the IoU whose matches the pose APs use."""

    iou: list[float]
    degrees: list[float]
    shifts: list[float]
    pose_index: int


def _threshold_grids(
    iou_thresholds: Sequence[float],
    degree_thresholds: Sequence[float],
    shift_thresholds: Sequence[float] | None,
    iou_pose_threshold: float,
    category_set: CategorySet,
) -> _Grids:
    """The grids as float lists, with the no-limit degree / shift appended; checks the pose IoU is in the grid.
    ``shift_thresholds`` None is the benchmark's grid (:func:`default_shift_thresholds`)."""
    if shift_thresholds is None:
        shift_thresholds = default_shift_thresholds(category_set)
    iou = [float(t) for t in iou_thresholds]
    if iou_pose_threshold not in iou:
        raise ValueError(f"iou_pose_threshold {iou_pose_threshold} must be one of iou_thresholds {iou}")
    return _Grids(
        iou=iou,
        degrees=[float(d) for d in degree_thresholds] + [float(NO_DEGREE_LIMIT)],
        shifts=[float(s) for s in shift_thresholds] + [float(NO_SHIFT_LIMIT)],
        pose_index=iou.index(iou_pose_threshold),
    )


@dataclass(frozen=True)
class _Block:
    """Same-sized (image, class) groups: ``pred_rows`` ``(B, a)`` by descending score, ``gt_rows`` ``(B, b)``
    in input order; their ``B * a * b`` pairs (pred-major) start at ``offset`` of the pair arrays."""

    pred_rows: _Index
    gt_rows: _Index
    offset: int


def _group_rows(keys: NDArray[np.int64]) -> tuple[_Index, NDArray[np.int64], _Index, _Index]:
    """Rows ``(N,)`` grouped by key: stable sort order, unique keys, start of each group in it, group sizes."""
    order = np.argsort(keys, kind="stable")
    unique, start, count = np.unique(keys[order], return_index=True, return_counts=True)
    return order, unique, start, count


def _sort_groups_by_score(
    order: _Index, start: _Index, count: _Index, scores: NDArray[np.floating]
) -> tuple[_Index, _Index]:
    """Prediction rows group-major with descending score inside each group ``(P,)``, and each row's rank in it."""
    sorted_rows = np.empty(len(order), dtype=np.int64)
    rank = np.empty(len(order), dtype=np.int64)
    for size in np.unique(count):
        starts = start[count == size]
        slots = starts[:, None] + np.arange(size)
        rows = order[slots]  # (groups, size)
        by_score = np.argsort(scores[rows], axis=-1)[:, ::-1]
        group_sorted = np.take_along_axis(rows, by_score, axis=-1)
        sorted_rows[slots] = group_sorted
        rank[group_sorted] = np.arange(size)
    return sorted_rows, rank


def _pair_blocks(
    gt_keys: NDArray[np.int64], pred_keys: NDArray[np.int64], pred_scores: NDArray[np.floating]
) -> tuple[list[_Block], _Index, _Index, _Index]:
    """Every (pred, GT) pair of the same image and class, in blocks of same-sized groups.

    Keys ``(G,)`` / ``(P,)`` are ``image * (n_classes + 1) + class``. Returns the blocks, the pair rows
    ``pair_pred``, ``pair_gt`` ``(K,)`` (block by block, each block pred-major) and each prediction's rank by
    descending score inside its group ``(P,)``.
    """
    gt_order, gt_unique, gt_start, gt_count = _group_rows(gt_keys)
    pred_order, pred_unique, pred_start, pred_count = _group_rows(pred_keys)
    pred_sorted, rank = _sort_groups_by_score(pred_order, pred_start, pred_count, pred_scores)
    _, gt_group, pred_group = np.intersect1d(gt_unique, pred_unique, assume_unique=True, return_indices=True)
    n_pred, n_gt = pred_count[pred_group], gt_count[gt_group]
    pred_first, gt_first = pred_start[pred_group], gt_start[gt_group]
    size_key = n_pred * (len(gt_keys) + 1) + n_gt
    blocks: list[_Block] = []
    pair_pred: list[_Index] = []
    pair_gt: list[_Index] = []
    offset = 0
    for key in np.unique(size_key):
        groups = np.flatnonzero(size_key == key)
        a, b = int(n_pred[groups[0]]), int(n_gt[groups[0]])
        pred_rows = pred_sorted[pred_first[groups][:, None] + np.arange(a)]  # (B, a) by descending score
        gt_rows = gt_order[gt_first[groups][:, None] + np.arange(b)]  # (B, b) in input order
        pair_pred.append(np.broadcast_to(pred_rows[:, :, None], (len(groups), a, b)).ravel())
        pair_gt.append(np.broadcast_to(gt_rows[:, None, :], (len(groups), a, b)).ravel())
        blocks.append(_Block(pred_rows, gt_rows, offset))
        offset += len(groups) * a * b
    empty = np.zeros(0, np.int64)
    return (
        blocks,
        np.concatenate(pair_pred) if pair_pred else empty,
        np.concatenate(pair_gt) if pair_gt else empty,
        rank,
    )


def _block_view(values: NDArray[_ScalarT], block: _Block) -> NDArray[_ScalarT]:
    """A block's slice of per-pair values ``(K,)`` as ``(B, a, b)``."""
    n_groups, a = block.pred_rows.shape
    b = block.gt_rows.shape[1]
    return values[block.offset : block.offset + n_groups * a * b].reshape(n_groups, a, b)


def _to_global(local: NDArray[np.int64], rows: _Index, group_axis: int) -> NDArray[np.int64]:
    """Match indices into the groups (``-1`` unmatched) as the matched global rows; ``rows`` ``(B, n)``.

    ``local`` has the group index on axis ``group_axis`` and the indices into ``rows`` as values.
    """
    group = np.arange(rows.shape[0]).reshape((-1,) + (1,) * (local.ndim - 1 - group_axis))
    out: NDArray[np.int64] = np.where(local >= 0, rows[group, np.maximum(local, 0)], -1)
    return out


def _match_by_iou(
    blocks: list[_Block], overlaps: NDArray[np.float32], thresholds: list[float], n_pred: int, n_gt: int
) -> tuple[NDArray[np.int64], NDArray[np.int64], list[tuple[NDArray[np.int64], NDArray[np.int64]]]]:
    """Greedy IoU matching of every block at every threshold.

    Returns the matched GT row of each prediction ``(P, T)`` and the matched prediction row of each GT
    ``(G, T)`` (-1 unmatched), and per block its in-group matches ``(T, B, a)``, ``(T, B, b)``.
    """
    n_thr = len(thresholds)
    pred_match = np.full((n_pred, n_thr), -1, dtype=np.int64)
    gt_match = np.full((n_gt, n_thr), -1, dtype=np.int64)
    threshold_index = np.arange(n_thr)[:, None, None]
    local: list[tuple[NDArray[np.int64], NDArray[np.int64]]] = []
    for block in blocks:
        pred_local, gt_local = greedy_match_by_iou(_block_view(overlaps, block), thresholds)
        pred_rows = block.pred_rows[None].repeat(n_thr, 0)
        gt_rows = block.gt_rows[None].repeat(n_thr, 0)
        pred_match[pred_rows, np.broadcast_to(threshold_index, pred_local.shape)] = _to_global(
            pred_local, block.gt_rows, 1
        )
        gt_match[gt_rows, np.broadcast_to(threshold_index, gt_local.shape)] = _to_global(gt_local, block.pred_rows, 1)
        local.append((pred_local, gt_local))
    return pred_match, gt_match, local


def _match_by_pose(
    blocks: list[_Block],
    iou_local: list[tuple[NDArray[np.int64], NDArray[np.int64]]],
    pair_deg: NDArray[np.float64],
    pair_cm: NDArray[np.float64],
    grids: _Grids,
    n_pred: int,
    n_gt: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Greedy pose matching of the predictions and GTs matched at the pose IoU threshold, block by block.

    Returns the matched GT row of each prediction ``(P, D, S)`` and the matched prediction row of each GT
    ``(G, D, S)``: -1 unmatched, -2 not matched at the pose IoU threshold (not in the pose set).
    """
    shape = (len(grids.degrees), len(grids.shifts))
    pred_match = np.full((n_pred, *shape), -2, dtype=np.int64)
    gt_match = np.full((n_gt, *shape), -2, dtype=np.int64)
    for block, (pred_local, gt_local) in zip(blocks, iou_local):
        a, b = block.pred_rows.shape[1], block.gt_rows.shape[1]
        pred_kept = pred_local[grids.pose_index] >= 0  # (B, a)
        gt_kept = gt_local[grids.pose_index] >= 0  # (B, b)
        n_kept = pred_kept.sum(axis=1)
        for k in np.unique(n_kept[n_kept > 0]):
            groups = np.flatnonzero(n_kept == k)
            pred_cols = np.argsort(~pred_kept[groups], axis=1, kind="stable")[:, :k]  # kept preds, score order
            gt_cols = np.argsort(~gt_kept[groups], axis=1, kind="stable")[:, :k]  # kept GTs, input order
            pairs = block.offset + groups[:, None, None] * a * b + pred_cols[:, :, None] * b + gt_cols[:, None, :]
            pred_pose, gt_pose = greedy_match_by_pose(pair_deg[pairs], pair_cm[pairs], grids.degrees, grids.shifts)
            pred_rows = block.pred_rows[groups[:, None], pred_cols]  # (Bk, k)
            gt_rows = block.gt_rows[groups[:, None], gt_cols]
            pred_match[pred_rows] = np.moveaxis(_to_global(pred_pose, gt_rows, 2), (0, 1), (-2, -1))
            gt_match[gt_rows] = np.moveaxis(_to_global(gt_pose, pred_rows, 2), (0, 1), (-2, -1))
    return pred_match, gt_match


def _evaluation_order(
    gt_image: NDArray[np.int64], pred_image: NDArray[np.int64], pred_cls: NDArray[np.int64], rank: _Index
) -> _Index:
    """Prediction rows ``(P,)`` in the reference's accumulation order: by class, images in order, by score."""
    image_rank = np.unique(np.concatenate([gt_image, pred_image]), return_inverse=True)[1][len(gt_image) :]
    return np.lexsort((rank, image_rank, pred_cls))


def _iou_aps(
    order: _Index,
    pred_cls: NDArray[np.int64],
    gt_cls: NDArray[np.int64],
    pred_scores: NDArray[np.floating],
    pred_match: NDArray[np.int64],
    n_classes: int,
) -> NDArray[np.float64]:
    """IoU APs ``(n_classes + 2, T)`` (background, classes, mean) from the IoU matches ``(P, T)``; ``order``
    ``(P,)``."""
    aps = np.zeros((n_classes + 2, pred_match.shape[1]))
    for c in range(1, n_classes + 1):
        rows = order[pred_cls[order] == c]
        scores = pred_scores[rows].astype(np.float64)
        aps[c] = average_precision((pred_match[rows] > -1).T, scores, int(np.sum(gt_cls == c)))
    aps[-1, :] = np.mean(aps[1:-1, :], axis=0)
    return aps


def _pose_aps(
    order: _Index,
    pred_cls: NDArray[np.int64],
    gt_cls: NDArray[np.int64],
    pred_scores: NDArray[np.floating],
    pred_match: NDArray[np.int64],
    gt_match: NDArray[np.int64],
    n_classes: int,
) -> NDArray[np.float64]:
    """Pose APs ``(n_classes + 2, D, S)`` from the pose matches ``(P, D, S)`` / ``(G, D, S)``; ``order`` ``(P,)``."""
    n_deg, n_shift = pred_match.shape[1:]
    aps = np.zeros((n_classes + 2, n_deg, n_shift))
    for c in range(1, n_classes + 1):
        rows = order[pred_cls[order] == c]
        kept = rows[pred_match[rows, 0, 0] > -2]
        n_kept = int(np.sum((gt_cls == c) & (gt_match[:, 0, 0] > -2)))
        tp = (pred_match[kept] > -1).reshape(len(kept), n_deg * n_shift).T
        aps[c] = average_precision(tp, pred_scores[kept].astype(np.float64), n_kept).reshape(n_deg, n_shift)
    for i in range(n_deg):
        for j in range(n_shift):
            aps[-1, i, j] = np.mean(aps[1:-1, i, j])
    return aps


def _handle_visibility(
    gt_cls: NDArray[np.int64], visibility: ArrayLike, iou: IouMethod, category_set: CategorySet
) -> NDArray[np.int64]:
    """GT handle visibility ``(G,)``: only the handle class (the NOCS mug) uses it; 1 for the other classes, for
    every class in CATRE, and for every class of a set without a handle class (HouseCat6D sets all to 1)."""
    handle = handle_class_id(category_set)
    if handle is None or iou == "catre":
        return np.ones(len(gt_cls), dtype=np.int64)
    visible: NDArray[np.int64] = np.where(gt_cls == handle, np.asarray(visibility).astype(np.int64), 1)
    return visible


def _pair_pose_errors(
    pred_RTs: NDArray[np.floating],
    gt_RTs: NDArray[np.floating],
    gt_cls: NDArray[np.int64],
    visible: NDArray[np.int64],
    category_set: CategorySet,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Degree and cm errors ``(K,)`` of aligned pairs ``(K, 4, 4)``; symmetric by the GT's class and visibility."""
    symmetric = is_symmetric_pair(gt_cls, visible, "nocs", category_set)
    degrees = rotation_error_deg(pred_RTs, gt_RTs, symmetric)
    if category_set.groups:
        degrees = discrete_rotation_error_deg(degrees, pred_RTs, gt_RTs, gt_cls, category_set)
    return degrees, translation_error_cm(pred_RTs, gt_RTs)


def nocs_evaluate(
    gt_image: ArrayLike,
    gt_class_ids: ArrayLike,
    gt_RTs: ArrayLike,
    gt_scales: ArrayLike,
    gt_handle_visibility: ArrayLike,
    pred_image: ArrayLike,
    pred_class_ids: ArrayLike,
    pred_RTs: ArrayLike,
    pred_scales: ArrayLike,
    pred_scores: ArrayLike,
    *,
    iou: IouMethod = "nocs",
    category_set: CategorySetLike = "nocs",
    iou_thresholds: Sequence[float] = IOU_THRESHOLDS,
    degree_thresholds: Sequence[float] = DEGREE_THRESHOLDS,
    shift_thresholds: Sequence[float] | None = None,
    iou_pose_threshold: float = POSE_IOU_THRESHOLD,
    details: bool = False,
) -> NOCSEvaluation:
    """The NOCS evaluation (``compute_independent_mAP`` / ``compute_CATRE_IoU``) on flattened rows.

    Each row carries the index of its image (``gt_image`` (G,), ``pred_image`` (P,): int, images are taken in
    increasing index order, rows of an image in their given order). Class ids are the 1-based ids of
    ``category_set`` (``"nocs"``, default, ``"housecat6d"`` or a :class:`agpose.geometry.CategorySet`: classes,
    symmetric ones, handle rule, see :mod:`agpose.metrics.categories`); RTs ``(N, 4, 4)``, scales ``(N, 3)``.
    ``shift_thresholds`` None is the benchmark's grid (NOCS 2, 5 cm; HouseCat6D 2, 5, 10 cm). Inputs are
    assumed valid (see :func:`agpose.metrics.evaluate.flatten_results`). ``iou="catre"`` and ``"exact"`` compute no
    pose metrics (``pose_aps`` is None), as the CATRE reference.
    """
    iou = check_iou_method(iou)
    cs = resolve_category_set(category_set)
    grids = _threshold_grids(iou_thresholds, degree_thresholds, shift_thresholds, iou_pose_threshold, cs)
    gt_img, pred_img = np.asarray(gt_image, dtype=np.int64), np.asarray(pred_image, dtype=np.int64)
    gt_cls = np.asarray(gt_class_ids).astype(np.int64)
    pred_cls = np.asarray(pred_class_ids).astype(np.int64)
    gt_rt, pred_rt = np.asarray(gt_RTs), np.asarray(pred_RTs)
    gt_sc, pred_sc = np.asarray(gt_scales), np.asarray(pred_scales)
    gt_rt, gt_sc = in_axis_frames(gt_rt, gt_sc, gt_cls, cs)
    pred_rt, pred_sc = in_axis_frames(pred_rt, pred_sc, pred_cls, cs)
    scores = np.asarray(pred_scores)
    visible = _handle_visibility(gt_cls, gt_handle_visibility, iou, cs)
    return _evaluate_rows(
        gt_img, gt_cls, gt_rt, gt_sc, visible, pred_img, pred_cls, pred_rt, pred_sc, scores, iou, cs, grids, details
    )


def _pair_ious(
    pred_rt: NDArray[np.floating],
    pred_sc: NDArray[np.floating],
    gt_rt: NDArray[np.floating],
    gt_sc: NDArray[np.floating],
    gt_cls: NDArray[np.int64],
    pair_pred: _Index,
    pair_gt: _Index,
    symmetric: NDArray[np.bool_],
    iou: IouMethod,
    cs: CategorySet,
) -> NDArray[np.floating]:
    """IoU ``(K,)`` of the index pairs: the yaw search for ``symmetric`` ones, the best over a discrete group's."""
    pair_ious = pair_iou_by_index(pred_rt, pred_sc, gt_rt, gt_sc, pair_pred, pair_gt, symmetric, iou)
    if not cs.groups:
        return pair_ious
    return discrete_pair_iou(
        pair_ious, pred_rt[pair_pred], pred_sc[pair_pred], gt_rt[pair_gt], gt_sc[pair_gt], gt_cls[pair_gt], cs, iou
    )


def _evaluate_rows(
    gt_img: NDArray[np.int64],
    gt_cls: NDArray[np.int64],
    gt_rt: NDArray[np.floating],
    gt_sc: NDArray[np.floating],
    visible: NDArray[np.int64],
    pred_img: NDArray[np.int64],
    pred_cls: NDArray[np.int64],
    pred_rt: NDArray[np.floating],
    pred_sc: NDArray[np.floating],
    scores: NDArray[np.floating],
    iou: IouMethod,
    cs: CategorySet,
    grids: _Grids,
    details: bool,
) -> NOCSEvaluation:
    """:func:`nocs_evaluate` of its inputs as arrays (``visible``: the GT handle visibility the metric uses)."""
    n_classes = len(cs.categories)
    n_keys = n_classes + 1
    blocks, pair_pred, pair_gt, rank = _pair_blocks(gt_img * n_keys + gt_cls, pred_img * n_keys + pred_cls, scores)
    symmetric = is_symmetric_pair(gt_cls[pair_gt], visible[pair_gt], iou, cs)
    pair_ious = _pair_ious(pred_rt, pred_sc, gt_rt, gt_sc, gt_cls, pair_pred, pair_gt, symmetric, iou, cs)
    pred_iou_match, gt_iou_match, iou_local = _match_by_iou(
        blocks, pair_ious.astype(np.float32), grids.iou, len(pred_cls), len(gt_cls)
    )
    order = _evaluation_order(gt_img, pred_img, pred_cls, rank)
    out = NOCSEvaluation(
        _iou_aps(order, pred_cls, gt_cls, scores, pred_iou_match, n_classes),
        None,
        np.asarray(grids.iou),
        np.asarray(grids.degrees),
        np.asarray(grids.shifts),
        category_set=cs,
    )
    if details:
        out.details = dict(
            pred_iou_match=pred_iou_match,
            gt_iou_match=gt_iou_match,
            pair_pred=pair_pred,
            pair_gt=pair_gt,
            pair_iou=pair_ious,
            pair_symmetric=symmetric,
        )
    if iou != "nocs":
        return out

    pair_deg, pair_cm = _pair_pose_errors(pred_rt[pair_pred], gt_rt[pair_gt], gt_cls[pair_gt], visible[pair_gt], cs)
    pred_pose_match, gt_pose_match = _match_by_pose(
        blocks, iou_local, pair_deg, pair_cm, grids, len(pred_cls), len(gt_cls)
    )
    out.pose_aps = _pose_aps(order, pred_cls, gt_cls, scores, pred_pose_match, gt_pose_match, n_classes)
    if details:
        out.details.update(
            pred_pose_match=pred_pose_match, gt_pose_match=gt_pose_match, pair_deg=pair_deg, pair_cm=pair_cm
        )
    return out


def to_flat_dict(ev: NOCSEvaluation) -> dict[str, float]:
    """The flat ``"{name}/{metric}"`` dict (fractions) of an evaluation with the standard thresholds.

    name is a category of ``ev.category_set`` or ``mean``; metric is in :data:`ALL_METRIC_NAMES`, where its
    thresholds are in the evaluation's grids (IoU metrics only without pose APs). The NOCS default grids give
    :data:`METRIC_NAMES`; HouseCat6D's add :data:`TEN_CM_METRIC_NAMES`.
    """
    n_classes = len(ev.category_set.categories)
    names = list(ev.category_set.categories) + ["mean"]
    rows = list(range(1, n_classes + 2))
    iou_t = [float(t) for t in ev.iou_thresholds]
    deg, cm = [float(d) for d in ev.degree_thresholds], [float(s) for s in ev.shift_thresholds]
    pose_metrics = [m for m in ALL_METRIC_NAMES if m in _POSE_METRIC_THRESHOLDS]
    out: dict[str, float] = {}
    for name, r in zip(names, rows):
        for metric, thr in zip(IOU_METRIC_NAMES, IOU_THRESHOLDS):
            if thr in iou_t:
                out[f"{name}/{metric}"] = float(ev.iou_aps[r, iou_t.index(thr)])
        if ev.pose_aps is None:
            continue
        for metric in pose_metrics:
            d, s = _POSE_METRIC_THRESHOLDS[metric]
            if d in deg and s in cm:
                out[f"{name}/{metric}"] = float(ev.pose_aps[r, deg.index(d), cm.index(s)])
    return out
