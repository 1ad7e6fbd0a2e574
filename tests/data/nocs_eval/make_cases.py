"""Move the NOCS reference cases off the knife edges and record the released evaluator's outputs on them.

The cases' inputs (``<case>/inputs.npz``) were first made outside this repository; some of their pairs sat within
rounding of an edge (exact copies whose symmetric cosine rounds above 1, copies shifted by exactly 2 cm), which
made the stored expectations hold on one processor only. This script reads each case's inputs, rotates and
shifts the predictions of such pairs by a fraction of a degree (``tests/metric_cases.py``: ``move_off_edges``,
seeded per case), and records the evaluator's outputs on the result. On inputs already off the edges it changes
nothing, so a rerun only refreshes the outputs. The evaluator is the AG-Pose authors' release,
https://github.com/Leeiieeo/AG-Pose at commit 09daeee6b3297a29595967c1dce822bfaa739cf2:
``utils/evaluation_utils.py`` (``compute_independent_mAP`` as ``evaluate()`` calls it) and
``utils/CATRE_evaluation_utils.py`` (``compute_CATRE_IoU``). None of their code is part of this repository; get
them first (see ``tests/data/housecat6d_eval/make_cases.py``), then, from the repository root::

    python tests/data/nocs_eval/make_cases.py --reference /tmp/AG-Pose

It writes per case ``inputs.npz``, ``expected.npz`` and ``expected_catre.npz`` (keys in
``tests/test_metrics_reference.py``) and ``expected.json`` (the APs by name). The match arrays are the
reference's own: its ``compute_3d_matches``, ``compute_RT_overlaps`` and ``compute_match_from_degree_cm`` are
wrapped to record what they return, and their per-class, score-sorted rows are mapped back to the global rows.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))  # tests/, for metric_cases

from metric_cases import load_reference, move_off_edges, silent_logger  # noqa: E402

COMMIT = "09daeee6b3297a29595967c1dce822bfaa739cf2"
SHA256 = {
    "evaluation_utils.py": "0c4b8d54b428e128edd0a7bcf101c308a3e386be074592111e705508f308c223",
    "CATRE_evaluation_utils.py": "4cea10a12232732a5427be63af7ad69d93aa22f493704fe8e3d0a3bd358a4bf2",
}
SYNSET = ["BG", "bottle", "bowl", "camera", "can", "laptop", "mug"]
IOU_THRESHOLDS, DEGREES, SHIFTS = [0.10, 0.25, 0.50, 0.75], [5, 10], [2, 5]  # as evaluate() passes them
CASE_SEEDS = {"edges": 21, "loose": 22, "medium": 23, "no_predictions": 24, "single_image": 25, "wrong_class": 26}


def load_inputs(folder: Path) -> list[dict[str, np.ndarray]]:
    d = np.load(folder / "inputs.npz")
    go, po = d["gt_offsets"], d["pred_offsets"]
    out = []
    for i in range(len(go) - 1):
        g, p = slice(go[i], go[i + 1]), slice(po[i], po[i + 1])
        r = {k: d[k][g] for k in ("gt_class_ids", "gt_RTs", "gt_scales", "gt_handle_visibility")}
        r |= {k: d[k][p] for k in ("pred_class_ids", "pred_RTs", "pred_scales", "pred_scores")}
        r["pred_bboxes"] = np.ones((po[i + 1] - po[i], 4), np.int32)  # the evaluator only asserts non-zero rows
        out.append(r)
    return out


def flat_inputs(results: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    keys = [k for k in results[0] if k != "pred_bboxes"]
    out = {k: np.concatenate([r[k] for r in results]) for k in keys}
    out["gt_offsets"] = np.cumsum([0] + [len(r["gt_class_ids"]) for r in results])
    out["pred_offsets"] = np.cumsum([0] + [len(r["pred_class_ids"]) for r in results])
    return out


@contextlib.contextmanager
def recording(mod: types.ModuleType, names: tuple[str, ...]):
    """Wrap ``mod``'s functions ``names`` so that each call's name and return value land in the yielded list."""
    log: list[tuple[str, Any]] = []
    saved = {n: getattr(mod, n) for n in names}

    def wrap(name: str):
        def call(*a, **k):
            out = saved[name](*a, **k)
            log.append((name, out))
            return out

        return call

    for n in names:
        setattr(mod, n, wrap(n))
    try:
        yield log
    finally:
        for n, f in saved.items():
            setattr(mod, n, f)


def map_matches(results: list[dict[str, np.ndarray]], log: list[tuple[str, Any]], pose: bool) -> dict[str, np.ndarray]:
    """The recorded per-class calls, in the reference's loop order, as global-row match arrays (see the README of
    ``../shared/nocs_eval``: -1 unmatched, -2 not in the pose set) and the pose pairs' recorded errors."""
    P = sum(len(r["pred_class_ids"]) for r in results)
    G = sum(len(r["gt_class_ids"]) for r in results)
    n_iou, n_deg, n_cm = len(IOU_THRESHOLDS), len(DEGREES) + 1, len(SHIFTS) + 1
    out = dict(pred_iou_match=-np.ones((P, n_iou), np.int64), gt_iou_match=-np.ones((G, n_iou), np.int64))
    if pose:
        out |= dict(pred_pose_match=-2 * np.ones((P, n_deg, n_cm), np.int64))
        out |= dict(gt_pose_match=-2 * np.ones((G, n_deg, n_cm), np.int64))
    pairs: dict[str, list[Any]] = {"pose_pair_pred": [], "pose_pair_gt": [], "pose_pair_deg": [], "pose_pair_cm": []}
    calls = iter(log)
    g0 = p0 = 0
    for r in results:
        gcls, pcls = r["gt_class_ids"].astype(np.int32), r["pred_class_ids"]
        if len(gcls) or len(pcls):
            for cls in range(1, len(SYNSET)):
                grow, prow = g0 + np.flatnonzero(gcls == cls), p0 + np.flatnonzero(pcls == cls)
                name, (gm, pm, _, order) = next(calls)
                assert name == "compute_3d_matches"
                psorted = prow[np.asarray(order, np.int64)] if len(order) else prow[:0]
                for t in range(n_iou):
                    for k, j in enumerate(pm[t] if len(psorted) else []):
                        out["pred_iou_match"][psorted[k], t] = grow[int(j)] if j > -1 else -1
                    for j, k in enumerate(gm[t] if len(grow) else []):
                        out["gt_iou_match"][grow[j], t] = psorted[int(k)] if k > -1 else -1
                if not pose:
                    continue
                name, overlaps = next(calls)
                assert name == "compute_RT_overlaps"
                name, (pgm, ppm) = next(calls)
                assert name == "compute_match_from_degree_cm"
                fp = psorted[pm[0] > -1] if len(psorted) else psorted
                fg = grow[gm[0] > -1] if len(grow) else grow
                out["pred_pose_match"][fp] = -1
                out["gt_pose_match"][fg] = -1
                for k, i in enumerate(fp):
                    out["pred_pose_match"][i] = np.where(
                        ppm[..., k] > -1, fg[np.maximum(ppm[..., k], 0).astype(int)], -1
                    )
                    for j, g in enumerate(fg):
                        pairs["pose_pair_pred"].append(i)
                        pairs["pose_pair_gt"].append(g)
                        pairs["pose_pair_deg"].append(overlaps[k, j, 0])
                        pairs["pose_pair_cm"].append(overlaps[k, j, 1])
                for j, g in enumerate(fg):
                    out["gt_pose_match"][g] = np.where(pgm[..., j] > -1, fp[np.maximum(pgm[..., j], 0).astype(int)], -1)
        g0, p0 = g0 + len(gcls), p0 + len(pcls)
    assert next(calls, None) is None, "the reference made calls this mapping does not know"
    if pose:
        out |= {k: np.asarray(v, np.int64 if k.endswith(("pred", "gt")) else np.float64) for k, v in pairs.items()}
    return out


