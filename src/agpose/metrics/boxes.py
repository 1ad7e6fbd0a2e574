"""3D boxes of the NOCS evaluation: corner transforms and the 3D IoU of (prediction, GT) pairs, vectorised numpy.

Three IoU variants (:data:`IOU_METHODS`): ``nocs``, the legacy NOCS / AG-Pose IoU (per-corner intervals);
``catre``, CATRE's axis-aligned boxes of the transformed corners; ``exact``, the true intersection volume of the
two oriented boxes. Symmetric pairs (:func:`is_symmetric_pair`) take the max over 20 rotations of the
*prediction* about its own y axis.

Conventions: class ids are 1-based, as in the result files (NOCS or HouseCat6D); ``RTs`` are 4x4 similarity
transforms ``[s*R | t]`` whose last row is exactly ``0, 0, 0, 1``; ``scales`` are the unit-norm box extents (the
metric box is ``s * scales``). Pairs are aligned arrays (row k of the prediction arrays goes with row k of the
GT arrays).
"""

from __future__ import annotations

import math
from typing import Literal, TypeGuard, TypeVar, get_args

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agpose.geometry import CORNER_SIGNS, box_corners
from agpose.metrics.categories import (
    CategorySetLike,
    handle_class_id,
    resolve_category_set,
    symmetric_class_ids,
)

__all__ = [
    "IOU_METHODS",
    "IouMethod",
    "check_iou_method",
    "is_symmetric_pair",
    "oriented_box_iou",
    "pair_iou",
    "pair_iou_by_index",
    "transform_boxes",
]

IouMethod = Literal["nocs", "catre", "exact"]
#: ``nocs``: the legacy NOCS/AG-Pose IoU (paper tables); ``catre``: CATRE's axis-aligned fix;
#: ``exact``: true intersection volume of the two oriented boxes.
IOU_METHODS: tuple[IouMethod, ...] = get_args(IouMethod)

#: Rotations about y tried for a symmetric pair.
_NUM_YAW_STEPS = 20

_FloatArray = NDArray[np.floating]
_ScalarT = TypeVar("_ScalarT", bound=np.generic)


def _is_iou_method(iou: str) -> TypeGuard[IouMethod]:
    return iou in IOU_METHODS


def check_iou_method(iou: str) -> IouMethod:
    """``iou`` if it is one of :data:`IOU_METHODS`; raises ValueError otherwise."""
    if not _is_iou_method(iou):
        raise ValueError(f"iou must be one of {IOU_METHODS}, got {iou!r}")
    return iou


# --------------------------------------------------------------------------------------------------
# Corners
# --------------------------------------------------------------------------------------------------


def transform_boxes(RTs: _FloatArray, scales: _FloatArray) -> _FloatArray:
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
    mapped: _FloatArray = np.matmul(np.asarray(RTs), homog)
    return mapped[..., :3, :]


def _yaw_rotations() -> NDArray[np.float64]:
    """The 20 rotations about y of the reference, ``(20, 3, 3)`` float64 (scalar ``np.cos`` on the same angles)."""
    out = np.zeros((_NUM_YAW_STEPS, 3, 3))
    for i in range(_NUM_YAW_STEPS):
        theta = 2 * math.pi * i / float(_NUM_YAW_STEPS)
        c, s = np.cos(theta), np.sin(theta)
        out[i] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    return out


_YAW = _yaw_rotations()


def _yawed_corners(RTs: _FloatArray, scales: _FloatArray) -> NDArray[np.float64]:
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


# --------------------------------------------------------------------------------------------------
# Interval IoU (nocs, catre)
# --------------------------------------------------------------------------------------------------


def _intervals(corners: _FloatArray, method: str) -> tuple[_FloatArray, _FloatArray]:
    """lo/hi of the "boxes" the IoU compares: per corner over x, y, z (``nocs``) or per axis over corners.

    corners ``(..., 3, 8)``; returns lo, hi ``(..., 8)`` (``nocs``) or ``(..., 3)``.
    """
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


def _prod_last(a: _FloatArray) -> _FloatArray:
    """``np.prod(a, axis=-1)`` as a left-to-right chain (numpy's multiply reduce is sequential: same bits)."""
    out: _FloatArray = a[..., 0].copy()
    for j in range(1, a.shape[-1]):
        out *= a[..., j]
    return out


