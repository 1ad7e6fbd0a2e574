"""HouseCat6D evaluation against the released evaluator's outputs (``category_set="housecat6d"``).

The expected outputs in tests/data/housecat6d_eval/<case>/ were made by make_cases.py there, which runs AG-Pose's
``utils/housecat6d_eval_utils.py`` (``compute_independent_mAP`` as ``evaluate_housecat`` calls it) and
``utils/CATRE_evaluation_utils.py`` at commit 09daeee, fetched outside this repository.
"""

from __future__ import annotations

import dataclasses
import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from agpose.geometry import CATEGORY_SETS, HOUSECAT6D_CATEGORIES
from agpose.metrics import NOCSPoseMAP, evaluate_results, evaluate_results_full, flatten_results
from agpose.metrics.__main__ import main
from agpose.metrics.categories import resolve_category_set
from agpose.metrics.nocs import curve_rows
from agpose.metrics.results import housecat6d_result_files
from agpose.metrics.table import render, row_names
from metric_cases import IOU_ATOL, assert_degrees_close

pytestmark = pytest.mark.numeric  # also run under the second floating-point setting (tests/test_float_environments.py)

DATA = Path(__file__).resolve().parent / "data" / "housecat6d_eval"
CASES = ["perfect", "misses_fps", "symmetric_yaw", "absent_classes"]
NAMES = list(HOUSECAT6D_CATEGORIES) + ["mean"]
IOU_KEYS = ["IoU10", "IoU25", "IoU50", "IoU75"]
POSE_KEYS = ["5deg2cm", "5deg5cm", "5deg10cm", "10deg2cm", "10deg5cm", "10deg10cm", "5deg", "10deg"]
POSE_KEYS += ["2cm", "5cm", "10cm"]
ATOL = 1e-6


def load_inputs(case: str) -> list[dict[str, np.ndarray]]:
    d = np.load(DATA / case / "inputs.npz")
    go, po = d["gt_offsets"], d["pred_offsets"]
    out = []
    for i in range(len(go) - 1):
        g, p = slice(go[i], go[i + 1]), slice(po[i], po[i + 1])
        r = {k: d[k][g] for k in ("gt_class_ids", "gt_RTs", "gt_scales", "gt_handle_visibility")}
        r |= {k: d[k][p] for k in ("pred_class_ids", "pred_RTs", "pred_scales", "pred_scores", "pred_bboxes")}
        out.append(r)
    return out


def expected(case: str) -> tuple[dict, np.lib.npyio.NpzFile]:
    return json.loads((DATA / case / "expected.json").read_text()), np.load(DATA / case / "expected.npz")


def check_aps(got: dict[str, float], exp: dict, keys: list[str]) -> None:
    assert set(got) == {f"{n}/{k}" for n in NAMES for k in keys}
    bad = []
    for n in NAMES:
        for k in keys:
            e, v = exp[n][k], got[f"{n}/{k}"]
            if (e is None) != np.isnan(v) or (e is not None and abs(v - e) > ATOL):
                bad.append((f"{n}/{k}", v, e))
    assert not bad, bad


def check_pairs(details: dict[str, np.ndarray], e: np.lib.npyio.NpzFile, iou: str) -> None:
    """Our every same-class pair of an image against the reference's IoU and pose errors."""
    pos = {(a, b): k for k, (a, b) in enumerate(zip(details["pair_pred"], details["pair_gt"]))}
    assert len(pos) == len(e["pair_pred"])
    idx = np.array([pos[(a, b)] for a, b in zip(e["pair_pred"], e["pair_gt"])], dtype=np.int64)
    ref = e["pair_iou" if iou == "nocs" else "pair_iou_catre"]
    np.testing.assert_allclose(details["pair_iou"][idx], ref, rtol=0, atol=IOU_ATOL)
    if iou == "nocs":
        assert_degrees_close(details["pair_deg"][idx], e["pair_deg"])  # float32 poses: see metric_cases
        np.testing.assert_allclose(details["pair_cm"][idx], e["pair_cm"], rtol=0, atol=1e-9)


@pytest.mark.parametrize("case", CASES)
def test_flat_aps_equal_reference(case: str) -> None:
    exp, _ = expected(case)
    results = load_inputs(case)
    check_aps(evaluate_results(results, category_set="housecat6d"), exp["ap"], IOU_KEYS + POSE_KEYS)
    check_aps(evaluate_results(results, iou="catre", category_set="housecat6d"), exp["ap_catre"], IOU_KEYS)


@pytest.mark.parametrize("case", CASES)
def test_arrays_and_pairs_equal_reference(case: str) -> None:
    _, e = expected(case)
    results = load_inputs(case)
    for iou, key in (("nocs", "iou_3d_aps"), ("catre", "iou_3d_aps_catre")):
        ev = evaluate_results_full(results, iou, category_set="housecat6d", details=True)
        assert ev.iou_aps.shape == (12, 4) and ev.category_set.name == "housecat6d"
        np.testing.assert_allclose(ev.iou_aps, e[key], rtol=0, atol=ATOL)
        np.testing.assert_array_equal(ev.shift_thresholds, [2, 5, 10, 100])
        if iou == "nocs":
            assert ev.pose_aps is not None and ev.pose_aps.shape == (12, 3, 4)
            np.testing.assert_allclose(ev.pose_aps, e["pose_aps"], rtol=0, atol=ATOL)
        check_pairs(ev.details, e, iou)


