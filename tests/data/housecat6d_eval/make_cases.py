"""Make the HouseCat6D reference cases: synthetic inputs, and the released evaluator's outputs on them.

The evaluator is the AG-Pose authors' release, https://github.com/Leeiieeo/AG-Pose at commit
09daeee6b3297a29595967c1dce822bfaa739cf2: ``utils/housecat6d_eval_utils.py`` (``compute_independent_mAP``, called
as its ``evaluate_housecat`` calls it) and ``utils/CATRE_evaluation_utils.py`` (``compute_CATRE_IoU``, which
``evaluate_housecat`` runs too). Those files are not part of this repository (none of their code is copied into
``agpose``); to run this script, get them into a local folder first:

    git clone https://github.com/Leeiieeo/AG-Pose /tmp/AG-Pose
    git -C /tmp/AG-Pose checkout 09daeee6b3297a29595967c1dce822bfaa739cf2
    python tests/data/housecat6d_eval/make_cases.py --reference /tmp/AG-Pose

(only the two files under ``utils/`` are read; their sha256 is checked). They are plain numpy: ``tqdm`` is stubbed
when it is not installed, and the logger they write to is a silent one. The script writes, per case,
``<case>/inputs.npz`` (per-image results flattened with offsets, as ``tests/data/nocs_eval``), ``expected.npz``
(the reference's ``iou_3d_aps`` (12, 4), ``pose_aps`` (12, 3, 4), CATRE ``iou_3d_aps``, and for every same-class
(pred, GT) pair of an image the reference's IoU, degree and cm errors) and ``expected.json`` (the APs by name).
Scores are all distinct (the reference's argsort is not stable, so ties would make the expected numbers depend
on the machine's sort), and each case is moved off the knife edges (``tests/metric_cases.py``: predictions of
pairs within rounding of a threshold, of a NaN angle or of a tie are rotated and shifted a little), so that its
expected outputs hold on every processor. The generated inputs themselves differ in the last float32 bit across
processors: the stored ``inputs.npz`` are the inputs, not a rerun of this script.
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
    "housecat6d_eval_utils.py": "3e650d277d4e51bcce369be19fa8f94fe5706285d420acc755af3e73545fecec",
    "CATRE_evaluation_utils.py": "4cea10a12232732a5427be63af7ad69d93aa22f493704fe8e3d0a3bd358a4bf2",
}
#: As ``evaluate_housecat`` names them (index = 1-based class id).
SYNSET = ["BG", "box", "bottle", "can", "cup", "remote", "teapot", "cutlery", "glass", "shoe", "tube"]
IOU_THRESHOLDS = [0.10, 0.25, 0.50, 0.75]
DEGREES, SHIFTS = [5, 10], [2, 5, 10]  # as evaluate_housecat passes them; the evaluator appends 360 and 100
#: Typical metric box extents (m) per class id, jittered per object.
SIZES = {
    1: (0.16, 0.10, 0.22),
    2: (0.07, 0.24, 0.07),
    3: (0.066, 0.12, 0.066),
    4: (0.11, 0.10, 0.085),
    5: (0.05, 0.025, 0.19),
    6: (0.21, 0.15, 0.14),
    7: (0.025, 0.012, 0.20),
    8: (0.075, 0.13, 0.075),
    9: (0.11, 0.11, 0.29),
    10: (0.045, 0.17, 0.045),
}


# --------------------------------------------------------------------------------------------------
# The reference
# --------------------------------------------------------------------------------------------------


def run_reference(hc: types.ModuleType, catre: types.ModuleType, results: list[dict[str, Any]]) -> dict[str, Any]:
    """The reference's AP arrays, with the inputs prepared as ``evaluate_housecat`` prepares the pickles."""
    final = []
    for r in results:
        r = dict(r)
        r["gt_handle_visibility"] = np.ones_like(r["gt_class_ids"])  # as evaluate_housecat, whatever was stored
        final.append(r)
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        iou_aps, pose_aps = hc.compute_independent_mAP(
            final,
            SYNSET,
            degree_thresholds=DEGREES,
            shift_thresholds=SHIFTS,
            iou_3d_thresholds=IOU_THRESHOLDS,
            logger=silent_logger(),
        )
        catre_aps = catre.compute_CATRE_IoU(final, SYNSET, iou_3d_thresholds=IOU_THRESHOLDS, logger=silent_logger())
    return dict(iou_3d_aps=iou_aps, pose_aps=pose_aps, iou_3d_aps_catre=catre_aps)


