"""NOCS evaluation against the official evaluator's outputs (shared worked cases and our own cases).

The expected outputs of our own cases (tests/data/nocs_eval/*) were made by running the official AG-Pose
evaluator (commit 09daeee) on CPU; ``make_cases.py`` there moved their inputs off the knife edges (no decision
within rounding of a threshold, a NaN angle or a tie; ``tests/test_metrics_knife_edges.py`` checks it), so the
APs and matches are compared exactly and the float errors with tolerances that follow from float32 poses.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agpose.metrics import evaluate_results, evaluate_results_full
from agpose.metrics.nocs import FINE_DEGREE_THRESHOLDS, FINE_IOU_THRESHOLDS, FINE_SHIFT_THRESHOLDS
from metric_cases import IOU_ATOL, assert_degrees_close

pytestmark = pytest.mark.numeric  # also run under the second floating-point setting (tests/test_float_environments.py)

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "nocs_eval"
OWN = ROOT / "tests" / "data" / "nocs_eval"
SHARED_CASES = ["small", "perfect", "absent_class_with_fp"]
OWN_CASES = sorted(p.name for p in OWN.iterdir() if p.is_dir()) if OWN.is_dir() else []
NAMES = ["bottle", "bowl", "camera", "can", "laptop", "mug", "mean"]
POSE_KEYS = ["5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "5deg", "10deg", "2cm", "5cm"]
IOU_KEYS = ["IoU10", "IoU25", "IoU50", "IoU75"]


def load_inputs(case_dir: Path) -> list[dict]:
    d = np.load(case_dir / "inputs.npz")
    go, po = d["gt_offsets"], d["pred_offsets"]
    out = []
    for i in range(len(go) - 1):
        g, p = slice(go[i], go[i + 1]), slice(po[i], po[i + 1])
        r = {k: d[k][g] for k in ("gt_class_ids", "gt_RTs", "gt_scales", "gt_handle_visibility")}
        r |= {k: d[k][p] for k in ("pred_class_ids", "pred_RTs", "pred_scales", "pred_scores")}
        r["pred_bboxes"] = d["pred_bboxes"][p] if "pred_bboxes" in d else np.ones((po[i + 1] - po[i], 4), np.int32)
        out.append(r)
    return out


def _shared(case: str) -> Path:
    path = SHARED / case
    if not path.is_dir():
        pytest.skip(f"shared worked cases not found at {SHARED}")
    return path


def _check_aps(got: dict[str, float], expected: dict, keys: list[str]) -> None:
    assert set(got) == {f"{n}/{k}" for n in NAMES for k in keys}
    for n in NAMES:
        for k in keys:
            e = expected[n][k]
            v = got[f"{n}/{k}"]
            if e is None:
                assert np.isnan(v), (n, k, v)
            else:
                assert abs(v - e) <= 1e-6, (n, k, v, e)


@pytest.mark.parametrize("case", SHARED_CASES)
def test_shared_case_aps(case: str) -> None:
    path = _shared(case)
    results = load_inputs(path)
    _check_aps(evaluate_results(results), json.loads((path / "expected.json").read_text())["ap"], IOU_KEYS + POSE_KEYS)
    _check_aps(
        evaluate_results(results, iou="catre"),
        json.loads((path / "catre" / "expected.json").read_text())["ap"],
        IOU_KEYS,
    )


@pytest.mark.parametrize("case", SHARED_CASES)
def test_shared_case_arrays(case: str) -> None:
    path = _shared(case)
    results = load_inputs(path)
    for iou, sub in (("nocs", ""), ("catre", "catre")):
        e = np.load(path / sub / "expected.npz")
        ev = evaluate_results_full(results, iou, details=True)
        np.testing.assert_array_equal(ev.iou_aps, e["iou_3d_aps"])
        np.testing.assert_array_equal(ev.details["pred_iou_match"], e["pred_iou_match"])
        np.testing.assert_array_equal(ev.details["gt_iou_match"], e["gt_iou_match"])
        D = ev.details
        pos = {(a, b): k for k, (a, b) in enumerate(zip(D["pair_pred"], D["pair_gt"]))}
        assert len(pos) == len(e["pair_pred"])
        idx = np.array([pos[(a, b)] for a, b in zip(e["pair_pred"], e["pair_gt"])])
        ref = e["pair_iou" if iou == "nocs" else "pair_iou_catre"]
        np.testing.assert_allclose(D["pair_iou"][idx], ref, rtol=0, atol=IOU_ATOL)
        if iou == "nocs":
            np.testing.assert_array_equal(ev.pose_aps, e["pose_aps"])
            np.testing.assert_allclose(D["pair_cm"][idx], e["pair_cm"], rtol=0, atol=1e-9)
            # The shared pair_deg is not bit-exact with the official code (which we match, see the own cases):
            # tiny angles differ at float32 level and the official code has 15 NaN angles in `perfect`, not 11.
            finite = np.isfinite(D["pair_deg"][idx]) & np.isfinite(e["pair_deg"])
            np.testing.assert_allclose(D["pair_deg"][idx][finite], e["pair_deg"][finite], rtol=0, atol=0.05)
            if case != "perfect":  # same reason: its saved pose matches follow those angles
                np.testing.assert_array_equal(D["pred_pose_match"], e["pred_pose_match"])
                np.testing.assert_array_equal(D["gt_pose_match"], e["gt_pose_match"])


@pytest.mark.parametrize("case", ["small", "perfect"])
def test_shared_fine_grid(case: str) -> None:
    path = _shared(case)
    g = np.load(path / "expected_grid.npz")
    np.testing.assert_array_equal(np.array(FINE_IOU_THRESHOLDS), g["iou_thresholds"])
    ev = evaluate_results_full(
        load_inputs(path),
        iou_thresholds=FINE_IOU_THRESHOLDS,
        degree_thresholds=FINE_DEGREE_THRESHOLDS,
        shift_thresholds=FINE_SHIFT_THRESHOLDS,
    )
    np.testing.assert_array_equal(ev.degree_thresholds, g["degree_thresholds"])
    np.testing.assert_array_equal(ev.shift_thresholds, g["shift_thresholds"])
    np.testing.assert_allclose(ev.iou_aps, g["iou_3d_aps"], rtol=0, atol=1e-6)
    # perfect at 0 degrees depends on NaN-vs-tiny angles of exact copies, where the shared grid is not the
    # official code's output (ours equals the official code there); every other entry must agree.
    rows = slice(1, None) if case == "perfect" else slice(None)
    np.testing.assert_allclose(ev.pose_aps[:, rows], g["pose_aps"][:, rows], rtol=0, atol=1e-6)
    if case == "perfect":  # the numpy-2 quirk: one mug's float32 IoU rounds above 1.0 and matches at 1.00
        assert ev.iou_aps[6, -1] == pytest.approx(0.0172, abs=1e-4) and ev.iou_aps[7, -1] > 0


@pytest.mark.parametrize("case", OWN_CASES)
def test_own_case(case: str) -> None:
    path = OWN / case
    results = load_inputs(path)
    exp = json.loads((path / "expected.json").read_text())
    _check_aps(evaluate_results(results), exp["ap"], IOU_KEYS + POSE_KEYS)
    _check_aps(evaluate_results(results, iou="catre"), exp["ap_catre"], IOU_KEYS)
    for iou, fname in (("nocs", "expected.npz"), ("catre", "expected_catre.npz")):
        e = np.load(path / fname)
        ev = evaluate_results_full(results, iou, details=True)
        D = ev.details
        np.testing.assert_array_equal(ev.iou_aps, e["iou_3d_aps"])  # bit for bit
        for k in ("pred_iou_match", "gt_iou_match"):
            np.testing.assert_array_equal(D[k], e[k])
        pos = {(a, b): k for k, (a, b) in enumerate(zip(D["pair_pred"], D["pair_gt"]))}
        assert len(pos) == len(e["pair_pred"])
        idx = np.array([pos[(a, b)] for a, b in zip(e["pair_pred"], e["pair_gt"])], dtype=np.int64)
        if len(idx):
            np.testing.assert_allclose(D["pair_iou"][idx], e["pair_iou"], rtol=0, atol=IOU_ATOL)
        if iou == "nocs":
            np.testing.assert_array_equal(ev.pose_aps, e["pose_aps"])
            for k in ("pred_pose_match", "gt_pose_match"):
                np.testing.assert_array_equal(D[k], e[k])
            j = np.array([pos[(a, b)] for a, b in zip(e["pose_pair_pred"], e["pose_pair_gt"])], dtype=np.int64)
            if len(j):  # the official code's own pose errors, to the float32 rounding of the rotations
                assert_degrees_close(D["pair_deg"][j], e["pose_pair_deg"])
                np.testing.assert_allclose(D["pair_cm"][j], e["pose_pair_cm"], rtol=0, atol=1e-9)
