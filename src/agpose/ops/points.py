"""Point-cloud operations in pure, batched PyTorch with the semantics of the PointNet++ CUDA kernels.

The official AG-Pose code compiles the PointNet++ CUDA extension (``model/pointnet2/_ext_src``). The
functions here reproduce what those kernels compute, index for index, so that weights trained with the
official code transfer:

==========================  ==================================================================
``farthest_point_sample``   ``furthest_point_sampling_kernel`` (starts at index 0, skips points
                            with squared norm <= 1e-3, thread-reduction tie-breaking)
``ball_query``              ``query_ball_point_kernel`` (first ``nsample`` points in index order
                            with ``d2 < r*r``, padded with the first one found, zeros if none)
``gather_points``           ``gather_points_kernel`` / ``group_points_kernel``
``three_nn``                ``three_nn_kernel`` + the ``sqrt`` applied in ``pointnet2_utils``
``three_interpolate``       ``three_interpolate_kernel``
``knn``                     GAFA's ``torch.norm(...).argsort()[..., :k]`` (``model/Net_modules.py``)
==========================  ==================================================================

Conventions: points are ``(B, N, 3)``, per-point features ``(B, N, C)``, indices are ``int64``.
Squared distances are computed from plain coordinate differences in the kernels' order,
``(dx*dx + dy*dy) + dz*dz`` in float32, never by the ``|a|^2 + |b|^2 - 2ab`` expansion. One difference
from the GPU remains: ``nvcc`` contracts such expressions into fused multiply-adds by default, so the
kernels' ``d2`` can differ from ours by an ulp; only selections that hinge on exact float ties of
distinct points can flip because of it.

Index outputs are not differentiable (as in the official autograd functions). ``three_nn`` and ``knn``
also return their distances detached: the official ``ThreeNN`` has no backward, and GAFA only uses its
distances to sort. ``gather_points`` and ``three_interpolate`` are differentiable in their features.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache
from typing import NamedTuple

import torch
from torch import Tensor

__all__ = [
    "farthest_point_sample",
    "ball_query",
    "ball_query_multi",
    "gather_points",
    "knn",
    "Neighbours",
    "three_nn",
    "three_interpolate",
]

# Constants of the CUDA kernels.
_FPS_MIN_SQ_NORM = 1e-3  # a double literal in the kernel: ``if (mag <= 1e-3) continue;``
_FPS_INIT_DIST = 1e10  # ``temp`` is filled with 1e10 in the official wrapper
_TOTAL_THREADS = 512  # ``TOTAL_THREADS`` in cuda_utils.h


# --------------------------------------------------------------------------------------------- checks
def _check_points(name: str, x: object, batch: int | None = None) -> Tensor:
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() != 3 or x.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (B, N, 3), got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")
    if batch is not None and x.shape[0] != batch:
        raise ValueError(f"{name} has batch size {x.shape[0]}, expected {batch}")
    return x


def _check_int(name: str, value: object, low: int, high: int | None = None, what: str = "") -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an int, got {value!r}")
    if value < low:
        raise ValueError(f"{name} must be >= {low}, got {name}={value}")
    if high is not None and value > high:
        raise ValueError(f"{name}={value} is larger than {what}={high}")
    return value


def _sq_dist(a: Tensor, b: Tensor) -> Tensor:
    """Squared distances ``(B, M, N)`` between ``a`` (B, M, 3) and ``b`` (B, N, 3), kernel order.

    ``(dx*dx + dy*dy) + dz*dz`` coordinate by coordinate: no ``(B, M, N, 3)`` intermediate and no
    norm expansion.
    """
    d = a[:, :, None, 0] - b[:, None, :, 0]
    out = d * d
    for c in (1, 2):
        d = torch.sub(a[:, :, None, c], b[:, None, :, c], out=d)
        out += d.mul_(d)
    return out


# ------------------------------------------------------------------------------------------------ FPS
def _opt_n_threads(work_size: int) -> int:
    """``opt_n_threads`` of cuda_utils.h, including its double-precision ``log`` ratio."""
    pow_2 = int(math.log(float(work_size)) / math.log(2.0))
    return max(min(1 << pow_2, _TOTAL_THREADS), 1)


@lru_cache(maxsize=32)
def _fps_priority(n: int) -> Tensor:
    """Order of the ``n`` points in which the FPS kernel's reduction prefers them on exact ties.

    The kernel runs ``T = opt_n_threads(n)`` threads; thread ``t`` scans ``k = t, t + T, ...`` keeping
    the first maximum (strict ``>``), then a shared-memory tree reduction halves the slots, keeping the
    lower slot on ties (``v2 > v1 ? i2 : i1``). At the step of half-width ``h`` the lower slot holds the
    threads whose bit ``log2(h)`` is 0, so among tied threads the winner is the one with the smallest
    *bit-reversed* thread id. Hence the preference key of point ``k`` is
    ``(bitreverse(k % T), k // T)``; the returned permutation lists the points in increasing key order
    (point 0 always comes first).
    """
    threads = _opt_n_threads(n)
    bits = threads.bit_length() - 1
    k = torch.arange(n, dtype=torch.int64)
    t = k % threads
    rev = torch.zeros_like(t)
    for i in range(bits):
        rev |= ((t >> i) & 1) << (bits - 1 - i)
    key = rev * ((n + threads - 1) // threads + 1) + k // threads
    return torch.argsort(key, stable=True)


def farthest_point_sample(
    xyz: Tensor, npoint: int, *, dtype: torch.dtype = torch.float32, min_sq_norm: float | None = _FPS_MIN_SQ_NORM
) -> Tensor:
    """Iterative farthest point sampling with the semantics of the PointNet++ CUDA kernel.

    Args:
        xyz: ``(B, N, 3)`` points.
        npoint: number of points to pick, ``1 <= npoint <= N``.
        dtype: precision of the distances: ``torch.float32`` (the kernel's) or ``torch.float64``.
        min_sq_norm: points with a squared norm ``<=`` this are skipped (the kernel's 1e-3); ``None``
            skips none. The synthetic data generator uses ``dtype=torch.float64, min_sq_norm=None``.

    Returns:
        ``(B, npoint)`` int64 indices into ``N``.

    Semantics (``furthest_point_sampling_kernel``):

    * The first index is always 0, whatever point 0 is.
    * A running minimum distance ``temp`` starts at 1e10. Each step updates it with the squared
      distance to the last picked point and picks the point of largest ``temp``.
    * Points whose squared norm is ``<= min_sq_norm`` are never updated or picked (except index 0 at
      the start). The norm ``(x*x + y*y) + z*z`` is computed in ``dtype`` and compared in double
      precision, as the kernel's ``mag <= 1e-3`` does. If every point is skipped, the kernel returns
      index 0 at every step; so does this function.
    * Exact ties of ``temp`` are broken as the kernel's block reduction breaks them (see
      ``_fps_priority``): smallest bit-reversed thread id ``k % T`` first, then smallest ``k``, where
      ``T = opt_n_threads(N)`` (512 for ``N >= 512``). Already picked points have ``temp = 0``, so
      once fewer than ``npoint`` distinct valid points remain, picks repeat in that order.

    Runs ``npoint - 1`` vectorised steps over the batch with an in-place running minimum (seven small
    ops per step, mostly on preallocated buffers).
    """
    _check_points("xyz", xyz)
    b, n, _ = xyz.shape
    _check_int("npoint", npoint, 1, n, "the number of points N")
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
    # The loop is ~10 small ops per step. On CPU their intra-op threads cost more than they save and
    # stall badly on a busy machine (seconds instead of ~0.1 s), so it runs single-threaded there.
    threads = torch.get_num_threads()
    single = xyz.device.type == "cpu" and threads > 1
    if single:
        torch.set_num_threads(1)
    try:
        return _fps_loop(xyz, npoint, dtype, min_sq_norm)
    finally:
        if single:
            torch.set_num_threads(threads)


def _fps_loop(xyz: Tensor, npoint: int, dtype: torch.dtype, min_sq_norm: float | None) -> Tensor:
    """The FPS steps on ``xyz`` (B, N, 3) -> (B, npoint) indices; see :func:`farthest_point_sample`."""
    b, n, _ = xyz.shape
    with torch.no_grad():
        perm = _fps_priority(n).to(xyz.device)
        # (B, 3, N) in preference order: one broadcast op per step computes all three differences.
        pts = xyz.detach().to(dtype).index_select(1, perm).transpose(1, 2).contiguous()
        x, y, z = pts.unbind(1)
        mag = (x * x + y * y) + z * z
        valid = torch.ones_like(mag, dtype=torch.bool) if min_sq_norm is None else ~(mag.double() <= min_sq_norm)
        # Skipped points sit at -1 forever: min(d, -1) = -1 and every valid d >= 0 beats them. If every
        # point is skipped, temp is -1 everywhere and the first maximum is position 0, i.e. point 0
        # (``perm[0] == 0``), which is what the kernel returns then.
        temp = torch.where(valid, torch.full_like(mag, _FPS_INIT_DIST), torch.full_like(mag, -1.0))
        cur = torch.zeros(b, 1, 1, dtype=torch.int64, device=xyz.device)  # positions in pts
        picks = [cur.view(b)]
        diff = torch.empty_like(pts)
        d = torch.empty_like(mag)
        dx2, dy2, dz2 = diff.unbind(1)
        for _ in range(1, npoint):
            c = torch.gather(pts, 2, cur.expand(b, 3, 1))  # (B, 3, 1) last pick
            torch.sub(pts, c, out=diff).mul_(diff)  # dx*dx, dy*dy, dz*dz
            torch.add(dx2, dy2, out=d).add_(dz2)  # (dx*dx + dy*dy) + dz*dz
            torch.minimum(temp, d, out=temp)
            arg = temp.argmax(dim=1)  # first maximum in preference order
            cur = arg.view(b, 1, 1)
            picks.append(arg)
        return perm[torch.stack(picks, dim=1)]


# ------------------------------------------------------------------------------------------ ball query
def ball_query(xyz: Tensor, centres: Tensor, radius: float, nsample: int) -> Tensor:
    """Ball query with the semantics of the PointNet++ CUDA kernel.

    Args:
        xyz: ``(B, N, 3)`` points to search.
        centres: ``(B, M, 3)`` ball centres.
        radius: ball radius (> 0), in the units of ``xyz``.
        nsample: number of indices per ball (>= 1; may exceed ``N``).

    Returns:
        ``(B, M, nsample)`` int64 indices into ``N``.

    Semantics (``query_ball_point_kernel``): the *first* ``nsample`` points in index order whose
    squared distance satisfies ``d2 < radius * radius`` (strict; ``radius * radius`` rounded to
    float32 as in the kernel) are listed in index order - not the nearest ones. The remaining slots are
    filled with the first point found. If no point lies in the ball, the kernel writes nothing and the
    official wrapper's zero-initialised output leaves all indices at **0**; this function returns 0 too.
    A centre that is itself one of the points always finds at least itself.

    Memory: a ``(B, M, N)`` float32 distance matrix and an index key of the same size, then a
    ``topk`` of the ``min(nsample, N)`` smallest keys. :func:`ball_query_multi` answers several
    (radius, nsample) pairs from one distance matrix.
    """
    return ball_query_multi(xyz, centres, (radius,), (nsample,))[0]


def ball_query_multi(xyz: Tensor, centres: Tensor, radii: Sequence[float], nsamples: Sequence[int]) -> list[Tensor]:
    """:func:`ball_query` for several scales (``radii[i]``, ``nsamples[i]``) around the same centres.

    Returns one ``(B, M, nsamples[i])`` int64 tensor per scale, each equal to
    ``ball_query(xyz, centres, radii[i], nsamples[i])``; the squared distances are computed once.
    """
    _check_points("xyz", xyz)
    _check_points("centres", centres, batch=xyz.shape[0])
    if len(radii) != len(nsamples) or len(radii) == 0:
        raise ValueError(f"radii and nsamples need one entry per scale, got {len(radii)} and {len(nsamples)}")
    rs = []
    for radius in radii:
        r = float(radius)
        if not math.isfinite(r) or r <= 0:
            raise ValueError(f"radius must be a finite number > 0, got radius={radius!r}")
        rs.append(r)
    for nsample in nsamples:
        _check_int("nsample", nsample, 1)
    b, n, _ = xyz.shape
    m = centres.shape[1]
    out = []
    with torch.no_grad():
        d2 = _sq_dist(centres.detach().to(torch.float32), xyz.detach().to(torch.float32))
        arange = torch.arange(n, device=xyz.device, dtype=torch.int32).expand(b, m, n)
        key = torch.empty(b, m, n, device=xyz.device, dtype=torch.int32)
        outside = torch.tensor(n, device=xyz.device, dtype=torch.int32)
        for r, nsample in zip(rs, nsamples):
            r2 = torch.tensor(r, dtype=torch.float32, device=xyz.device)
            r2 = r2 * r2  # ``float radius2 = radius * radius;`` in float32
            # key = point index where inside, N elsewhere; the smallest keys are the first points found.
            torch.where(d2 < r2, arange, outside, out=key)
            k = min(nsample, n)
            first, _ = torch.topk(key, k, dim=-1, largest=False, sorted=True)
            first = first.to(torch.int64)
            found = first < n
            pad = torch.where(found[..., :1], first[..., :1], torch.zeros_like(first[..., :1]))
            idx = torch.where(found, first, pad)
            if nsample > k:
                idx = torch.cat([idx, pad.expand(b, m, nsample - k)], dim=-1)
            out.append(idx.contiguous())
    return out


# ------------------------------------------------------------------------------------------- gathering
def gather_points(x: Tensor, idx: Tensor) -> Tensor:
    """Gather rows of ``x`` per batch item (``gather_points`` / ``group_points`` kernels).

    Args:
        x: ``(B, N, C)`` features (or points, ``C = 3``).
        idx: ``(B, M)`` or ``(B, M, K)`` integer indices into ``N``.

    Returns:
        ``(B, M, C)`` or ``(B, M, K, C)``; differentiable in ``x`` (gradients of repeated indices
        accumulate, as the kernels' ``atomicAdd`` backward does).
    """
    if not isinstance(x, Tensor) or x.dim() != 3:
        raise ValueError(f"x must have shape (B, N, C), got {tuple(getattr(x, 'shape', ()))}")
    if not isinstance(idx, Tensor) or idx.dim() not in (2, 3):
        raise ValueError(f"idx must have shape (B, M) or (B, M, K), got {tuple(getattr(idx, 'shape', ()))}")
    if idx.dtype.is_floating_point or idx.dtype == torch.bool or idx.is_complex():
        raise ValueError(f"idx must be an integer tensor, got dtype {idx.dtype}")
    if idx.shape[0] != x.shape[0]:
        raise ValueError(f"idx has batch size {idx.shape[0]}, x has {x.shape[0]}")
    b, _, c = x.shape
    flat = idx.reshape(b, -1, 1).to(torch.int64).expand(-1, -1, c)
    out = torch.gather(x, 1, flat)
    return out.reshape(*idx.shape, c)


# ------------------------------------------------------------------------------------------------- kNN
class Neighbours(NamedTuple):
    """What :func:`knn` returns: ``dist`` ``(B, M, k)`` Euclidean distances, ascending, and ``idx`` ``(B, M, k)``
    int64 indices into the reference points."""

    dist: Tensor
    idx: Tensor


def knn(query: Tensor, ref: Tensor, k: int) -> Neighbours:
    """``k`` nearest neighbours of each query point in ``ref``, as GAFA selects them.

    Args:
        query: ``(B, M, 3)`` query points (GAFA: keypoints).
        ref: ``(B, N, 3)`` reference points (GAFA: the observed cloud).
        k: number of neighbours, ``1 <= k <= N``.

    Returns:
        :class:`Neighbours`: ``dist`` ``(B, M, k)`` Euclidean distances, ascending, and ``idx`` ``(B, M, k)``
        int64 indices into ``N``; both detached.

    The official GAFA builds the full Euclidean matrix ``torch.norm(q[:, :, None] - r[:, None], dim=3)``
    and keeps ``argsort()[..., :k]``. This function computes the same matrix with the same op
    (``torch.linalg.vector_norm`` of the coordinate differences, bit-identical to ``torch.norm``; it is
    *not* the square root of ``_sq_dist``, whose rounding differs) and sorts it fully. The official
    ``argsort`` is not stable, so the order of exactly equal distances (duplicated points, or distinct
    squared distances that round to the same square root) is unspecified there; here the sort is
    stable, so ties come in index order. Memory: a ``(B, M, N, 3)`` difference tensor.
    """
    _check_points("query", query)
    _check_points("ref", ref, batch=query.shape[0])
    _check_int("k", k, 1, ref.shape[1], "the number of reference points N")
    with torch.no_grad():
        dist = torch.linalg.vector_norm(query.detach()[:, :, None, :] - ref.detach()[:, None, :, :], dim=3)
        dist, idx = torch.sort(dist, dim=-1, stable=True)
        return Neighbours(dist[..., :k].contiguous(), idx[..., :k].contiguous())


# ------------------------------------------------------------------------------------ 3-NN interpolation
def three_nn(unknown: Tensor, known: Tensor) -> tuple[Tensor, Tensor]:
    """Three nearest ``known`` points of each ``unknown`` point (``three_nn_kernel`` + ``sqrt``).

    Args:
        unknown: ``(B, n, 3)`` points to interpolate to.
        known: ``(B, m, 3)`` points carrying features, ``m >= 1``.

    Returns:
        ``dist`` ``(B, n, 3)`` **Euclidean** distances (the kernel returns squared distances; the
        official ``pointnet2_utils.three_nn`` takes their ``sqrt``, and ``PointnetFPModule`` weights
        by ``1 / (dist + 1e-8)``), ascending; ``idx`` ``(B, n, 3)`` int64 indices into ``m``. Detached.

    Ordering is by the float32 squared distance with strict ``<`` updates, so equal distances keep the
    lower index first. The square root is correctly rounded, as CUDA's ``sqrt`` is. With ``m < 3`` the missing slots keep the kernel's initial values: index 0 and
    distance ``float(1e40) = inf`` (weight 0 in ``PointnetFPModule``).
    """
    _check_points("unknown", unknown)
    _check_points("known", known, batch=unknown.shape[0])
    if known.shape[1] < 1:
        raise ValueError(f"known must hold at least one point, got m={known.shape[1]}")
    with torch.no_grad():
        d2 = _sq_dist(unknown.detach().to(torch.float32), known.detach().to(torch.float32))  # (B, n, m)
        dists, idxs = [], []
        inf = torch.tensor(float("inf"), dtype=d2.dtype, device=d2.device)
        for j in range(3):
            best, arg = d2.min(dim=-1, keepdim=True)  # first minimum = lowest index on ties
            if j < 2:
                d2.scatter_(-1, arg, inf.expand_as(best))
            dists.append(best)
            idxs.append(arg)
        dist2 = torch.cat(dists, dim=-1)
        idx = torch.cat(idxs, dim=-1)
        if known.shape[1] < 3:  # slots the kernel never fills
            slot = torch.arange(3, device=idx.device)
            empty = slot >= known.shape[1]
            idx = idx.masked_fill(empty, 0)
            dist2 = dist2.masked_fill(empty, float("inf"))
        # ``torch.sqrt`` of float32 on CPU is not always correctly rounded (about 0.6% of values are
        # one ulp off); CUDA's is. A double-precision root rounded to float32 is correctly rounded.
        return torch.sqrt(dist2.double()).to(dist2.dtype), idx


def three_interpolate(features: Tensor, idx: Tensor, weight: Tensor) -> Tensor:
    """Weighted sum of three gathered features (``three_interpolate_kernel``).

    Args:
        features: ``(B, m, C)`` features of the known points.
        idx: ``(B, n, 3)`` integer indices into ``m`` (from ``three_nn``).
        weight: ``(B, n, 3)`` weights.

    Returns:
        ``(B, n, C)``: ``f[i0] * w0 + f[i1] * w1 + f[i2] * w2``, summed in that order as the kernel does.
        Differentiable in ``features`` and ``weight``.
    """
    if not isinstance(features, Tensor) or features.dim() != 3:
        raise ValueError(f"features must have shape (B, m, C), got {tuple(getattr(features, 'shape', ()))}")
    b = features.shape[0]
    for name, t in (("idx", idx), ("weight", weight)):
        if not isinstance(t, Tensor) or t.dim() != 3 or t.shape[0] != b or t.shape[2] != 3:
            raise ValueError(f"{name} must have shape (B={b}, n, 3), got {tuple(getattr(t, 'shape', ()))}")
    if idx.shape[1] != weight.shape[1]:
        raise ValueError(f"idx has n={idx.shape[1]} rows but weight has n={weight.shape[1]}")
    if idx.dtype.is_floating_point or idx.dtype == torch.bool:
        raise ValueError(f"idx must be an integer tensor, got dtype {idx.dtype}")
    c = features.shape[2]
    idx = idx.to(torch.int64)
    terms = [
        torch.gather(features, 1, idx[:, :, j : j + 1].expand(-1, -1, c)) * weight[:, :, j : j + 1] for j in range(3)
    ]
    return (terms[0] + terms[1]) + terms[2]
