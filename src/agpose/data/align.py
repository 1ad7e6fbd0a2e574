"""The NOCS-to-depth similarity fit of the released preprocessing (CAMERA training labels).

Self-DPDN's ``utils/align.py`` (the NOCS repository's RANSAC + Umeyama, as SPD's ``lib/align.py``): a RANSAC
over 5-point Umeyama fits, then one Umeyama fit on the best inlier set. Written here from the facts sheet
``raw-nocs-preprocessing.md`` (S4), with the reference's rules and draws:

* inlier threshold: a tenth of the source diameter (twice the largest distance from its centroid), times
  each hypothesis's scale; a point is an inlier when its residual ``|target - (s R source + t)|`` is
  strictly below it;
* each iteration draws 5 indices with replacement (``rng.integers(0, N, 5)``, what a seeded shim gives for
  the reference's ``np.random.randint(N, size=5)``), keeps the hypothesis only when its inlier ratio is
  strictly higher than the best so far, and stops after iteration ``i`` (from 0) once
  ``1 - (1 - ratio^5)^i > 0.99``, so after 2 to 128 iterations;
* a best inlier ratio below 0.1 is a failure: the reference returns ``None`` and its caller then dies with a
  ``TypeError``; here :func:`fit_columns` raises :class:`AlignmentError`, which the build reports.

The arithmetic is the reference's (float64, population variances, the reflection fix), on ``(3, N)`` arrays
with a few vectorised calls instead of its homogeneous ``(4, N)`` matrices, squared residuals against the
squared threshold (no square root per point), and the covariance of the uncentred target with the centred
source (the same sum, less the target's mean times a sum of zero). The 3 x 3 SVD is OpenCV's, not LAPACK's
(NumPy's): the two may flip the signs of a pair of singular vectors, which leaves ``U V^T``, the reflection
test and so the fit unchanged. Sums round in another order and a square can round across the threshold, so a
residual within an ulp of it can fall on the other side: results equal the reference's to float tolerance, not
to the bit.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["AlignmentError", "umeyama", "fit_columns", "MAX_ITERATIONS"]

MAX_ITERATIONS = 128
CONFIDENCE = 0.99
MIN_INLIER_RATIO = 0.1


class AlignmentError(ValueError):
    """The fit failed (non-finite input, or a best inlier ratio below 0.1); the message says which."""


def _det3(m: np.ndarray) -> float:
    """The determinant of a 3x3 matrix, in Python floats (a tenth of ``np.linalg.det``'s call cost)."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    return float(a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g))


def umeyama(
    source: np.ndarray, target: np.ndarray, centred: tuple[np.ndarray, np.ndarray, float] | None = None
) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity ``target ~ s R source + t`` (Umeyama 1991) of ``(3, N)`` float64 columns.

    Returns ``(s, R (3, 3), t (3,))``. Covariance ``centred target @ centred source^T / N`` (the target's mean
    need not be taken off: the centred source's rows sum to zero); from its SVD ``U D V^T``, a reflection
    (``det U det V^T < 0``) negates the last singular value and the last column of ``U``; ``R = U V^T``,
    ``s = sum D / (sum of the source's per-axis population variances)``, ``t = mean target - s R mean source``.
    ``centred``: the source's mean, centred columns and sum of their squares, if known.
    """
    n = source.shape[1]
    tgt_mean = np.add.reduce(target, axis=1) / n
    if centred is None:
        src_mean = np.add.reduce(source, axis=1) / n
        src_c = source - src_mean[:, None]
        src_sq = float(np.einsum("ij,ij->", src_c, src_c))
    else:
        src_mean, src_c, src_sq = centred
    cov = np.einsum("ik,jk->ij", target, src_c) / n  # (a 3 x 3 product of long rows: einsum beats BLAS here)
    if np.isnan(cov).any():
        raise AlignmentError(f"NaN in the similarity fit's input ({n} points)")
    d, u, vh = cv2.SVDecomp(cov)  # a third of np.linalg.svd's call cost
    d = d.ravel()
    if _det3(u) * _det3(vh) < 0.0:
        d[-1] = -d[-1]
        u[:, -1] = -u[:, -1]
    rot = u @ vh
    scale = float(np.add.reduce(d) / (src_sq / n))
    return scale, rot, tgt_mean - scale * (rot @ src_mean)


def fit_columns(src: np.ndarray, tgt: np.ndarray, rng: np.random.Generator) -> tuple[float, np.ndarray, np.ndarray]:
    """RANSAC + Umeyama of ``(3, N)`` float64 correspondences (NOCS ``src``, camera-frame ``tgt``, C-contiguous);
    ``rng`` gives the 5 indices of each hypothesis. Returns ``(s, R (3, 3), t (3,))`` in the target's units.

    Raises :class:`AlignmentError` for a NaN fit or a best inlier ratio below 0.1.
    """
    n = src.shape[1]
    src_mean = np.add.reduce(src, axis=1) / n
    centred = src - src_mean[:, None]
    sq = np.einsum("ij,ij->j", centred, centred)  # |c|^2 per point: the radius, and the variance of the last fit
    threshold = 2 * np.sqrt(sq.max()) / 10.0
    best_ratio, best_idx = 0.0, None  # None: every point
    diff = np.empty_like(src)
    for i in range(MAX_ITERATIONS):
        idx = rng.integers(0, n, size=5)
        if best_ratio == 1.0:  # nothing can beat it: the reference stops here (i = 1), its fit unused
            break
        scale, rot, trans = umeyama(src.take(idx, axis=1), tgt.take(idx, axis=1))
        np.matmul(scale * rot, src, out=diff)
        diff += trans[:, None]
        diff -= tgt
        inside = np.einsum("ij,ij->j", diff, diff) < (scale * threshold) ** 2
        count = int(np.count_nonzero(inside))
        if count / n > best_ratio:
            best_ratio, best_idx = count / n, (None if count == n else np.flatnonzero(inside))
        if (1 - (1 - best_ratio**5) ** i) > CONFIDENCE:
            break
    if best_ratio < MIN_INLIER_RATIO:
        raise AlignmentError(f"RANSAC best inlier ratio {best_ratio:.3f} < {MIN_INLIER_RATIO} ({n} points)")
    if best_idx is None:
        return umeyama(src, tgt, (src_mean, centred, float(np.add.reduce(sq))))
    return umeyama(src.take(best_idx, axis=1), tgt.take(best_idx, axis=1))
