"""Knife edges of the NOCS evaluation: kept out of the stored cases, and tested on purpose.

A decision within rounding of an edge (a threshold, the domain of ``arccos``, a tie in the greedy matching)
goes one way on one processor and the other way on the next (see ``tests/metric_cases.py``). The stored reference
cases are built off the edges, which the first test checks with our evaluator: moving every float input by a few
ulps must change no AP and no match. The edges themselves are tested with inputs whose every float is computed
exactly on any processor (dyadic rotations with determinant exactly 1, translations whose distance rounds to
the threshold itself), with the released evaluator's behaviour on them written out; it was checked by running
AG-Pose 09daeee's ``utils/evaluation_utils.py`` on these very inputs.
"""

from __future__ import annotations

import numpy as np
import pytest

import test_metrics_housecat6d as hc_cases
import test_metrics_reference as nocs_cases
from agpose.metrics import evaluate_results_full
from metric_cases import knife_edge_rows, perturbed

pytestmark = pytest.mark.numeric  # also run under the second floating-point setting (tests/test_float_environments.py)

NOCS_CASES = [("nocs", c) for c in nocs_cases.OWN_CASES]
HC_CASES = [("housecat6d", c) for c in hc_cases.CASES]


def _load(category_set: str, case: str) -> list[dict]:
    if category_set == "nocs":
        return nocs_cases.load_inputs(nocs_cases.OWN / case)
    return hc_cases.load_inputs(case)


def _decisions(results: list[dict], category_set: str) -> dict[str, np.ndarray]:
    """Every AP and match array of both IoU methods (the NaN APs of absent classes as NaN)."""
    out = {}
    for iou in ("nocs", "catre"):
        ev = evaluate_results_full(results, iou, category_set=category_set, details=True)
        out[f"{iou}/iou_aps"] = ev.iou_aps
        if ev.pose_aps is not None:
            out[f"{iou}/pose_aps"] = ev.pose_aps
        for k in ("pred_iou_match", "gt_iou_match", "pred_pose_match", "gt_pose_match"):
            if k in ev.details:
                out[f"{iou}/{k}"] = np.asarray(ev.details[k])
    return out


def test_cases_are_listed() -> None:
    assert len(NOCS_CASES) >= 6 and len(HC_CASES) == 4


@pytest.mark.parametrize(("category_set", "case"), NOCS_CASES + HC_CASES, ids=lambda v: str(v))
def test_stored_case_is_off_the_edges(category_set: str, case: str) -> None:
    """No pair within the margins of an edge, and up to 4 ulps on every pose and scale entry change nothing."""
    results = _load(category_set, case)
    assert knife_edge_rows(results, category_set) == set()
    base = _decisions(results, category_set)
    for seed in range(3):
        moved = _decisions(perturbed(results, seed), category_set)
        for k, v in base.items():
            np.testing.assert_array_equal(moved[k], v, err_msg=f"{case}: {k} moved with 4 ulps (seed {seed})")


def test_perturbation_finds_an_edge() -> None:
    """The check above can fail: a prediction exactly 2 cm from its GT flips with a few ulps."""
    r = _edge_image()
    assert 2 in knife_edge_rows([r])
    flips = [
        not np.array_equal(
            _decisions(perturbed([r], s), "nocs")["nocs/pose_aps"], _decisions([r], "nocs")["nocs/pose_aps"]
        )
        for s in range(8)
    ]
    assert any(flips)


# --------------------------------------------------------------------------------------------------
# Edges on purpose: inputs that every processor computes exactly
# --------------------------------------------------------------------------------------------------

#: A rotation with determinant exactly 1 and entries exact in float32 (max |M^T M - I| = 9.2e-4, within the
#: evaluator's check of 1e-3): its y column (0, 1, 15/16384) has ``y.y / (|y| |y|)`` rounding to 1 + 2^-52, and
#: ``trace(M M^T)`` is 3 + 8.4e-7. Both are exact sums of exact products, whatever the BLAS kernel.
M_EDGE = np.eye(3)
M_EDGE[2, 1] = 15 / 16384
EXTENTS = np.array([0.5, 0.75, 0.5]) / np.linalg.norm([0.5, 0.75, 0.5])