def _iou_from_intervals(
    lo1: _FloatArray, hi1: _FloatArray, vol1: _FloatArray, lo2: _FloatArray, hi2: _FloatArray, vol2: _FloatArray
) -> _FloatArray:
    """IoU of interval products (lo, hi ``(..., m)``, volumes ``(...)``), with the reference's dtype promotion."""
    d = np.minimum(hi1, hi2) - np.maximum(lo1, lo2)
    inter = _prod_last(d)
    inter[(d < 0).any(axis=-1)] = 0
    with np.errstate(invalid="ignore", divide="ignore"):
        iou: _FloatArray = inter / (vol1 + vol2 - inter)
    return iou


def _volume(lo: _FloatArray, hi: _FloatArray) -> _FloatArray:
    """``np.prod(hi - lo, axis=-1)``: volumes ``(...)`` of interval products ``(..., m)``."""
    vol: _FloatArray = np.prod(hi - lo, axis=-1)
    return vol


def _yawed_intervals(
    RTs: _FloatArray, scales: _FloatArray, method: str
) -> tuple[_FloatArray, _FloatArray, _FloatArray]:
    """lo, hi ``(N, 20, m)`` and volumes ``(N, 20)`` of each box under the 20 y rotations."""
    lo, hi = _intervals(_yawed_corners(RTs, scales), method)
    return lo, hi, _prod_last(hi - lo)


def _max_over_yaw(
    lo: _FloatArray, hi: _FloatArray, vol: _FloatArray, gt_lo: _FloatArray, gt_hi: _FloatArray, gt_vol: _FloatArray
) -> NDArray[np.float64]:
    """Max IoU over the yaw axis: pred intervals ``(K, 20, m)`` / ``(K, 20)``, GT ``(K, m)`` / ``(K,)``."""
    iou = _iou_from_intervals(lo, hi, vol, gt_lo[:, None], gt_hi[:, None], gt_vol[:, None])
    # max(0, iou_0, ..., iou_19) with Python's max: NaN never wins.
    best: NDArray[np.float64] = np.max(np.where(np.isnan(iou), 0.0, iou), axis=-1, initial=0.0)
    return best


def is_symmetric_pair(
    class_ids: ArrayLike,
    gt_handle_visibility: ArrayLike,
    method: str = "nocs",
    category_set: CategorySetLike = "nocs",
) -> NDArray[np.bool_]:
    """Whether the IoU of a (pred, GT) pair uses the 20-step y search (1-based class ids of the pair).

    The category set's symmetric classes always (NOCS: bottle, bowl, can; HouseCat6D: bottle, can, glass); its
    handle class (the NOCS mug) when its GT handle is hidden, except for ``catre``, which treats every handle as
    visible. See :mod:`agpose.metrics.categories`.
    """
    cs = resolve_category_set(category_set)
    class_ids = np.asarray(class_ids)
    sym = np.isin(class_ids, symmetric_class_ids(cs))
    handle = handle_class_id(cs)
    if method != "catre" and handle is not None:
        sym |= (class_ids == handle) & (np.asarray(gt_handle_visibility) == 0)
    return sym


def pair_iou(
    pred_RTs: _FloatArray,
    pred_scales: _FloatArray,
    gt_RTs: _FloatArray,
    gt_scales: _FloatArray,
    symmetric: ArrayLike,
    method: IouMethod = "nocs",
) -> _FloatArray:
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
    gt_vol = _volume(gt_lo, gt_hi)
    out = np.zeros(k, dtype=np.float64)
    ns = ~symmetric
    if ns.any():
        lo, hi = _intervals(transform_boxes(pred_RTs[ns], np.asarray(pred_scales)[ns]), method)
        out[ns] = _iou_from_intervals(lo, hi, _volume(lo, hi), gt_lo[ns], gt_hi[ns], gt_vol[ns])
    if symmetric.any():
        out[symmetric] = _max_over_yaw(
            *_yawed_intervals(pred_RTs[symmetric], np.asarray(pred_scales)[symmetric], method),
            gt_lo[symmetric],
            gt_hi[symmetric],
            gt_vol[symmetric],
        )
    return out


