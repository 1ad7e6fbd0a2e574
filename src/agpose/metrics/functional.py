"""Functional core of the NOCS pose evaluation (REAL275 / CAMERA25 mAP), vectorised numpy.

Everything here is a plain function on arrays. The protocol, with every quirk it reproduces, is written up
in ``docs/nocs-metric.md`` of the shared docs; the short version:

* 3D IoU (three variants, see :data:`IOU_METHODS`), stored as float32, with a 20-step search over rotations
  of the *prediction* about its own y axis for symmetric pairs (bottle, bowl, can, and a mug whose GT handle
  is hidden);
* greedy matching per image and class, predictions by descending score, a match needs IoU strictly above
  the threshold (compared in float32);
* the pose metrics use only the predictions and GTs matched at IoU 0.10, matched again greedily by
  degrees + centimetres with inclusive thresholds (a NaN angle passes every degree threshold);
* VOC all-point AP with float32 recall, and a mean over the six classes that is not NaN-aware.

Conventions: class ids are the 1-based NOCS ids (1 bottle ... 6 mug) in this module; ``RTs`` are 4x4
similarity transforms ``[s*R | t]`` (t in metres) whose last row is exactly ``0, 0, 0, 1``; ``scales`` are the
unit-norm box extents (the metric box is ``s * scales``). Pairs are given as aligned arrays (row k of the
prediction arrays goes with row k of the GT arrays).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from agpose.geometry import CATEGORIES, CORNER_SIGNS, NOCS_MUG_ID, NOCS_SYMMETRIC_IDS, box_corners

__all__ = [
    "CATEGORIES",
    "IOU_METHODS",
    "IOU_THRESHOLDS",
    "DEGREE_THRESHOLDS",
    "SHIFT_THRESHOLDS",
    "METRIC_NAMES",
    "IOU_METRIC_NAMES",
    "NOCSEvaluation",
    "box_corners",
    "transform_boxes",
    "pair_iou",
    "oriented_box_iou",
    "rotation_error_deg",
    "translation_error_cm",
    "is_symmetric_pair",
    "greedy_match_by_iou",
    "greedy_match_by_pose",
    "average_precision",
    "nocs_evaluate",
    "to_flat_dict",
]

IouMethod = Literal["nocs", "catre", "exact"]
#: ``nocs``: the legacy NOCS/AG-Pose IoU (paper tables); ``catre``: CATRE's axis-aligned fix;
#: ``exact``: true intersection volume of the two oriented boxes.
IOU_METHODS: tuple[str, ...] = ("nocs", "catre", "exact")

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

NUM_CLASSES = len(CATEGORIES)
#: 1-based NOCS ids of the y-symmetric classes (bottle, bowl, can) and of the mug.
_NUM_YAW_STEPS = 20

# Corner order of the reference: the four +y corners, then the four -y ones; within each, (+x,+z), (+x,-z),
# (-x,+z), (-x,-z). Only the pairing of corners by sign pattern matters for the legacy IoU.


# --------------------------------------------------------------------------------------------------
# Boxes and IoU
# --------------------------------------------------------------------------------------------------


def _float_dtype(a: np.ndarray) -> np.dtype:
    return a.dtype if np.issubdtype(a.dtype, np.floating) else np.dtype(np.float64)


def transform_boxes(RTs: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Box corners mapped by 4x4 transforms, computed as the reference does (``RT @ [corners; 1]``).

    The arithmetic (dtypes, order of the sums) is that of numpy's matmul, so float32 predictions give the
    reference's float32 corners bit for bit. Assumes the last row of each RT is ``0, 0, 0, 1``.

    Args:
        RTs: ``(N, 4, 4)``; scales: ``(N, 3)``.
    Returns:
        ``(N, 3, 8)`` corner coordinates (rows x, y, z).
    """
    corners = np.swapaxes(box_corners(scales), -1, -2)  # (N, 3, 8)
    ones = np.ones(corners.shape[:-2] + (1, 8), dtype=np.float32)
    homog = np.concatenate([corners, ones], axis=-2)
    return np.matmul(np.asarray(RTs), homog)[..., :3, :]


