"""Functional core of the NOCS pose evaluation (REAL275 / CAMERA25 mAP), vectorised numpy.

Everything here is a plain function on arrays. The protocol, with every quirk it reproduces, is written up
in ``docs/nocs-metric.md`` of the shared docs; the short version:

* 3D IoU (three variants, see :data:`agpose.metrics.boxes.IOU_METHODS`), stored as float32, with a 20-step
  search over rotations of the *prediction* about its own y axis for symmetric pairs (bottle, bowl, can, and a
  mug whose GT handle is hidden);
* greedy matching per image and class, predictions by descending score, a match needs IoU strictly above
  the threshold (compared in float32);
* the pose metrics use only the predictions and GTs matched at IoU 0.10, matched again greedily by
  degrees + centimetres with inclusive thresholds (a NaN angle passes every degree threshold);
* VOC all-point AP with float32 recall, and a mean over the six classes that is not NaN-aware.

The box geometry is in :mod:`agpose.metrics.boxes` and the pose errors in :mod:`agpose.metrics.pose_errors`;
this module holds the matching and the AP protocol. Conventions: class ids are the 1-based NOCS ids (1 bottle
... 6 mug) in this module; ``RTs`` are 4x4 similarity transforms ``[s*R | t]`` (t in metres) whose last row
is exactly ``0, 0, 0, 1``; ``scales`` are the unit-norm box extents (the metric box is ``s * scales``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agpose.geometry import CATEGORIES, NOCS_MUG_ID
from agpose.metrics.boxes import IouMethod, check_iou_method, is_symmetric_pair, pair_iou_by_index
from agpose.metrics.pose_errors import rotation_error_deg, translation_error_cm

__all__ = [
    "IOU_THRESHOLDS",
    "DEGREE_THRESHOLDS",
    "SHIFT_THRESHOLDS",
    "METRIC_NAMES",
    "IOU_METRIC_NAMES",
    "POSE_METRIC_NAMES",
    "NUM_CLASSES",
    "NOCSEvaluation",
    "greedy_match_by_iou",
    "greedy_match_by_pose",
    "average_precision",
    "nocs_evaluate",
    "to_flat_dict",
]

#: The thresholds AG-Pose's ``evaluate()`` passes; the evaluator appends 360 degrees and 100 cm.
IOU_THRESHOLDS: tuple[float, ...] = (0.10, 0.25, 0.50, 0.75)
DEGREE_THRESHOLDS: tuple[float, ...] = (5, 10)
SHIFT_THRESHOLDS: tuple[float, ...] = (2, 5)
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
METRIC_NAMES: tuple[str, ...] = IOU_METRIC_NAMES + POSE_METRIC_NAMES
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
}

#: Number of object classes; AP rows are 0 background, 1..NUM_CLASSES the classes, NUM_CLASSES + 1 the mean.
NUM_CLASSES = len(CATEGORIES)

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

    ``iou_aps`` is ``(8, T)`` and ``pose_aps`` ``(8, D, S)``: row 0 background (0), rows 1..6 the classes,
    row 7 the mean. ``degree_thresholds`` / ``shift_thresholds`` include the appended 360 / 100.
    With ``details``: global match indices per prediction / GT row (-1 unmatched, -2 not in the pose set)
    and every same-class (pred, GT) pair inside an image with its IoU (before float32 rounding) and errors.
    """

    iou_aps: NDArray[np.float64]
    pose_aps: NDArray[np.float64] | None
    iou_thresholds: NDArray[np.float64]
    degree_thresholds: NDArray[np.float64]
    shift_thresholds: NDArray[np.float64]
    details: dict[str, NDArray[np.generic]] = field(default_factory=dict)


def _groups(gid: np.ndarray):
    order = np.argsort(gid, kind="stable")
    u, start, count = np.unique(gid[order], return_index=True, return_counts=True)
    return order, u, start, count


