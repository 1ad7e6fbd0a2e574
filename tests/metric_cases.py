"""Helpers for the stored metric cases (``tests/data/nocs_eval``, ``tests/data/housecat6d_eval``): knife edges.

A stored expectation of the NOCS evaluator holds on every processor only if no decision in it sits within
rounding of an edge. The predictions are float32, and the reference divides them by ``cbrt(det)`` in float32
(LAPACK's ``sgetrf``, whose blocking and FMA use depend on the BLAS kernel), so a rotation error moves by about
1e-4 degrees between machines, and by up to ~0.03 degrees near zero, where ``arccos`` is steepest. What flips:

- a symmetric pair's unclipped ``arccos`` of a cosine that rounds above 1 is NaN on one machine and a tiny
  angle on another (the reference *matches* a NaN pair at every threshold: ``NaN > t`` is False);
- an error within rounding of a degree, centimetre or IoU threshold;
- the reference's greedy matching between two candidates whose IoUs or ``degree + cm`` sums nearly tie.

:func:`knife_edge_rows` finds the predictions in such pairs (with margins far above those rounding sizes),
:func:`move_off_edges` rotates and shifts them a little until none is left (the case generators call it), and
:func:`perturbed` moves every float input by a few ulps, for the test that a stored case is off the edges: its
result must not change. Edges on purpose are tested in ``tests/test_metrics_knife_edges.py``.
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import sys
import types
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agpose.metrics import evaluate_results_full

#: Margins: far above the cross-machine rounding (~1e-4 degrees, ~1e-6 cm, ~1e-15 IoU), far below the errors
#: the cases are built from (tenths of a degree and up).
MIN_DEGREES = 0.3  # below this, the angle is float32 noise and a symmetric pair may be NaN
DEGREE_MARGIN, CM_MARGIN, IOU_MARGIN = 0.02, 0.01, 1e-4
TIE_MARGIN_IOU, TIE_MARGIN_POSE = 1e-6, 1e-3


#: How far a stored IoU may be from ours on another processor: the boxes' corners are float32 products of
#: float32 poses (relative rounding 6e-8 each, ~1.4e-7 measured between BLAS kernels on an IoU of 0.99); the
#: cases keep IoUs 1e-4 away from every threshold.
IOU_ATOL = 2e-6


def degree_tolerance(theta_deg: np.ndarray) -> np.ndarray:
    """How far a stored rotation error may be from ours on another processor, per pair ``(K,) -> (K,)`` degrees.

    The float32 rotations' cosine moves by ~1e-7 between BLAS/LAPACK kernels (measured: 9e-8); allowing 1e-6
    and ``d theta = d cos / sin(theta)`` gives 6e-5 degrees at 90 and 1e-2 at the 0.3-degree floor of the cases.
    """
    t = np.clip(np.asarray(theta_deg, np.float64), MIN_DEGREES, 180 - MIN_DEGREES)
    return np.degrees(1e-6 / np.sin(np.radians(t)))


def assert_degrees_close(ours: np.ndarray, theirs: np.ndarray) -> None:
    """Rotation errors equal within :func:`degree_tolerance`, NaN where the other is NaN."""
    ours, theirs = np.asarray(ours, np.float64), np.asarray(theirs, np.float64)
    np.testing.assert_array_equal(np.isnan(ours), np.isnan(theirs))
    ok = np.isnan(theirs) | (np.abs(ours - theirs) <= degree_tolerance(theirs))
    assert ok.all(), [(int(i), ours[i], theirs[i]) for i in np.flatnonzero(~ok)[:5]]


def _near(values: np.ndarray, thresholds: Iterable[float], margin: float) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64)
    return np.any([np.abs(v - t) < margin for t in thresholds], axis=0) if len(v) else np.zeros(0, bool)


def _near_ties(pred: np.ndarray, values: np.ndarray, margin: float, relevant: np.ndarray) -> np.ndarray:
    """Relevant pairs whose ``values`` is within ``margin`` of another relevant pair's of the same prediction:
    the reference takes each prediction's candidates in the order of that value."""
    out = np.zeros(len(values), bool)
    for p in np.unique(pred[relevant]):
        rows = np.flatnonzero((pred == p) & relevant)
        v = values[rows]
        for i, r in enumerate(rows):
            out[r] = bool(np.sum(np.abs(v - v[i]) < margin) > 1)
    return out