def _metric_inputs(results: list[dict[str, np.ndarray]]) -> tuple[list[dict], list[dict]]:
    """The results as 0-based (preds, target) dicts of tensors, as a Lightning module would give them."""
    preds, target = [], []
    for r in results:
        preds.append(
            dict(
                labels=torch.as_tensor(r["pred_class_ids"] - 1),
                scores=torch.as_tensor(r["pred_scores"]),
                RTs=torch.as_tensor(r["pred_RTs"]),
                scales=torch.as_tensor(r["pred_scales"]),
            )
        )
        target.append(
            dict(
                labels=torch.as_tensor(r["gt_class_ids"] - 1),
                RTs=torch.as_tensor(r["gt_RTs"]),
                scales=torch.as_tensor(r["gt_scales"]),
                handle_visibility=torch.as_tensor(r["gt_handle_visibility"]),
            )
        )
    return preds, target


@pytest.mark.parametrize("case", ["misses_fps", "absent_classes"])
def test_metric_equals_reference(case: str) -> None:
    exp, _ = expected(case)
    results = load_inputs(case)
    m = NOCSPoseMAP(category_set="housecat6d")
    m.update(results[:3])
    m.update(results[3:])
    check_aps(m.compute(), exp["ap"], IOU_KEYS + POSE_KEYS)
    m2 = NOCSPoseMAP(category_set=CATEGORY_SETS["housecat6d"])
    preds, target = _metric_inputs(results)
    for p, t in zip(preds, target):
        m2.update(p, t)
    check_aps(m2.compute(), exp["ap"], IOU_KEYS + POSE_KEYS)
    curves = m2.compute_curves()
    assert curves["iou_ap"].shape[0] == len(curve_rows("housecat6d")) == 11


def test_handle_visibility_is_ignored() -> None:
    """The released evaluator sets every handle visibility to 1: hidden handles (here on cups and teapots,
    teapot having the NOCS mug's id 6) change nothing."""
    results = load_inputs("absent_classes")
    assert any((r["gt_handle_visibility"] == 0).any() for r in results)
    ones = [dict(r, gt_handle_visibility=np.ones_like(r["gt_handle_visibility"])) for r in results]
    a, b = evaluate_results(results, category_set="housecat6d"), evaluate_results(ones, category_set="housecat6d")
    assert a.keys() == b.keys() and all(a[k] == b[k] or (np.isnan(a[k]) and np.isnan(b[k])) for k in a)


def test_symmetric_case_needs_glass() -> None:
    """The case tells the released list (bottle, can, glass) from bottle and can alone, and from the NOCS ids."""
    exp, _ = expected("symmetric_yaw")
    results = load_inputs("symmetric_yaw")
    hc = CATEGORY_SETS["housecat6d"]
    for wrong in ((1, 2), (0, 1, 3)):
        got = evaluate_results(results, category_set=dataclasses.replace(hc, symmetric_ids=wrong))
        with pytest.raises(AssertionError):
            check_aps(got, exp["ap"], IOU_KEYS + POSE_KEYS)


def test_class_ids_and_names() -> None:
    results = load_inputs("perfect")
    out = evaluate_results(results, category_set="housecat6d")
    assert row_names(out) == NAMES
    assert out["tube/5deg2cm"] == 1.0 and out["mean/10deg10cm"] == 1.0
    assert render(out, "HouseCat6D").row_count == 11
    with pytest.raises(ValueError, match=r"out of range 1\.\.6"):
        evaluate_results(results)  # NOCS has six classes: ids 7..10 are refused
    bad = [dict(results[0], gt_class_ids=results[0]["gt_class_ids"] + 7)]
    with pytest.raises(ValueError, match=r"out of range 1\.\.10"):
        flatten_results(bad, category_set="housecat6d")
    with pytest.raises(ValueError, match="category_set"):
        resolve_category_set("real275")


def test_nocs_default_unchanged() -> None:
    """The default is NOCS: its names, its keys (no 10 cm metrics) and its grids."""
    r = load_inputs("perfect")[0]
    r = dict(r, gt_class_ids=np.minimum(r["gt_class_ids"], 6), pred_class_ids=np.minimum(r["pred_class_ids"], 6))
    out = evaluate_results([r])
    assert row_names(out) == ["bottle", "bowl", "camera", "can", "laptop", "mug", "mean"]
    assert not any(k.endswith("10cm") for k in out) and len(out) == 7 * 12
    assert evaluate_results_full([r]).shift_thresholds.tolist() == [2, 5, 100]


def test_cli_scores_the_released_layout(tmp_path: Path) -> None:
    """``--categories housecat6d`` on the released test's folder (test_scene*/<frame>.pkl, handle visibility
    None as its test_func writes it), read in evaluate_housecat's order."""
    exp, _ = expected("misses_fps")
    results = load_inputs("misses_fps")
    for i, r in enumerate(results):
        scene = tmp_path / ("test_scene1" if i < 3 else "test_scene2")
        scene.mkdir(exist_ok=True)
        with open(scene / f"{i:06d}.pkl", "wb") as f:
            pickle.dump(dict(r, gt_handle_visibility=None), f)
    assert [p.name for p in housecat6d_result_files(tmp_path)] == [f"{i:06d}.pkl" for i in range(len(results))]
    out = tmp_path / "m.json"
    assert main([str(tmp_path), "--categories", "housecat6d", "--json", str(out)]) == 0
    got = {k: (np.nan if v is None else v) for k, v in json.loads(out.read_text()).items()}
    check_aps(got, exp["ap"], IOU_KEYS + POSE_KEYS)
    assert main([str(tmp_path)]) == 2  # NOCS looks for results*.pkl only
