"""Degenerate inputs, perfect predictions and bad input of the NOCS evaluation."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from agpose.metrics import evaluate_results
from agpose.metrics.functional import METRIC_NAMES
from test_metrics_reference import OWN, load_inputs

CATS = ["bottle", "bowl", "camera", "can", "laptop", "mug"]


@pytest.fixture(scope="module")
def medium() -> list[dict]:
    return load_inputs(OWN / "medium")


def _perfect(results):
    out = []
    for r in results:
        r = dict(r)
        r["pred_class_ids"] = r["gt_class_ids"].astype(np.int64)
        r["pred_RTs"], r["pred_scales"] = r["gt_RTs"].copy(), r["gt_scales"].copy()
        r["pred_scores"] = np.linspace(0.9, 0.1, len(r["gt_class_ids"]))
        r["pred_bboxes"] = np.ones((len(r["gt_class_ids"]), 4), np.int32)
        out.append(r)
    return out


def test_perfect_predictions_give_one(medium) -> None:
    res = _perfect(medium)
    assert {c for r in res for c in r["gt_class_ids"]} == set(range(1, 7))
    for iou in ("nocs", "catre", "exact"):
        got = evaluate_results(res, iou=iou)
        assert got and all(v == 1.0 for v in got.values()), (iou, {k: v for k, v in got.items() if v != 1.0})
    assert set(evaluate_results(res)) == {f"{n}/{m}" for n in CATS + ["mean"] for m in METRIC_NAMES}
    assert set(evaluate_results(res, iou="catre")) == {f"{n}/{m}" for n in CATS + ["mean"] for m in METRIC_NAMES[:4]}


def test_edge_semantics() -> None:
    edges = evaluate_results(load_inputs(OWN / "edges"))
    # laptop absent from GT and predictions: 0 everywhere, and the mean is the plain mean over six
    for m in METRIC_NAMES:
        assert edges[f"laptop/{m}"] == 0.0
        assert edges[f"mean/{m}"] == pytest.approx(sum(edges[f"{c}/{m}"] for c in CATS) / 6, abs=1e-12)
    none = evaluate_results(load_inputs(OWN / "no_predictions"))
    assert all(v == 0.0 for v in none.values())
    wrong = evaluate_results(load_inputs(OWN / "wrong_class"))
    assert wrong["mean/IoU75"] < 0.05
    single = json.loads((OWN / "single_image" / "expected.json").read_text())
    assert single["images"] == 1


def test_absent_class_with_false_positives_is_nan(medium) -> None:
    res = copy.deepcopy(medium)
    for r in res:  # remove laptop GT only: its predictions become false positives
        keep = r["gt_class_ids"] != 5
        for k in ("gt_class_ids", "gt_RTs", "gt_scales", "gt_handle_visibility"):
            r[k] = r[k][keep]
    got = evaluate_results(res)
    assert np.isnan(got["laptop/IoU50"]) and np.isnan(got["mean/IoU50"])
    assert got["laptop/10deg5cm"] == 0.0 and not np.isnan(got["mean/10deg5cm"])


def test_empty_inputs() -> None:
    assert all(v == 0.0 for v in evaluate_results([]).values())
    empty = dict(
        gt_class_ids=np.zeros(0, int),
        gt_RTs=np.zeros((0, 4, 4)),
        gt_scales=np.zeros((0, 3)),
        pred_class_ids=np.zeros(0, int),
        pred_RTs=np.zeros(0),
        pred_scales=np.zeros(0),
        pred_scores=np.zeros(0),
    )
    assert all(v == 0.0 for v in evaluate_results([empty, empty]).values())


def _bad(medium, i, **changes):
    res = [dict(r) for r in medium]
    res[i].update(changes)
    return res


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda r: dict(pred_scores=r["pred_scores"][:-1]), ["image 3", "pred_scores", "mismatched"]),
        (lambda r: dict(gt_scales=r["gt_scales"][:-1]), ["image 3", "gt_scales"]),
        (lambda r: dict(gt_handle_visibility=r["gt_handle_visibility"][:-1]), ["image 3", "gt_handle_visibility"]),
        (
            lambda r: dict(pred_class_ids=np.where(np.arange(len(r["pred_class_ids"])) == 1, 7, r["pred_class_ids"])),
            ["image 3", "pred_class_ids[1]", "out of range"],
        ),
        (
            lambda r: dict(gt_class_ids=np.where(np.arange(len(r["gt_class_ids"])) == 0, 0, r["gt_class_ids"])),
            ["image 3", "gt_class_ids[0]", "out of range"],
        ),
        (lambda r: dict(pred_RTs=_set(r["pred_RTs"], (1, 0, 3), np.nan)), ["image 3", "pred_RTs[1]", "not finite"]),
        (
            lambda r: dict(gt_RTs=_set(r["gt_RTs"], (0, 1, 1), r["gt_RTs"][0, 1, 1] * 2)),
            ["image 3", "gt_RTs[0]", "s*R"],
        ),
        (lambda r: dict(pred_RTs=_set(r["pred_RTs"], (0, 3, 0), 0.5)), ["image 3", "pred_RTs[0]", "last row"]),
        (lambda r: dict(pred_scores=_set(r["pred_scores"], (0,), np.inf)), ["image 3", "pred_scores[0]"]),
        (lambda r: dict(pred_bboxes=np.zeros((len(r["pred_class_ids"]), 4), np.int32)), ["image 3", "pred_bboxes[0]"]),
    ],
)
def test_bad_input_names_field_and_image(medium, change, words) -> None:
    res = [dict(r) for r in medium]
    assert len(res[3]["pred_class_ids"]) >= 2 and len(res[3]["gt_class_ids"]) >= 1
    res[3].update(change(res[3]))
    with pytest.raises(ValueError) as err:
        evaluate_results(res)
    for w in words:
        assert w in str(err.value), str(err.value)


def _set(a, idx, v):
    a = a.copy()
    a[idx] = v
    return a


def test_bad_iou_option(medium) -> None:
    with pytest.raises(ValueError, match="iou"):
        evaluate_results(medium, iou="giou")