def nocs_evaluate(
    gt_image: np.ndarray,
    gt_class_ids: np.ndarray,
    gt_RTs: np.ndarray,
    gt_scales: np.ndarray,
    gt_handle_visibility: np.ndarray,
    pred_image: np.ndarray,
    pred_class_ids: np.ndarray,
    pred_RTs: np.ndarray,
    pred_scales: np.ndarray,
    pred_scores: np.ndarray,
    *,
    iou: IouMethod = "nocs",
    iou_thresholds: Sequence[float] = IOU_THRESHOLDS,
    degree_thresholds: Sequence[float] = DEGREE_THRESHOLDS,
    shift_thresholds: Sequence[float] = SHIFT_THRESHOLDS,
    iou_pose_threshold: float = POSE_IOU_THRESHOLD,
    details: bool = False,
) -> NOCSEvaluation:
    """The NOCS evaluation (``compute_independent_mAP`` / ``compute_CATRE_IoU``) on flattened rows.

    Each row carries the index of its image (``gt_image``, ``pred_image``: int, images are taken in increasing
    index order, rows of an image in their given order). Class ids are the 1-based NOCS ids. Inputs are
    assumed valid (see :func:`agpose.metrics.nocs.flatten_results` for the checks). ``iou="catre"`` and
    ``"exact"`` compute no pose metrics (``pose_aps`` is None), as the CATRE reference.
    """
    iou = check_iou_method(iou)
    iou_thresholds = [float(t) for t in iou_thresholds]
    want_pose = iou == "nocs"
    if iou_pose_threshold not in iou_thresholds:
        raise ValueError(f"iou_pose_threshold {iou_pose_threshold} must be one of iou_thresholds {iou_thresholds}")
    pose_t = iou_thresholds.index(iou_pose_threshold)
    deg_list = [float(d) for d in degree_thresholds] + [float(NO_DEGREE_LIMIT)]
    cm_list = [float(s) for s in shift_thresholds] + [float(NO_SHIFT_LIMIT)]
    T, D, S = len(iou_thresholds), len(deg_list), len(cm_list)

    gt_image = np.asarray(gt_image, dtype=np.int64)
    pred_image = np.asarray(pred_image, dtype=np.int64)
    gt_cls = np.asarray(gt_class_ids).astype(np.int64)
    pred_cls = np.asarray(pred_class_ids).astype(np.int64)
    gt_RTs, pred_RTs = np.asarray(gt_RTs), np.asarray(pred_RTs)
    gt_scales, pred_scales = np.asarray(gt_scales), np.asarray(pred_scales)
    pred_scores = np.asarray(pred_scores)
    # Handle visibility only matters for mugs; forced to 1 elsewhere (and for every class in CATRE).
    hv = np.where(gt_cls == NOCS_MUG_ID, np.asarray(gt_handle_visibility).astype(np.int64), 1)
    if iou == "catre":
        hv = np.ones_like(hv)
    G, P = len(gt_cls), len(pred_cls)
    ncls = NUM_CLASSES + 1

    # Group keys (image, class) and the per-group score order of the predictions.
    gt_order, gt_u, gt_start, gt_count = _groups(gt_image * ncls + gt_cls)
    p_order, p_u, p_start, p_count = _groups(pred_image * ncls + pred_cls)
    pred_sorted = np.empty(P, dtype=np.int64)  # group-major, descending score inside a group
    rank = np.empty(P, dtype=np.int64)
    for n in np.unique(p_count):
        st = p_start[p_count == n]
        rows = p_order[st[:, None] + np.arange(n)]
        o = np.argsort(pred_scores[rows], axis=-1)[:, ::-1]
        sorted_rows = np.take_along_axis(rows, o, axis=-1)
        pred_sorted[st[:, None] + np.arange(n)] = sorted_rows
        rank[sorted_rows] = np.arange(n)

    common, gi, pi = np.intersect1d(gt_u, p_u, assume_unique=True, return_indices=True)
    nP, nG = p_count[pi], gt_count[gi]
    pb, gb = p_start[pi], gt_start[gi]
    bucket_key = nP * (G + 1) + nG
    buckets = []
    pair_pred, pair_gt = [], []
    off = 0
    for key in np.unique(bucket_key):
        sel = np.flatnonzero(bucket_key == key)
        a, b = int(nP[sel[0]]), int(nG[sel[0]])
        Pm = pred_sorted[pb[sel][:, None] + np.arange(a)]  # (B, a) rows by descending score
        Gm = gt_order[gb[sel][:, None] + np.arange(b)]  # (B, b) rows in input order
        pair_pred.append(np.broadcast_to(Pm[:, :, None], (len(sel), a, b)).ravel())
        pair_gt.append(np.broadcast_to(Gm[:, None, :], (len(sel), a, b)).ravel())
        buckets.append((Pm, Gm, off))
        off += len(sel) * a * b
    pair_pred = np.concatenate(pair_pred) if pair_pred else np.zeros(0, np.int64)
    pair_gt = np.concatenate(pair_gt) if pair_gt else np.zeros(0, np.int64)

    pair_cls = gt_cls[pair_gt]
    sym = is_symmetric_pair(pair_cls, hv[pair_gt], iou)
    pair_ious = pair_iou_by_index(pred_RTs, pred_scales, gt_RTs, gt_scales, pair_pred, pair_gt, sym, iou)
    overlaps = pair_ious.astype(np.float32)
    if want_pose:
        pose_sym = is_symmetric_pair(pair_cls, hv[pair_gt], "nocs")
        pair_deg = rotation_error_deg(pred_RTs[pair_pred], gt_RTs[pair_gt], pose_sym)
        pair_cm = translation_error_cm(pred_RTs[pair_pred], gt_RTs[pair_gt])

    pred_iou_match = np.full((P, T), -1, dtype=np.int64)
    gt_iou_match = np.full((G, T), -1, dtype=np.int64)
    pred_pose_match = np.full((P, D, S), -2, dtype=np.int64)
    gt_pose_match = np.full((G, D, S), -2, dtype=np.int64)
    tidx = np.arange(T)[:, None, None]
    for Pm, Gm, o in buckets:
        B, a = Pm.shape
        b = Gm.shape[1]
        ov = overlaps[o : o + B * a * b].reshape(B, a, b)
        pm, gm = greedy_match_by_iou(ov, iou_thresholds)
        bi = np.arange(B)[None, :, None]
        pred_iou_match[Pm[None].repeat(T, 0), np.broadcast_to(tidx, pm.shape)] = np.where(
            pm >= 0, Gm[bi, np.maximum(pm, 0)], -1
        )
        gt_iou_match[Gm[None].repeat(T, 0), np.broadcast_to(tidx, gm.shape)] = np.where(
            gm >= 0, Pm[bi, np.maximum(gm, 0)], -1
        )
        if not want_pose:
            continue
        kp, kg = pm[pose_t] >= 0, gm[pose_t] >= 0  # (B, a), (B, b): the IoU-0.1 matches
        nk = kp.sum(axis=1)
        for k in np.unique(nk[nk > 0]):
            rows = np.flatnonzero(nk == k)
            ip = np.argsort(~kp[rows], axis=1, kind="stable")[:, :k]  # kept preds, score order
            ig = np.argsort(~kg[rows], axis=1, kind="stable")[:, :k]  # kept GTs, input order
            pidx = o + rows[:, None, None] * a * b + ip[:, :, None] * b + ig[:, None, :]
            dpm, dgm = greedy_match_by_pose(pair_deg[pidx], pair_cm[pidx], deg_list, cm_list)
            prow = Pm[rows[:, None], ip]  # (Bk, k)
            grow = Gm[rows[:, None], ig]
            r = np.arange(len(rows))[None, None, :, None]
            pred_pose_match[prow] = np.moveaxis(np.where(dpm >= 0, grow[r, np.maximum(dpm, 0)], -1), (0, 1), (-2, -1))
            gt_pose_match[grow] = np.moveaxis(np.where(dgm >= 0, prow[r, np.maximum(dgm, 0)], -1), (0, 1), (-2, -1))

    # Per-class accumulation in the reference's order: images in order, predictions by descending score.
    img_rank = np.unique(np.concatenate([gt_image, pred_image]), return_inverse=True)[1][G:]
    eval_order = np.lexsort((rank, img_rank, pred_cls))
    iou_aps = np.zeros((ncls + 1, T))
    pose_aps = np.zeros((ncls + 1, D, S)) if want_pose else None
    for c in range(1, ncls):
        rows = eval_order[pred_cls[eval_order] == c]
        scores = pred_scores[rows].astype(np.float64)
        iou_aps[c] = average_precision((pred_iou_match[rows] > -1).T, scores, int(np.sum(gt_cls == c)))
        if want_pose:
            kept = rows[pred_pose_match[rows, 0, 0] > -2]
            n_kept = int(np.sum((gt_cls == c) & (gt_pose_match[:, 0, 0] > -2)))
            tp = (pred_pose_match[kept] > -1).reshape(len(kept), D * S).T
            pose_aps[c] = average_precision(tp, pred_scores[kept].astype(np.float64), n_kept).reshape(D, S)
    iou_aps[-1, :] = np.mean(iou_aps[1:-1, :], axis=0)
    if want_pose:
        for i in range(D):
            for j in range(S):
                pose_aps[-1, i, j] = np.mean(pose_aps[1:-1, i, j])

    out = NOCSEvaluation(iou_aps, pose_aps, np.asarray(iou_thresholds), np.asarray(deg_list), np.asarray(cm_list))
    if details:
        out.details = dict(
            pred_iou_match=pred_iou_match,
            gt_iou_match=gt_iou_match,
            pair_pred=pair_pred,
            pair_gt=pair_gt,
            pair_iou=pair_ious,
            pair_symmetric=sym,
        )
        if want_pose:
            out.details.update(
                pred_pose_match=pred_pose_match, gt_pose_match=gt_pose_match, pair_deg=pair_deg, pair_cm=pair_cm
            )
    return out


def to_flat_dict(ev: NOCSEvaluation) -> dict[str, float]:
    """The flat ``"{name}/{metric}"`` dict (fractions) of an evaluation with the standard thresholds.

    name is a category or ``mean``; metric is in :data:`METRIC_NAMES` (IoU metrics only without pose APs).
    """
    names = list(CATEGORIES) + ["mean"]
    rows = list(range(1, NUM_CLASSES + 1)) + [NUM_CLASSES + 1]
    iou_t = [float(t) for t in ev.iou_thresholds]
    deg, cm = [float(d) for d in ev.degree_thresholds], [float(s) for s in ev.shift_thresholds]
    out: dict[str, float] = {}
    for name, r in zip(names, rows):
        for metric, thr in zip(IOU_METRIC_NAMES, IOU_THRESHOLDS):
            if thr in iou_t:
                out[f"{name}/{metric}"] = float(ev.iou_aps[r, iou_t.index(thr)])
        if ev.pose_aps is None:
            continue
        for metric in POSE_METRIC_NAMES:
            d, s = _POSE_METRIC_THRESHOLDS[metric]
            if d in deg and s in cm:
                out[f"{name}/{metric}"] = float(ev.pose_aps[r, deg.index(d), cm.index(s)])
    return out
