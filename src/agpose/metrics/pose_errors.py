"""Rotation and translation errors of aligned (prediction, GT) pose pairs, as the NOCS reference computes them.

``RTs`` are 4x4 similarity transforms ``[s*R | t]`` (t in metres); row k of the prediction arrays goes with
row k of the GT arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["rotation_error_deg", "translation_error_cm"]


def _rotations(RTs: NDArray[np.floating]) -> NDArray[np.floating]:
    """``RT[:3, :3] / cbrt(det)``, per matrix ``(N, 4, 4) -> (N, 3, 3)``, in the input's float dtype."""
    M = np.asarray(RTs)[:, :3, :3]
    R: NDArray[np.floating] = M / np.cbrt(np.linalg.det(M))[:, None, None]
    return R


def _rowdot(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-wise 3-vector dot products ``(N, 3) -> (N,)``, with numpy's ``ndarray.dot`` arithmetic (bit for bit)."""
    dots: NDArray[np.float64] = np.matmul(a[:, None, :], b[:, :, None])[:, 0, 0]
    return dots


def rotation_error_deg(
    pred_RTs: NDArray[np.floating], gt_RTs: NDArray[np.floating], symmetric: ArrayLike
) -> NDArray[np.float64]:
    """Rotation error in degrees ``(K,)`` of aligned (pred, GT) pairs ``(K, 4, 4)``.

    Symmetric pairs (``symmetric`` ``(K,)``: bottle, bowl, can, a mug with hidden GT handle, i.e.
    :func:`agpose.metrics.boxes.is_symmetric_pair` with the GT's class and visibility) use the angle between the
    two y axes, with the reference's *unclipped* arccos (NaN when rounding puts the cosine above 1); the others
    the geodesic angle with the cosine clipped to [-1, 1]. Rotations are the 3x3 blocks divided by the cube
    root of their determinant.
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


def translation_error_cm(pred_RTs: NDArray[np.floating], gt_RTs: NDArray[np.floating]) -> NDArray[np.float64]:
    """Distance between the translations of aligned pairs, in centimetres (absolute, not scale-relative).

    pred_RTs, gt_RTs ``(K, 4, 4)``; returns ``(K,)``.
    """
    d = np.asarray(pred_RTs)[:, :3, 3] - np.asarray(gt_RTs)[:, :3, 3]
    d = d.astype(np.float64)
    return np.sqrt(_rowdot(d, d)) * 100