def pair_iou_by_index(
    pred_RTs: _FloatArray,
    pred_scales: _FloatArray,
    gt_RTs: _FloatArray,
    gt_scales: _FloatArray,
    pair_pred: NDArray[np.intp],
    pair_gt: NDArray[np.intp],
    symmetric: NDArray[np.bool_],
    method: IouMethod,
) -> _FloatArray:
    """:func:`pair_iou` of index pairs, with the per-box work done once per box rather than per pair.

    Args:
        pred_RTs ``(P, 4, 4)``, pred_scales ``(P, 3)``, gt_RTs ``(G, 4, 4)``, gt_scales ``(G, 3)``;
        pair_pred, pair_gt ``(K,)`` rows of the pairs; symmetric ``(K,)``.
    Returns:
        ``(K,)`` IoU, as :func:`pair_iou` on the gathered rows.
    """
    K = len(pair_pred)
    if method == "exact":
        return _pair_iou_exact(
            pred_RTs[pair_pred], pred_scales[pair_pred], gt_RTs[pair_gt], gt_scales[pair_gt], symmetric
        )
    out = np.zeros(K, dtype=np.float64)
    if K == 0:
        return out
    gt_used = np.unique(pair_gt)
    g_lo, g_hi = _intervals(transform_boxes(gt_RTs[gt_used], gt_scales[gt_used]), method)
    g_pos = np.searchsorted(gt_used, pair_gt)
    g_lo, g_hi = g_lo[g_pos], g_hi[g_pos]
    g_vol = _volume(g_lo, g_hi)
    ns = ~symmetric
    if ns.any():
        used = np.unique(pair_pred[ns])
        lo, hi = _intervals(transform_boxes(pred_RTs[used], pred_scales[used]), method)
        vol = _volume(lo, hi)
        pos = np.searchsorted(used, pair_pred[ns])
        out[ns] = _iou_from_intervals(lo[pos], hi[pos], vol[pos], g_lo[ns], g_hi[ns], g_vol[ns])
    if symmetric.any():
        used = np.unique(pair_pred[symmetric])
        y_lo, y_hi, y_vol = _yawed_intervals(pred_RTs[used], pred_scales[used], method)
        pos = np.searchsorted(used, pair_pred[symmetric])
        out[symmetric] = _max_over_yaw(
            y_lo[pos], y_hi[pos], y_vol[pos], g_lo[symmetric], g_hi[symmetric], g_vol[symmetric]
        )
    return out


# --------------------------------------------------------------------------------------------------
# Exact oriented-box IoU
# --------------------------------------------------------------------------------------------------

# Faces as cyclic corner quads, oriented below so that (v1 - v0) x (v2 - v0) points outwards.
_FACE_QUADS = np.array([[0, 1, 5, 4], [2, 3, 7, 6], [0, 1, 3, 2], [4, 5, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]])


def _orient_faces(quads: NDArray[np.intp]) -> NDArray[np.intp]:
    """The face quads ``(6, 4)``, each reversed where needed so that its normal points outwards."""
    c = CORNER_SIGNS.astype(np.float64)
    faces: NDArray[np.intp] = quads.copy()
    for f in range(len(faces)):
        v = c[faces[f]]
        n = np.cross(v[1] - v[0], v[2] - v[0])
        if np.dot(n, v.mean(0)) < 0:
            faces[f] = faces[f][::-1]
    return faces


_FACES = _orient_faces(_FACE_QUADS)


