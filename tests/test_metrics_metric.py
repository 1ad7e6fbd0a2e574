"""NOCSPoseMAP (torchmetrics): same numbers as evaluate_results, several input forms, and DDP on 2 CPU processes."""

from __future__ import annotations

import math
import os
import pickle
import tempfile

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from agpose.metrics import NOCSPoseMAP, evaluate_results, evaluate_results_full
from agpose.metrics.nocs import FINE_DEGREE_THRESHOLDS, FINE_IOU_THRESHOLDS, FINE_SHIFT_THRESHOLDS
from test_metrics_reference import OWN, load_inputs

pytestmark = pytest.mark.numeric  # also run under the second floating-point setting (tests/test_float_environments.py)


def _same(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for k in a:
        assert (math.isnan(a[k]) and math.isnan(b[k])) or a[k] == b[k], (k, a[k], b[k])


def _as_tensor_dicts(r: dict) -> tuple[dict, dict]:
    pred = dict(
        labels=torch.from_numpy(r["pred_class_ids"] - 1),
        RTs=torch.from_numpy(r["pred_RTs"]),
        scales=torch.from_numpy(r["pred_scales"]),
        scores=torch.from_numpy(r["pred_scores"]),
    )
    gt = dict(
        labels=torch.from_numpy(r["gt_class_ids"].astype(np.int64) - 1),
        RTs=torch.from_numpy(r["gt_RTs"]),
        scales=torch.from_numpy(r["gt_scales"]),
        handle_visibility=torch.from_numpy(r["gt_handle_visibility"]),
    )
    return pred, gt


@pytest.fixture(scope="module")
def medium() -> list[dict]:
    return load_inputs(OWN / "medium")


@pytest.mark.parametrize("iou", ["nocs", "catre"])
def test_metric_equals_functional(medium, iou) -> None:
    want = evaluate_results(medium, iou=iou)
    m = NOCSPoseMAP(iou=iou)
    for i in range(0, len(medium), 7):  # several images per update
        batch = [_as_tensor_dicts(r) for r in medium[i : i + 7]]
        m.update([p for p, _ in batch], [g for _, g in batch])
    _same(m.compute(), want)
    m.reset()
    m.update(medium)
    _same(m.compute(), want)


def test_metric_rts_forms(medium) -> None:
    """R/t/s + scales, and R/t + metric sizes (AG-Pose's output form), describe the same poses."""
    m1, m2, m3 = NOCSPoseMAP(), NOCSPoseMAP(), NOCSPoseMAP()
    for r in medium[:20]:
        pred, gt = _as_tensor_dicts(r)
        m1.update(pred, gt)
        RT = pred["RTs"].double()
        s = torch.linalg.det(RT[:, :3, :3]) ** (1 / 3)
        R, t = RT[:, :3, :3] / s[:, None, None], RT[:, :3, 3]
        m2.update(dict(labels=pred["labels"], R=R, t=t, s=s, scales=pred["scales"], scores=pred["scores"]), gt)
        m3.update(
            dict(labels=pred["labels"], R=R, t=t, sizes=pred["scales"].double() * s[:, None], scores=pred["scores"]), gt
        )
    a, b, c = m1.compute(), m2.compute(), m3.compute()
    for k in a:  # float64 vs float32 arithmetic: equal up to threshold ties
        assert abs(a[k] - b[k]) < 1e-6 and abs(a[k] - c[k]) < 1e-6, k


def test_metric_bad_input_names_field() -> None:
    m = NOCSPoseMAP()
    gt = dict(labels=torch.tensor([0]), RTs=torch.eye(4)[None], scales=torch.ones(1, 3) / 3**0.5)
    with pytest.raises(ValueError, match=r"image 0: preds.labels\[0\] = 6 is out of range 0..5"):
        m.update(dict(gt, labels=torch.tensor([6]), scores=torch.tensor([0.5])), gt)
    with pytest.raises(ValueError, match="image 1: preds.scores has 2 rows"):
        m.update([dict(gt, scores=torch.tensor([0.5])), dict(gt, scores=torch.tensor([0.5, 0.4]))], [gt, gt])
    with pytest.raises(ValueError, match="mismatched"):
        m.update([dict(gt, scores=torch.tensor([0.5]))], [gt, gt])


def test_compute_curves(medium) -> None:
    m = NOCSPoseMAP()
    m.update(medium)
    cur = m.compute_curves()
    ev = evaluate_results_full(
        medium,
        iou_thresholds=FINE_IOU_THRESHOLDS,
        degree_thresholds=FINE_DEGREE_THRESHOLDS,
        shift_thresholds=FINE_SHIFT_THRESHOLDS,
    )
    np.testing.assert_array_equal(cur["iou_ap"].numpy(), ev.iou_aps[1:])
    np.testing.assert_array_equal(cur["pose_ap"].numpy(), ev.pose_aps[1:])
    assert cur["pose_ap"].shape == (7, 62, 32) and cur["degree_thresholds"][-1] == 360


def _ddp_worker(rank: int, world: int, store: str, chunks: list, out: str) -> None:
    dist.init_process_group("gloo", init_method=f"file://{store}", rank=rank, world_size=world)
    try:
        m = NOCSPoseMAP()
        for batch in chunks[rank]:
            m.update(batch)
        res = m.compute()
        if rank == 0:
            with open(out, "wb") as f:
                pickle.dump(res, f)
    finally:
        dist.destroy_process_group()


@pytest.mark.slow
def test_ddp_two_processes_equals_single(medium) -> None:
    want = evaluate_results(medium)
    half = len(medium) // 2 + 3  # uneven split; ranks take the images in order
    chunks = [[medium[:10], medium[10:half]], [medium[half:]]]
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "out.pkl")
        mp.spawn(_ddp_worker, args=(2, os.path.join(tmp, "store"), chunks, out), nprocs=2, join=True)
        with open(out, "rb") as f:
            got = pickle.load(f)
    _same(got, want)