def reference_pairs(hc: types.ModuleType, catre: types.ModuleType, results: list[dict[str, Any]]) -> dict[str, Any]:
    """Every same-class (pred, GT) pair of an image (global rows) with the reference's IoU and pose errors.

    The pair functions get what ``compute_3d_matches`` / ``compute_RT_overlaps`` give them (handle visibility 1).
    """
    rows: dict[str, list[float]] = {k: [] for k in ("pair_pred", "pair_gt", "pair_iou", "pair_iou_catre")}
    rows |= {"pair_deg": [], "pair_cm": []}
    g0 = p0 = 0
    for r in results:
        gt_cls, pred_cls = r["gt_class_ids"].astype(np.int32), r["pred_class_ids"]
        for i in range(len(pred_cls)):
            for j in range(len(gt_cls)):
                if pred_cls[i] != gt_cls[j]:
                    continue
                name = SYNSET[gt_cls[j]]
                args = (r["pred_RTs"][i], r["gt_RTs"][j], r["pred_scales"][i, :], r["gt_scales"][j], 1, name, name)
                deg, cm = hc.compute_RT_degree_cm_symmetry(r["pred_RTs"][i], r["gt_RTs"][j], gt_cls[j], 1, SYNSET)
                for key, value in zip(
                    rows,
                    (p0 + i, g0 + j, hc.compute_3d_iou_new(*args), catre.compute_3d_iou_new(*args), deg, cm),
                ):
                    rows[key].append(value)
        g0, p0 = g0 + len(gt_cls), p0 + len(pred_cls)
    out = {k: np.asarray(v, dtype=np.int64 if k in ("pair_pred", "pair_gt") else np.float64) for k, v in rows.items()}
    return out


# --------------------------------------------------------------------------------------------------
# Synthetic scenes
# --------------------------------------------------------------------------------------------------


def rot_axis(axis: np.ndarray, deg: float) -> np.ndarray:
    """Rotation by ``deg`` degrees about the unit vector ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    th = np.deg2rad(deg)
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def rot_y(deg: float) -> np.ndarray:
    return rot_axis(np.array([0.0, 1.0, 0.0]), deg)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def make_object(rng: np.random.Generator, cls: int, slot: int) -> dict[str, Any]:
    """A GT object of class ``cls`` at a free place of the image (``slot`` spreads objects of one image)."""
    size = np.asarray(SIZES[cls]) * rng.uniform(0.85, 1.15, size=3)
    t = np.array([-0.45 + 0.3 * (slot % 4), -0.2 + 0.25 * (slot // 4), 1.0]) + rng.uniform(-0.03, 0.03, size=3)
    return dict(cls=cls, R=random_rotation(rng), t=t, size=size, visible=1)


def noisy(
    rng: np.random.Generator, obj: dict[str, Any], deg: float, cm: float, size_noise: float = 0.03
) -> dict[str, Any]:
    """A prediction of ``obj``: rotated by ``deg`` about a random axis, moved by ``cm``, size jittered."""
    d = rng.normal(size=3)
    R = rot_axis(rng.normal(size=3), deg) @ obj["R"]
    t = obj["t"] + cm / 100 * d / np.linalg.norm(d)
    return dict(cls=obj["cls"], R=R, t=t, size=obj["size"] * (1 + rng.uniform(-size_noise, size_noise, size=3)))


def exact(obj: dict[str, Any]) -> dict[str, Any]:
    return dict(cls=obj["cls"], R=obj["R"], t=obj["t"], size=obj["size"])


def yawed(rng: np.random.Generator, obj: dict[str, Any], yaw: float) -> dict[str, Any]:
    """A prediction rotated by ``yaw`` degrees about the object's own y axis, with a small pose error."""
    p = noisy(rng, obj, rng.uniform(0.5, 2.0), rng.uniform(0.2, 1.0), 0.01)
    p["R"] = p["R"] @ rot_y(yaw)
    return p