def all_pairs(mod: types.ModuleType, results: list[dict[str, np.ndarray]], handles: bool) -> dict[str, np.ndarray]:
    """Every same-class (pred, GT) pair of an image (global rows), with the reference's float64 IoU (before the
    float32 rounding of its overlap matrix); handle visibility as the evaluator passes it: the GT's for mugs
    (``handles``, the NOCS evaluator) or 1 (CATRE)."""
    rows: dict[str, list[Any]] = {"pair_pred": [], "pair_gt": [], "pair_iou": []}
    g0 = p0 = 0
    for r in results:
        gcls, pcls = r["gt_class_ids"].astype(np.int32), r["pred_class_ids"]
        for i in range(len(pcls)):
            for j in range(len(gcls)):
                if pcls[i] != gcls[j]:
                    continue
                name = SYNSET[gcls[j]]
                hv = r["gt_handle_visibility"][j] if handles and name == "mug" else 1
                iou = mod.compute_3d_iou_new(r["pred_RTs"][i], r["gt_RTs"][j], r["pred_scales"][i], r["gt_scales"][j], hv, name, name)  # fmt: skip
                for key, value in zip(rows, (p0 + i, g0 + j, iou)):
                    rows[key].append(value)
        g0, p0 = g0 + len(gcls), p0 + len(pcls)
    return {k: np.asarray(v, np.int64 if k != "pair_iou" else np.float64) for k, v in rows.items()}