def _box_planes(corners: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Outward unit normals ``(N, 6, 3)`` and offsets ``(N, 6)`` of boxes given by corners ``(N, 8, 3)``."""
    v = corners[:, _FACES]  # (N, 6, 4, 3)
    n: NDArray[np.float64] = np.cross(v[:, :, 1] - v[:, :, 0], v[:, :, 2] - v[:, :, 0])
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    offsets: NDArray[np.float64] = np.einsum("nfk,nfk->nf", n, v[:, :, 0])
    return n, offsets


def _next_vertex(values: NDArray[_ScalarT], last: NDArray[np.bool_]) -> NDArray[_ScalarT]:
    """Per-vertex values ``(M, V, ...)`` of each polygon's next vertex; ``last`` ``(M, V)`` closes onto vertex 0."""
    shifted = np.concatenate([values[:, 1:], values[:, :1]], axis=1)
    out: NDArray[_ScalarT] = np.where(last if values.ndim == 2 else last[..., None], values[:, :1], shifted)
    return out


def _clip_faces(
    faces: NDArray[np.float64],
    face_n: NDArray[np.float64],
    planes_n: NDArray[np.float64],
    planes_o: NDArray[np.float64],
    eps: NDArray[np.float64],
    keep_same_direction: bool,
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Clip convex polygons by the half-spaces of the other box (Sutherland-Hodgman, batched).

    faces ``(N, F, 4, 3)``, face normals ``(N, F, 3)``, planes ``(N, 6, 3)``/``(N, 6)``, eps ``(N,)``.
    A face lying on a clipping plane (within eps) is kept whole when ``keep_same_direction`` and the normals
    agree, and dropped otherwise, so that a shared face counts exactly once. Returns the clipped polygons
    ``(N*F, V, 3)`` and their vertex counts.
    """
    n_box, n_face = faces.shape[:2]
    poly: NDArray[np.float64] = faces.reshape(n_box * n_face, 4, 3)
    count: NDArray[np.intp] = np.full(len(poly), 4)
    fn = face_n.reshape(-1, 3)
    box = np.repeat(np.arange(n_box), n_face)
    eps_f = eps[box]
    for p in range(planes_n.shape[1]):
        n, o = planes_n[box, p], planes_o[box, p]
        nv = poly.shape[1]
        idx = np.arange(nv)
        valid = idx[None] < count[:, None]
        d: NDArray[np.float64] = np.einsum("mvk,mk->mv", poly, n) - o[:, None]
        d = np.where(np.abs(d) <= eps_f[:, None], 0.0, d)  # on the plane within eps: inside, no crossing
        inside = d <= 0
        on_plane = np.all((np.abs(d) <= eps_f[:, None]) | ~valid, axis=1)
        if keep_same_direction:
            keep_whole = on_plane & (np.einsum("mk,mk->m", fn, n) > 0)
        else:
            keep_whole = np.zeros_like(on_plane)
        inside = np.where(on_plane[:, None], keep_whole[:, None], inside)
        last = idx[None] == (count[:, None] - 1)  # the edge from the last vertex closes onto vertex 0
        d_next, in_next, p_next = _next_vertex(d, last), _next_vertex(inside, last), _next_vertex(poly, last)
        den = d - d_next
        w = np.divide(d, den, out=np.zeros_like(d), where=den != 0)
        cand: NDArray[np.float64] = np.empty((len(poly), nv, 2, 3))
        cand[:, :, 0] = poly
        cand[:, :, 1] = poly + w[..., None] * (p_next - poly)
        cand = cand.reshape(len(poly), 2 * nv, 3)
        cand_ok: NDArray[np.bool_] = np.empty((len(poly), nv, 2), dtype=bool)
        cand_ok[:, :, 0] = inside & valid
        cand_ok[:, :, 1] = (inside != in_next) & valid
        cand_ok = cand_ok.reshape(len(poly), 2 * nv)
        count = cand_ok.sum(axis=1)
        slot = np.cumsum(cand_ok, axis=1) - 1  # compaction by scatter (a clipped convex polygon gains <= 1 vertex)
        rows, cols = np.nonzero(cand_ok)
        # a convex polygon gains at most one vertex; rounding could make more crossings, so size by the count
        poly = np.zeros((len(cand), max(int(count.max(initial=0)), 1), 3))  # padding slots stay finite
        poly[rows, slot[rows, cols]] = cand[rows, cols]
    return poly, count


def _polygon_flux(poly: NDArray[np.float64], count: NDArray[np.intp]) -> NDArray[np.float64]:
    """Sum over the fan triangles of det(v0, vi, vi+1) / 6 (signed volume w.r.t. the origin): ``(M,)``.

    poly ``(M, V, 3)`` with ``count`` ``(M,)`` valid vertices each.
    """
    v0 = poly[:, :1]
    tri = np.einsum("mvk,mvk->mv", np.broadcast_to(v0, poly[:, 1:-1].shape), np.cross(poly[:, 1:-1], poly[:, 2:]))
    ok = (np.arange(1, poly.shape[1] - 1)[None] + 1) < count[:, None]
    flux: NDArray[np.float64] = np.where(ok, tri, 0.0).sum(axis=1) / 6.0
    return flux


def _box_volume(c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Volumes ``(N,)`` of boxes given by corners ``(N, 8, 3)``."""
    e = np.stack([c[:, 0] - c[:, 2], c[:, 0] - c[:, 4], c[:, 0] - c[:, 1]], axis=1)
    vol: NDArray[np.float64] = np.abs(np.linalg.det(e))
    return vol


def oriented_box_iou(corners1: ArrayLike, corners2: ArrayLike) -> NDArray[np.float64]:
    """Exact IoU of pairs of oriented boxes (true intersection volume), batched.

    The intersection is the polyhedron bounded by the faces of each box clipped to the other box; its volume
    is the divergence-theorem sum over those clipped faces. Shared (coplanar) faces count once.

    Args:
        corners1, corners2: ``(N, 8, 3)`` box corners in the order of :func:`agpose.geometry.box_corners`
            (rectangular boxes).
    Returns:
        ``(N,)`` float64 IoU in [0, 1].
    """
    c1 = np.asarray(corners1, dtype=np.float64)
    c2 = np.asarray(corners2, dtype=np.float64)
    # corners often come from float32 poses: a tolerance of 1e-6 of the coordinates' magnitude (1 µm at 1 m)
    # treats planes that agree to float32 rounding as one plane
    eps = 1e-6 * np.maximum(np.abs(c1).max(axis=(1, 2)), np.abs(c2).max(axis=(1, 2)))
    centre = c2.mean(axis=1, keepdims=True)
    c1, c2 = c1 - centre, c2 - centre  # flux about a nearby origin: less cancellation
    n1, o1 = _box_planes(c1)
    n2, o2 = _box_planes(c2)
    vol1 = _box_volume(c1)
    vol2 = _box_volume(c2)
    poly, cnt = _clip_faces(c1[:, _FACES], n1, n2, o2, eps, keep_same_direction=True)
    inter = _polygon_flux(poly, cnt).reshape(len(c1), -1).sum(axis=1)
    poly, cnt = _clip_faces(c2[:, _FACES], n2, n1, o1, eps, keep_same_direction=False)
    inter = inter + _polygon_flux(poly, cnt).reshape(len(c1), -1).sum(axis=1)
    inter = np.clip(inter, 0.0, np.minimum(vol1, vol2))
    with np.errstate(invalid="ignore", divide="ignore"):
        iou: NDArray[np.float64] = inter / (vol1 + vol2 - inter)
    return iou


def _circumradius(corners: NDArray[np.float64]) -> NDArray[np.float64]:
    """Half the diagonal ``(N,)`` of boxes given by corners ``(N, 8, 3)``."""
    radius: NDArray[np.float64] = np.linalg.norm(corners[:, 0] - corners[:, 7], axis=-1) / 2
    return radius


def _pair_iou_exact(
    pred_RTs: _FloatArray,
    pred_scales: _FloatArray,
    gt_RTs: _FloatArray,
    gt_scales: _FloatArray,
    symmetric: NDArray[np.bool_],
    chunk: int = 4096,
) -> NDArray[np.float64]:
    """:func:`pair_iou` with ``method="exact"``: aligned pairs ``(K, 4, 4)`` / ``(K, 3)``, symmetric ``(K,)``."""
    gt_c = np.swapaxes(transform_boxes(gt_RTs, gt_scales), -1, -2).astype(np.float64)
    pr_c = np.swapaxes(transform_boxes(pred_RTs, pred_scales), -1, -2).astype(np.float64)
    out = np.zeros(len(symmetric))
    # boxes whose circumscribed spheres are apart have IoU 0 (a yaw about the centre keeps the sphere)
    gap = np.linalg.norm(pr_c.mean(1) - gt_c.mean(1), axis=-1) - _circumradius(pr_c) - _circumradius(gt_c)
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