def to_result(gts: list[dict[str, Any]], preds: list[dict[str, Any]], scores: np.ndarray) -> dict[str, Any]:
    """One image's dict with the keys, dtypes and pose layout of the released ``test_func`` (HouseCat6D)."""
    g_rt = np.zeros((len(gts), 4, 4))
    for k, o in enumerate(gts):
        g_rt[k] = np.eye(4)
        g_rt[k, :3, :3] = o["R"] * np.linalg.norm(o["size"])
        g_rt[k, :3, 3] = o["t"]
    p_rt = np.zeros((len(preds), 4, 4), dtype=np.float32)
    for k, o in enumerate(preds):
        p_rt[k] = np.eye(4)
        p_rt[k, :3, :3] = o["R"] * np.linalg.norm(o["size"])
        p_rt[k, :3, 3] = o["t"]
    g_size = np.array([o["size"] for o in gts]).reshape(-1, 3)
    p_size = np.array([o["size"] for o in preds]).reshape(-1, 3)
    return dict(
        gt_class_ids=np.array([o["cls"] for o in gts], dtype=np.int64),
        gt_bboxes=np.tile(np.array([10, 10, 60, 60]), (len(gts), 1)),
        gt_RTs=g_rt,
        gt_scales=g_size / np.linalg.norm(g_size, axis=1, keepdims=True),
        gt_handle_visibility=np.array([o["visible"] for o in gts], dtype=np.int64),
        pred_class_ids=np.array([o["cls"] for o in preds], dtype=np.int64),
        pred_bboxes=np.tile(np.array([10, 10, 60, 60]), (len(preds), 1)),
        pred_scores=np.asarray(scores, dtype=np.float32),
        pred_RTs=p_rt,
        pred_scales=(p_size / np.linalg.norm(p_size, axis=1, keepdims=True)).astype(np.float32),
    )


def with_scores(rng: np.random.Generator, images: list[tuple[list[Any], list[Any]]]) -> list[dict[str, Any]]:
    """Results with distinct scores over the whole case (no ties anywhere)."""
    n = sum(len(p) for _, p in images)
    scores = (0.05 + 0.9 * (rng.permutation(n) + rng.uniform(0.2, 0.8, size=n)) / n).astype(np.float32)
    assert len(np.unique(scores)) == n
    out, k = [], 0
    for gts, preds in images:
        out.append(to_result(gts, preds, scores[k : k + len(preds)]))
        k += len(preds)
    return out


def case_perfect(rng: np.random.Generator) -> list[dict[str, Any]]:
    """Four images, every class at least once; each prediction is its GT (rounded to float32 as test_func), then
    rotated by under a degree and moved by under 0.1 cm off the knife edges (exact copies sit on them)."""
    classes = [[1, 2, 3, 4], [5, 6, 7, 8], [9, 10, 2, 8], [3, 8, 1, 6, 2]]
    images = []
    for cls_list in classes:
        gts = [make_object(rng, c, k) for k, c in enumerate(cls_list)]
        images.append((gts, [exact(o) for o in gts]))
    return with_scores(rng, images)


def case_misses_fps(rng: np.random.Generator) -> list[dict[str, Any]]:
    """Five images, errors from 1 deg / 0.5 cm to 40 deg / 15 cm, missed GTs, duplicates and wrong-class boxes."""
    images = []
    for im in range(5):
        cls_list = list(rng.choice(np.arange(1, 11), size=6, replace=False))
        gts = [make_object(rng, int(c), k) for k, c in enumerate(cls_list)]
        for o in gts[:2]:
            o["visible"] = 0  # ignored by the HouseCat6D evaluator
        preds = []
        for k, o in enumerate(gts):
            if k == im % 6:
                continue  # a missed GT
            deg, cm = [(1.5, 0.6), (4.0, 1.5), (7.0, 3.0), (8.5, 7.0), (20.0, 4.0), (40.0, 15.0)][(k + im) % 6]
            preds.append(noisy(rng, o, deg * rng.uniform(0.8, 1.2), cm * rng.uniform(0.8, 1.2)))
            if k == (im + 2) % 6:  # a duplicate, a little worse
                preds.append(noisy(rng, o, deg + 3, cm + 1))
        ghost = make_object(rng, int(1 + (im * 3) % 10), 7)  # a box where there is no object of its class
        ghost["t"] = ghost["t"] + np.array([0.0, 0.0, 0.4])
        preds.append(exact(ghost))
        rng.shuffle(preds)  # type: ignore[arg-type]
        images.append((gts, preds))
    return with_scores(rng, images)


def case_symmetric_yaw(rng: np.random.Generator) -> list[dict[str, Any]]:
    """Three images; bottle, can and glass predicted rotated about their y axis by 25 to 170 degrees (free for
    symmetric classes), and box, cup, teapot, tube rotated the same way (penalised)."""
    images = []
    yaws = rng.uniform(25, 170, size=(3, 7))
    for im in range(3):
        gts = [make_object(rng, c, k) for k, c in enumerate([2, 3, 8, 1, 4, 6, 10])]
        preds = [yawed(rng, o, yaws[im, k]) for k, o in enumerate(gts)]
        preds.append(noisy(rng, gts[2 * im % 7], 2.0, 0.5))  # a second, better-aligned prediction
        images.append((gts, preds))
    return with_scores(rng, images)