def _yaw_rotations() -> np.ndarray:
    """The 20 rotations about y of the reference, ``(20, 3, 3)`` float64 (scalar ``np.cos`` on the same angles)."""
    out = np.zeros((_NUM_YAW_STEPS, 3, 3))
    for i in range(_NUM_YAW_STEPS):
        theta = 2 * math.pi * i / float(_NUM_YAW_STEPS)
        c, s = np.cos(theta), np.sin(theta)
        out[i] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    return out


_YAW = _yaw_rotations()


def _yawed_corners(RTs: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Corners of each box under the 20 y rotations applied on the right of its RT, float64 ``(N, 20, 3, 8)``.

    ``RT @ Y_i`` maps the half-extent axes to ``c*M0 - s*M2``, ``M1``, ``s*M0 + c*M2`` (M the 3x3 block); the
    corners are ``t`` plus signed sums of those. Float64 throughout (the reference is float64 here too; the
    order of the sums differs, by about 1e-16, far below the float32 rounding of the stored IoU).
    """
    RTs = np.asarray(RTs)
    M = RTs[:, :3, :3].astype(np.float64)
    t = RTs[:, :3, 3].astype(np.float64)
    h = np.asarray(scales).astype(np.float64) / 2
    c, s = _YAW[:, 0, 0][None, :, None], _YAW[:, 0, 2][None, :, None]
    m0, m1, m2 = M[:, None, :, 0], M[:, None, :, 1], M[:, None, :, 2]
    u = (c * m0 - s * m2) * h[:, None, None, 0]
    v = m1 * h[:, None, None, 1]
    w = (s * m0 + c * m2) * h[:, None, None, 2]
    sx, sy, sz = (CORNER_SIGNS[:, j].astype(np.float64) for j in range(3))
    return (t[:, None, :, None] + v[..., None] * sy) + (u[..., None] * sx + w[..., None] * sz)


def _intervals(corners: np.ndarray, method: str) -> tuple[np.ndarray, np.ndarray]:
    """lo/hi of the "boxes" the IoU compares: per corner over x, y, z (``nocs``) or per axis over corners."""
    # elementwise chains rather than reductions over a short axis: exact, and much faster
    parts = (
        [corners[..., j, :] for j in range(corners.shape[-2])]
        if method == "nocs"
        else [corners[..., j] for j in range(corners.shape[-1])]
    )
    lo, hi = parts[0], parts[0]
    for q in parts[1:]:
        lo, hi = np.minimum(lo, q), np.maximum(hi, q)
    return lo, hi


def _iou_from_intervals(lo1, hi1, vol1, lo2, hi2, vol2) -> np.ndarray:
    """IoU of interval products, with the reference's numpy dtype promotion."""
    d = np.minimum(hi1, hi2) - np.maximum(lo1, lo2)
    inter = _prod_last(d)
    inter[(d < 0).any(axis=-1)] = 0
    with np.errstate(invalid="ignore", divide="ignore"):
        return inter / (vol1 + vol2 - inter)


def _prod_last(a: np.ndarray) -> np.ndarray:
    """``np.prod(a, axis=-1)`` as a left-to-right chain (numpy's multiply reduce is sequential: same bits)."""
    out = a[..., 0].copy()
    for j in range(1, a.shape[-1]):
        out *= a[..., j]
    return out


def is_symmetric_pair(class_ids: np.ndarray, gt_handle_visibility: np.ndarray, method: str = "nocs") -> np.ndarray:
    """Whether the IoU of a (pred, GT) pair uses the 20-step y search (1-based class ids of the pair).

    bottle, bowl and can always; a mug when its GT handle is hidden, except for ``catre``, which treats every
    mug as visible-handled.
    """
    class_ids = np.asarray(class_ids)
    sym = np.isin(class_ids, NOCS_SYMMETRIC_IDS)
    if method != "catre":
        sym |= (class_ids == NOCS_MUG_ID) & (np.asarray(gt_handle_visibility) == 0)
    return sym


def pair_iou(
    pred_RTs: np.ndarray,
    pred_scales: np.ndarray,
    gt_RTs: np.ndarray,
    gt_scales: np.ndarray,
    symmetric: np.ndarray,
    method: IouMethod = "nocs",
) -> np.ndarray:
    """3D IoU of aligned (pred, GT) pairs, before the float32 rounding.

    Args:
        pred_RTs, gt_RTs: ``(K, 4, 4)``; pred_scales, gt_scales: ``(K, 3)``; symmetric: ``(K,)`` bool
            (see :func:`is_symmetric_pair`), the pairs that take the max over 20 yaw steps of the prediction.
        method: ``"nocs"`` (legacy), ``"catre"`` or ``"exact"``; see :data:`IOU_METHODS` and
            :class:`agpose.metrics.NOCSPoseMAP` for which published numbers each one is comparable with.
    Returns:
        ``(K,)`` IoU (float64 for the symmetric pairs and mixed-precision inputs, as the reference).
    """
    pred_RTs, gt_RTs = np.asarray(pred_RTs), np.asarray(gt_RTs)
    symmetric = np.asarray(symmetric, dtype=bool)
    k = len(symmetric)
    if method == "exact":
        return _pair_iou_exact(pred_RTs, pred_scales, gt_RTs, gt_scales, symmetric)
    gt_lo, gt_hi = _intervals(transform_boxes(gt_RTs, gt_scales), method)
    gt_vol = np.prod(gt_hi - gt_lo, axis=-1)
    out = np.zeros(k, dtype=np.float64)
    ns = ~symmetric
    if ns.any():
        lo, hi = _intervals(transform_boxes(pred_RTs[ns], np.asarray(pred_scales)[ns]), method)
        out[ns] = _iou_from_intervals(lo, hi, np.prod(hi - lo, axis=-1), gt_lo[ns], gt_hi[ns], gt_vol[ns])
    if symmetric.any():
        out[symmetric] = _max_over_yaw(
            *_sym_intervals(pred_RTs[symmetric], np.asarray(pred_scales)[symmetric], method),
            gt_lo[symmetric],
            gt_hi[symmetric],
            gt_vol[symmetric],
        )
    return out


def _sym_intervals(RTs, scales, method):
    lo, hi = _intervals(_yawed_corners(RTs, scales), method)  # (N, 20, m)
    return lo, hi, _prod_last(hi - lo)


def _max_over_yaw(lo, hi, vol, gt_lo, gt_hi, gt_vol) -> np.ndarray:
    iou = _iou_from_intervals(lo, hi, vol, gt_lo[:, None], gt_hi[:, None], gt_vol[:, None])
    # max(0, iou_0, ..., iou_19) with Python's max: NaN never wins.
    return np.max(np.where(np.isnan(iou), 0.0, iou), axis=-1, initial=0.0)


# --- exact oriented-box IoU -------------------------------------------------------------------------

# Faces as cyclic corner quads, oriented below so that (v1 - v0) x (v2 - v0) points outwards.
_FACES = np.array([[0, 1, 5, 4], [2, 3, 7, 6], [0, 1, 3, 2], [4, 5, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]])


def _orient_faces() -> np.ndarray:
    c = CORNER_SIGNS.astype(np.float64)
    faces = _FACES.copy()
    for f in range(len(faces)):
        v = c[faces[f]]
        n = np.cross(v[1] - v[0], v[2] - v[0])
        if np.dot(n, v.mean(0)) < 0:
            faces[f] = faces[f][::-1]
    return faces


_FACES = _orient_faces()


def _box_planes(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals ``(N, 6, 3)`` and offsets ``(N, 6)`` of boxes given by corners ``(N, 8, 3)``."""
    v = corners[:, _FACES]  # (N, 6, 4, 3)
    n = np.cross(v[:, :, 1] - v[:, :, 0], v[:, :, 2] - v[:, :, 0])
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return n, np.einsum("nfk,nfk->nf", n, v[:, :, 0])


def _clip_faces(
    faces: np.ndarray,
    face_n: np.ndarray,
    planes_n: np.ndarray,
    planes_o: np.ndarray,
    eps: np.ndarray,
    keep_same_direction: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Clip convex polygons by the half-spaces of the other box (Sutherland-Hodgman, batched).

    faces ``(N, F, 4, 3)``, face normals ``(N, F, 3)``, planes ``(N, 6, 3)``/``(N, 6)``, eps ``(N,)``.
    A face lying on a clipping plane (within eps) is kept whole when ``keep_same_direction`` and the normals
    agree, and dropped otherwise, so that a shared face counts exactly once. Returns the clipped polygons
    ``(N*F, V, 3)`` and their vertex counts.
    """
    n_box, n_face = faces.shape[:2]
    poly = faces.reshape(n_box * n_face, 4, 3)
    count = np.full(len(poly), 4)
    fn = face_n.reshape(-1, 3)
    box = np.repeat(np.arange(n_box), n_face)
    eps_f = eps[box]
    for p in range(planes_n.shape[1]):
        n, o = planes_n[box, p], planes_o[box, p]
        nv = poly.shape[1]
        idx = np.arange(nv)
        valid = idx[None] < count[:, None]
        d = np.einsum("mvk,mk->mv", poly, n) - o[:, None]
        inside = d <= 0
        on_plane = np.all((np.abs(d) <= eps_f[:, None]) | ~valid, axis=1)
        if keep_same_direction:
            keep_whole = on_plane & (np.einsum("mk,mk->m", fn, n) > 0)
        else:
            keep_whole = np.zeros_like(on_plane)
        inside = np.where(on_plane[:, None], keep_whole[:, None], inside)
        last = idx[None] == (count[:, None] - 1)  # the edge from the last vertex closes onto vertex 0

        def nxt(a):
            shifted = np.concatenate([a[:, 1:], a[:, :1]], axis=1)
            return np.where(last if a.ndim == 2 else last[..., None], a[:, :1], shifted)

        d_next, in_next, p_next = nxt(d), nxt(inside), nxt(poly)
        den = d - d_next
        w = np.divide(d, den, out=np.zeros_like(d), where=den != 0)
        cand = np.empty((len(poly), nv, 2, 3))
        cand[:, :, 0] = poly
        cand[:, :, 1] = poly + w[..., None] * (p_next - poly)
        cand = cand.reshape(len(poly), 2 * nv, 3)
        cand_ok = np.empty((len(poly), nv, 2), dtype=bool)
        cand_ok[:, :, 0] = inside & valid
        cand_ok[:, :, 1] = (inside != in_next) & valid
        cand_ok = cand_ok.reshape(len(poly), 2 * nv)
        count = cand_ok.sum(axis=1)
        slot = np.cumsum(cand_ok, axis=1) - 1  # compaction by scatter (a clipped convex polygon gains <= 1 vertex)
        rows, cols = np.nonzero(cand_ok)
        poly = np.zeros((len(cand), nv + 1, 3))  # padding slots stay finite
        poly[rows, slot[rows, cols]] = cand[rows, cols]
    return poly, count


def _polygon_flux(poly: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Sum over the fan triangles of det(v0, vi, vi+1) / 6 (signed volume w.r.t. the origin)."""
    v0 = poly[:, :1]
    tri = np.einsum("mvk,mvk->mv", np.broadcast_to(v0, poly[:, 1:-1].shape), np.cross(poly[:, 1:-1], poly[:, 2:]))
    ok = (np.arange(1, poly.shape[1] - 1)[None] + 1) < count[:, None]
    return np.where(ok, tri, 0.0).sum(axis=1) / 6.0


def oriented_box_iou(corners1: np.ndarray, corners2: np.ndarray) -> np.ndarray:
    """Exact IoU of pairs of oriented boxes (true intersection volume), batched.

    The intersection is the polyhedron bounded by the faces of each box clipped to the other box; its volume
    is the divergence-theorem sum over those clipped faces. Shared (coplanar) faces count once.

    Args:
        corners1, corners2: ``(N, 8, 3)`` box corners in the order of :func:`box_corners` (rectangular boxes).
    Returns:
        ``(N,)`` float64 IoU in [0, 1].
    """
    c1 = np.asarray(corners1, dtype=np.float64)
    c2 = np.asarray(corners2, dtype=np.float64)
    centre = c2.mean(axis=1, keepdims=True)
    c1, c2 = c1 - centre, c2 - centre  # flux about a nearby origin: less cancellation
    n1, o1 = _box_planes(c1)
    n2, o2 = _box_planes(c2)
    size = np.maximum(np.abs(c1).max(axis=(1, 2)), np.abs(c2).max(axis=(1, 2)))
    eps = 1e-10 * size
    vol1 = _box_volume(c1)
    vol2 = _box_volume(c2)
    poly, cnt = _clip_faces(c1[:, _FACES], n1, n2, o2, eps, keep_same_direction=True)
    inter = _polygon_flux(poly, cnt).reshape(len(c1), -1).sum(axis=1)
    poly, cnt = _clip_faces(c2[:, _FACES], n2, n1, o1, eps, keep_same_direction=False)
    inter = inter + _polygon_flux(poly, cnt).reshape(len(c1), -1).sum(axis=1)
    inter = np.clip(inter, 0.0, np.minimum(vol1, vol2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return inter / (vol1 + vol2 - inter)


def _box_volume(c: np.ndarray) -> np.ndarray:
    e = np.stack([c[:, 0] - c[:, 2], c[:, 0] - c[:, 4], c[:, 0] - c[:, 1]], axis=1)
    return np.abs(np.linalg.det(e))


def _pair_iou_exact(pred_RTs, pred_scales, gt_RTs, gt_scales, symmetric, chunk: int = 4096) -> np.ndarray:
    gt_c = np.swapaxes(transform_boxes(gt_RTs, gt_scales), -1, -2).astype(np.float64)
    pr_c = np.swapaxes(transform_boxes(pred_RTs, pred_scales), -1, -2).astype(np.float64)
    out = np.zeros(len(symmetric))
    # boxes whose circumscribed spheres are apart have IoU 0 (a yaw about the centre keeps the sphere)
    radius = lambda c: np.linalg.norm(c[:, 0] - c[:, 7], axis=-1) / 2
    gap = np.linalg.norm(pr_c.mean(1) - gt_c.mean(1), axis=-1) - radius(pr_c) - radius(gt_c)
    near = ~(gap > 0)
    ns = np.flatnonzero(~symmetric & near)
    for s in range(0, len(ns), chunk):
        i = ns[s : s + chunk]
        out[i] = oriented_box_iou(pr_c[i], gt_c[i])
    sym = np.flatnonzero(symmetric & near)
    step = max(1, chunk // _NUM_YAW_STEPS)
    for s in range(0, len(sym), step):
        i = sym[s : s + step]
        yc = np.swapaxes(_yawed_corners(pred_RTs[i], np.asarray(pred_scales)[i]), -1, -2)  # (n, 20, 8, 3)
        g = np.repeat(gt_c[i], _NUM_YAW_STEPS, axis=0)
        iou = oriented_box_iou(yc.reshape(-1, 8, 3), g).reshape(len(i), _NUM_YAW_STEPS)
        out[i] = np.max(np.where(np.isnan(iou), 0.0, iou), axis=-1, initial=0.0)
    return out


# --------------------------------------------------------------------------------------------------
# Pose errors
# --------------------------------------------------------------------------------------------------


def _rotations(RTs: np.ndarray) -> np.ndarray:
    """``RT[:3, :3] / cbrt(det)``, per matrix, in the input's float dtype."""
    M = np.asarray(RTs)[:, :3, :3]
    return M / np.cbrt(np.linalg.det(M))[:, None, None]


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise 3-vector dot products, with numpy's ``ndarray.dot`` arithmetic (bit for bit)."""
    return np.matmul(a[:, None, :], b[:, :, None])[:, 0, 0]


def rotation_error_deg(pred_RTs: np.ndarray, gt_RTs: np.ndarray, symmetric: np.ndarray) -> np.ndarray:
    """Rotation error in degrees of aligned (pred, GT) pairs.

    Symmetric pairs (bottle, bowl, can, a mug with hidden GT handle: ``is_symmetric_pair`` with the GT's class
    and visibility) use the angle between the two y axes, with the reference's *unclipped* arccos (NaN when
    rounding puts the cosine above 1); the others the geodesic angle with the cosine clipped to [-1, 1].
    Rotations are the 3x3 blocks divided by the cube root of their determinant.
    """
    symmetric = np.asarray(symmetric, dtype=bool)
    R1 = _rotations(pred_RTs).astype(np.float64)
    R2 = _rotations(gt_RTs).astype(np.float64)
    theta = np.empty(len(symmetric))
    if symmetric.any():
        y1, y2 = R1[symmetric, :, 1], R2[symmetric, :, 1]
        n1, n2 = np.sqrt(_rowdot(y1, y1)), np.sqrt(_rowdot(y2, y2))
        with np.errstate(invalid="ignore"):
            theta[symmetric] = np.arccos(_rowdot(y1, y2) / (n1 * n2))
    ns = ~symmetric
    if ns.any():
        R = np.matmul(R1[ns], np.swapaxes(R2[ns], -1, -2))
        theta[ns] = np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0))
    return theta * (180 / np.pi)


def translation_error_cm(pred_RTs: np.ndarray, gt_RTs: np.ndarray) -> np.ndarray:
    """Distance between the translations of aligned pairs, in centimetres (absolute, not scale-relative)."""
    d = np.asarray(pred_RTs)[:, :3, 3] - np.asarray(gt_RTs)[:, :3, 3]
    d = d.astype(np.float64)
    return np.sqrt(_rowdot(d, d)) * 100


# --------------------------------------------------------------------------------------------------
# Matching and AP
# --------------------------------------------------------------------------------------------------


def _greedy(order: np.ndarray, eligible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
        o = np.broadcast_to(order[:, p, :], (T, B, nG))
        free = np.take_along_axis(gt_match, o, axis=-1) < 0
        cand = eligible[:, :, p, :] & free
        has = cand.any(axis=-1)
        g = o[tt, bb, cand.argmax(axis=-1)]
        pred_match[:, :, p] = np.where(has, g, -1)
        gt_match[tt[has], bb[has], g[has]] = p
    return pred_match, gt_match


def greedy_match_by_iou(overlaps: np.ndarray, thresholds: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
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
    deg: np.ndarray, cm: np.ndarray, degree_thresholds: Sequence[float], shift_thresholds: Sequence[float]
) -> tuple[np.ndarray, np.ndarray]:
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


def average_precision(tp: np.ndarray, scores: np.ndarray, n_gt: int) -> np.ndarray:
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

    iou_aps: np.ndarray
    pose_aps: np.ndarray | None
    iou_thresholds: np.ndarray
    degree_thresholds: np.ndarray
    shift_thresholds: np.ndarray
    details: dict[str, np.ndarray] = field(default_factory=dict)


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
    if iou not in IOU_METHODS:
        raise ValueError(f"iou must be one of {IOU_METHODS}, got {iou!r}")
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
    pair_ious = _pairwise_iou(pred_RTs, pred_scales, gt_RTs, gt_scales, pair_pred, pair_gt, sym, iou)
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


def _pairwise_iou(pred_RTs, pred_scales, gt_RTs, gt_scales, pair_pred, pair_gt, sym, method) -> np.ndarray:
    """:func:`pair_iou` for index pairs, with the per-box work done once per box rather than per pair."""
    K = len(pair_pred)
    if method == "exact":
        return _pair_iou_exact(pred_RTs[pair_pred], pred_scales[pair_pred], gt_RTs[pair_gt], gt_scales[pair_gt], sym)
    out = np.zeros(K, dtype=np.float64)
    if K == 0:
        return out
    gt_used = np.unique(pair_gt)
    g_lo, g_hi = _intervals(transform_boxes(gt_RTs[gt_used], gt_scales[gt_used]), method)
    g_pos = np.searchsorted(gt_used, pair_gt)
    g_lo, g_hi = g_lo[g_pos], g_hi[g_pos]
    g_vol = np.prod(g_hi - g_lo, axis=-1)
    ns = ~sym
    if ns.any():
        used = np.unique(pair_pred[ns])
        lo, hi = _intervals(transform_boxes(pred_RTs[used], pred_scales[used]), method)
        vol = np.prod(hi - lo, axis=-1)
        pos = np.searchsorted(used, pair_pred[ns])
        out[ns] = _iou_from_intervals(lo[pos], hi[pos], vol[pos], g_lo[ns], g_hi[ns], g_vol[ns])
    if sym.any():
        used = np.unique(pair_pred[sym])
        lo, hi, vol = _sym_intervals(pred_RTs[used], pred_scales[used], method)
        pos = np.searchsorted(used, pair_pred[sym])
        out[sym] = _max_over_yaw(lo[pos], hi[pos], vol[pos], g_lo[sym], g_hi[sym], g_vol[sym])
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