@contextlib.contextmanager
def quiet():
    """The evaluators print, draw tqdm bars and warn on NaN angles: keep the script's output to its summary."""
    with (
        contextlib.redirect_stdout(io.StringIO()),
        contextlib.redirect_stderr(io.StringIO()),
        np.errstate(all="ignore"),
    ):
        yield


def run_reference(ev: types.ModuleType, catre: types.ModuleType, results: list[dict[str, np.ndarray]]):
    names = ("compute_3d_matches", "compute_RT_overlaps", "compute_match_from_degree_cm")
    with quiet(), recording(ev, names) as log:
        iou_aps, pose_aps = ev.compute_independent_mAP(
            results, SYNSET, degree_thresholds=DEGREES, shift_thresholds=SHIFTS,
            iou_3d_thresholds=IOU_THRESHOLDS, logger=silent_logger(),
        )  # fmt: skip
    nocs = (
        dict(iou_3d_aps=iou_aps, pose_aps=pose_aps)
        | map_matches(results, log, pose=True)
        | all_pairs(ev, results, True)
    )
    with quiet(), recording(catre, ("compute_3d_matches",)) as log:
        catre_aps = catre.compute_CATRE_IoU(results, SYNSET, iou_3d_thresholds=IOU_THRESHOLDS, logger=silent_logger())
    catre_out = dict(iou_3d_aps=catre_aps) | map_matches(results, log, pose=False) | all_pairs(catre, results, False)
    return nocs, catre_out


def ap_names(iou_aps: np.ndarray, pose_aps: np.ndarray | None) -> dict[str, dict[str, float | None]]:
    deg, cm = DEGREES + [360], SHIFTS + [100]
    names = {(d, s): f"{d}deg{s}cm" for d in DEGREES for s in SHIFTS}
    names |= {(d, 100): f"{d}deg" for d in DEGREES} | {(360, s): f"{s}cm" for s in SHIFTS}
    out = {}
    for row, name in enumerate(SYNSET[1:] + ["mean"], start=1):
        d: dict[str, float | None] = {f"IoU{round(t * 100)}": float(v) for t, v in zip(IOU_THRESHOLDS, iou_aps[row])}
        if pose_aps is not None:
            d |= {n: float(pose_aps[row, deg.index(a), cm.index(b)]) for (a, b), n in names.items()}
        out[name] = {k: (None if v is None or np.isnan(v) else v) for k, v in d.items()}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reference", type=Path, default=Path("/tmp/AG-Pose"), help="AG-Pose checkout (09daeee)")
    args = ap.parse_args()
    ev, catre = load_reference(args.reference, SHA256, COMMIT)
    for case, seed in CASE_SEEDS.items():
        folder = HERE / case
        results, moved = move_off_edges(load_inputs(folder), np.random.default_rng(seed))
        nocs, catre_out = run_reference(ev, catre, results)
        np.savez_compressed(folder / "inputs.npz", **flat_inputs(results))
        np.savez_compressed(folder / "expected.npz", **nocs)
        np.savez_compressed(folder / "expected_catre.npz", **catre_out)
        doc = json.loads((folder / "expected.json").read_text())
        doc["made_with"] = (
            f"official AG-Pose evaluator (commit {COMMIT[:7]}), numpy {np.__version__}; inputs moved off the knife "
            f"edges by tests/data/nocs_eval/make_cases.py (seed {seed})"
        )
        if moved:  # kept from the first run, which moved them (a rerun moves none)
            doc["moved_off_edges"] = f"{moved} predictions rotated by 0.4-0.8 degrees and moved by 0.05-0.1 cm"
        doc["ap"] = ap_names(nocs["iou_3d_aps"], nocs["pose_aps"])
        doc["ap_catre"] = ap_names(catre_out["iou_3d_aps"], None)
        (folder / "expected.json").write_text(json.dumps(doc, indent=1) + "\n")
        print(f"{case}: {moved} predictions moved off an edge; mean 10deg5cm {doc['ap']['mean']['10deg5cm']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