def case_absent_classes(rng: np.random.Generator) -> list[dict[str, Any]]:
    """Seven images: an empty one, one with predictions and no GT, tube predicted but never in the GT (NaN IoU
    APs), shoe in neither (0), remote in the GT but never predicted (0), hidden handles set on cups and
    teapots (ignored)."""
    layouts = [[1, 2, 4], [], [3, 6, 8, 5], [4, 6, 2], [], [7, 8, 1, 5], [3, 4, 7]]
    images = []
    for im, cls_list in enumerate(layouts):
        gts = [make_object(rng, c, k) for k, c in enumerate(cls_list)]
        for o in gts:
            if o["cls"] in (4, 6):
                o["visible"] = 0
        preds = [noisy(rng, o, rng.uniform(1, 12), rng.uniform(0.3, 6)) for o in gts if o["cls"] != 5]
        if im in (0, 3):
            preds.append(exact(make_object(rng, 10, 6)))  # tube, absent from every GT
        if im == 1:
            preds += [exact(make_object(rng, c, k)) for k, c in enumerate([2, 9])]
        images.append((gts, preds))
    return with_scores(rng, images)


CASES = {
    "perfect": (case_perfect, 1),
    "misses_fps": (case_misses_fps, 2),
    "symmetric_yaw": (case_symmetric_yaw, 3),
    "absent_classes": (case_absent_classes, 4),
}


# --------------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------------


def flat_inputs(results: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    keys = [k for k in results[0] if k not in ("gt_bboxes",)]
    out = {k: np.concatenate([r[k] for r in results]) for k in keys}
    out["gt_offsets"] = np.cumsum([0] + [len(r["gt_class_ids"]) for r in results])
    out["pred_offsets"] = np.cumsum([0] + [len(r["pred_class_ids"]) for r in results])
    return out


def ap_names(iou_aps: np.ndarray, pose_aps: np.ndarray | None) -> dict[str, dict[str, float | None]]:
    """``{name: {metric: AP or None for NaN}}`` for the ten classes and the mean (reference rows 1..11)."""
    deg, cm = DEGREES + [360], SHIFTS + [100]
    pose_names = {(d, s): f"{d}deg{s}cm" for d in DEGREES for s in SHIFTS}
    pose_names |= {(d, 100): f"{d}deg" for d in DEGREES} | {(360, s): f"{s}cm" for s in SHIFTS}
    out = {}
    for row, name in enumerate(SYNSET[1:] + ["mean"], start=1):
        d: dict[str, float | None] = {f"IoU{round(t * 100)}": float(v) for t, v in zip(IOU_THRESHOLDS, iou_aps[row])}
        if pose_aps is not None:
            d |= {n: float(pose_aps[row, deg.index(a), cm.index(b)]) for (a, b), n in pose_names.items()}
        out[name] = {k: (None if v is None or np.isnan(v) else v) for k, v in d.items()}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reference", type=Path, default=Path("/tmp/AG-Pose"), help="AG-Pose checkout (09daeee)")
    ap.add_argument("--out", type=Path, default=HERE)
    args = ap.parse_args()
    hc, catre = load_reference(args.reference, SHA256, COMMIT)
    for name, (make, seed) in CASES.items():
        results = make(np.random.default_rng(seed))
        results, moved = move_off_edges(results, np.random.default_rng(seed + 100), "housecat6d")
        ref = run_reference(hc, catre, results)
        pairs = reference_pairs(hc, catre, results)
        folder = args.out / name
        folder.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(folder / "inputs.npz", **flat_inputs(results))
        np.savez_compressed(folder / "expected.npz", **ref, **pairs)
        doc = dict(
            case=name,
            note=" ".join((make.__doc__ or "").split()),
            images=len(results),
            n_gt=int(sum(len(r["gt_class_ids"]) for r in results)),
            n_pred=int(sum(len(r["pred_class_ids"]) for r in results)),
            made_with=f"AG-Pose utils/housecat6d_eval_utils.py + CATRE_evaluation_utils.py at {COMMIT[:7]}, "
            f"numpy {np.__version__}; tests/data/housecat6d_eval/make_cases.py (seed {seed})",
            moved_off_edges=f"{moved} predictions rotated by 0.4-0.8 degrees and moved by 0.05-0.1 cm",
            ap=ap_names(ref["iou_3d_aps"], ref["pose_aps"]),
            ap_catre=ap_names(ref["iou_3d_aps_catre"], None),
        )
        (folder / "expected.json").write_text(json.dumps(doc, indent=1) + "\n")
        print(
            f"{name}: {moved} predictions moved off an edge, {doc['images']} images, {doc['n_gt']} GT, {doc['n_pred']} predictions; mean",
            doc["ap"]["mean"],
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