def knife_edge_rows(results: Sequence[dict[str, Any]], category_set: str = "nocs") -> set[int]:
    """Global prediction rows of every same-class pair that sits near an edge (see the module docstring)."""
    ev = evaluate_results_full(results, "nocs", category_set=category_set, details=True)
    D = ev.details
    pp, pg = np.asarray(D["pair_pred"]), np.asarray(D["pair_gt"])
    deg, cm = np.asarray(D["pair_deg"], np.float64), np.asarray(D["pair_cm"], np.float64)
    degrees = [t for t in ev.degree_thresholds if t < 360]
    shifts = [t for t in ev.shift_thresholds if t < 100]
    bad = ~np.isfinite(deg) | (deg < MIN_DEGREES) | _near(deg, degrees, DEGREE_MARGIN) | _near(cm, shifts, CM_MARGIN)
    # every pair passes the (360 degrees, 100 cm) cell, so the order of degree + cm matters for all of them
    bad |= _near_ties(pp, deg + cm, TIE_MARGIN_POSE, np.isfinite(deg))
    for iou in ("nocs", "catre"):
        e = evaluate_results_full(results, iou, category_set=category_set, details=True).details
        assert np.array_equal(e["pair_pred"], pp) and np.array_equal(e["pair_gt"], pg)
        v = np.asarray(e["pair_iou"], np.float64)
        bad |= _near(v, [0.1, 0.25, 0.5, 0.75], IOU_MARGIN)
        bad |= _near_ties(pp, v, TIE_MARGIN_IOU, v >= 0.1 - IOU_MARGIN)
    return {int(r) for r in pp[bad]}


def _rotation(axis: np.ndarray, deg: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    th = np.deg2rad(deg)
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def _row_index(results: Sequence[dict[str, Any]]) -> list[tuple[int, int]]:
    return [(i, k) for i, r in enumerate(results) for k in range(len(r["pred_class_ids"]))]


def move_off_edges(
    results: list[dict[str, Any]], rng: np.random.Generator, category_set: str = "nocs", max_rounds: int = 50
) -> tuple[list[dict[str, Any]], int]:
    """Copies of ``results`` whose knife-edge predictions are rotated by 0.4-0.8 degrees about a random axis and
    moved by 0.05-0.1 cm, round after round until no pair is near an edge; returns them and how many
    predictions were moved (a prediction moved twice counts twice)."""
    out = [{k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in r.items()} for r in results]
    where, moved = _row_index(out), 0
    for _ in range(max_rounds):
        rows = knife_edge_rows(out, category_set)
        if not rows:
            return out, moved
        for row in sorted(rows):
            i, k = where[row]
            RT = out[i]["pred_RTs"][k].astype(np.float64)
            d = rng.normal(size=3)
            RT[:3, :3] = _rotation(rng.normal(size=3), rng.uniform(0.4, 0.8)) @ RT[:3, :3]
            RT[:3, 3] += rng.uniform(0.05, 0.1) / 100 * d / np.linalg.norm(d)
            out[i]["pred_RTs"][k] = RT.astype(out[i]["pred_RTs"].dtype)
            moved += 1
    raise RuntimeError(f"predictions still near an edge after {max_rounds} rounds: {sorted(rows)}")


def _nudge(x: np.ndarray, rng: np.random.Generator, ulps: int) -> np.ndarray:
    """``x`` moved by a random whole number of its own ulps in ``[-ulps, ulps]`` per element."""
    steps = rng.integers(-ulps, ulps + 1, size=x.shape)
    return (x + steps * np.spacing(np.abs(x).astype(x.dtype))).astype(x.dtype)


def perturbed(results: Sequence[dict[str, Any]], seed: int, ulps: int = 4) -> list[dict[str, Any]]:
    """``results`` with every pose and scale entry (not the homogeneous row) moved by up to ``ulps`` ulps."""
    rng = np.random.default_rng(seed)
    out = []
    for r in results:
        r = dict(r)
        for key in ("pred_RTs", "gt_RTs"):
            RT = np.array(r[key], copy=True)
            if len(RT):
                RT[:, :3, :] = _nudge(RT[:, :3, :], rng, ulps)
            r[key] = RT
        for key in ("pred_scales", "gt_scales"):
            r[key] = _nudge(np.asarray(r[key]), rng, ulps) if len(r[key]) else r[key]
        out.append(r)
    return out


# --------------------------------------------------------------------------------------------------
# The released evaluator, for the scripts that make the cases (never imported by a test)
# --------------------------------------------------------------------------------------------------


def load_reference(root: Path, sha256: Mapping[str, str], commit: str) -> list[types.ModuleType]:
    """The evaluator modules ``root/utils/<name>`` for each name of ``sha256``, checked against its digest."""
    try:
        import tqdm  # noqa: F401
    except ImportError:  # the evaluators only wrap loops in tqdm(...)
        stub = types.ModuleType("tqdm")
        stub.tqdm = lambda it, *a, **k: it  # type: ignore[attr-defined]
        sys.modules["tqdm"] = stub
    mods = []
    for name, digest in sha256.items():
        path = root / "utils" / name
        if not path.is_file():
            sys.exit(
                f"{path} not found: get AG-Pose at {commit[:7]} (tests/data/housecat6d_eval/make_cases.py says how)"
            )
        if hashlib.sha256(path.read_bytes()).hexdigest() != digest:
            sys.exit(f"{path} is not the file of AG-Pose commit {commit[:7]} (sha256 differs)")
        spec = importlib.util.spec_from_file_location(f"agpose_ref_{path.stem}", path)
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        mods.append(mod)
    return mods


def silent_logger() -> logging.Logger:
    log = logging.getLogger("nocs_reference")
    log.handlers[:] = [logging.NullHandler()]
    log.propagate = False
    return log