def _rt(M: np.ndarray, t: tuple[float, float, float], dtype: type) -> np.ndarray:
    RT = np.eye(4)
    RT[:3, :3], RT[:3, 3] = M, t
    return RT.astype(dtype)


def _edge_image() -> dict[str, np.ndarray]:
    """One image, one prediction per GT: bottle and camera with ``M_EDGE`` predicted exactly; can and mug
    (handle visible) predicted 0.02 m off along x (distance 2.0 cm exactly), laptop 0.05 m off (5.0 cm exactly).
    Every other coordinate is equal, so each difference is exactly one float."""
    gts = [(1, M_EDGE, (0, 0, 1.0)), (3, M_EDGE, (0.5, 0, 1.5)), (4, np.eye(3), (-0.02, 0.5, 2.0))]
    gts += [(5, np.eye(3), (-0.05, -0.5, 2.5)), (6, np.eye(3), (-0.02, 0.5, 3.0))]
    preds = [(c, M, (0.0, t[1], t[2]) if c in (4, 5, 6) else t) for c, M, t in gts]
    n = len(gts)
    return dict(
        gt_class_ids=np.array([g[0] for g in gts], np.int32),
        gt_RTs=np.stack([_rt(M, t, np.float64) for _, M, t in gts]),
        gt_scales=np.tile(EXTENTS, (n, 1)),
        gt_handle_visibility=np.ones(n, np.int64),
        pred_class_ids=np.array([p[0] for p in preds]),
        pred_RTs=np.stack([_rt(M, t, np.float32) for _, M, t in preds]),
        pred_scales=np.tile(EXTENTS, (n, 1)).astype(np.float32),
        pred_scores=np.linspace(0.9, 0.5, n).astype(np.float32),
        pred_bboxes=np.ones((n, 4), np.int32),
    )


def test_edge_inputs_are_exact() -> None:
    r = _edge_image()
    d = r["pred_RTs"][:, :3, 3].astype(np.float64) - r["gt_RTs"][:, :3, 3]
    np.testing.assert_array_equal(d[2:], [[0.02, 0, 0], [0.05, 0, 0], [0.02, 0, 0]])
    assert np.linalg.det(M_EDGE) == 1.0 and np.linalg.det(M_EDGE.astype(np.float32)) == 1.0
    y = M_EDGE[:, 1]
    assert y @ y / (np.sqrt(y @ y) * np.sqrt(y @ y)) > 1.0


def test_reference_quirks_on_exact_edges() -> None:
    """What the released evaluator does on the edges, and so do we:

    - bottle (symmetric, unclipped ``arccos``): the cosine rounds above 1, the angle is NaN, and the pair
      *matches* at every threshold (its test is ``deg > t``, False for NaN);
    - camera (clipped ``arccos``): ``(trace - 1) / 2`` rounds above 1, is clipped, and the angle is 0;
    - can and mug at exactly 2.0 cm, laptop at exactly 5.0 cm: a distance equal to the threshold matches.
    """
    ev = evaluate_results_full([_edge_image()], details=True)
    deg, cm = ev.details["pair_deg"], ev.details["pair_cm"]
    assert np.isnan(deg[0]) and np.array_equal(deg[1:], np.zeros(4))
    np.testing.assert_array_equal(cm, [0.0, 0.0, 2.0, 5.0, 2.0])
    assert ev.pose_aps is not None
    pose = ev.pose_aps[1:7]  # classes; [degree 5/10/360, cm 2/5/100]
    np.testing.assert_array_equal(pose[[0, 2, 3, 5]], np.ones((4, 3, 3)))  # bottle, camera, can, mug
    np.testing.assert_array_equal(pose[4], [[0, 1, 1]] * 3)  # laptop: out at 2 cm, in at 5 cm
    np.testing.assert_array_equal(pose[1], np.zeros((3, 3)))  # bowl: absent from GT and predictions
    np.testing.assert_array_equal(ev.iou_aps[[1, 3, 4, 5, 6]], np.ones((5, 4)))
