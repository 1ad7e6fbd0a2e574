"""Speed of the NOCS evaluation on a REAL275-sized synthetic set (never run as a test).

    python benchmarks/metrics.py                       # ours only
    python benchmarks/metrics.py --reference /path/to/evaluation_utils.py   # + the official code, and a check

The set: 2,754 images, about 13,000 GT objects and 13,000 predictions (noisy copies, duplicates, wrong-class
predictions, false positives, missed objects), seeded. ``--reference`` takes a path to the official AG-Pose
``utils/evaluation_utils.py`` (not part of this repository); it is imported from that path and run on the same
inputs, and the script says whether every AP agrees.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import statistics
import sys
import time

import numpy as np

#: Typical NOCS unit-norm extents per class (bottle, bowl, camera, can, laptop, mug).
_EXTENTS = np.array(
    [[0.35, 0.9, 0.35], [0.8, 0.35, 0.8], [0.6, 0.45, 0.5], [0.45, 0.8, 0.45], [0.75, 0.45, 0.6], [0.65, 0.55, 0.5]]
)
_EXTENTS /= np.linalg.norm(_EXTENTS, axis=1, keepdims=True)


def _rotation(rng: np.random.Generator, n: int, tilt_deg: float = 25.0) -> np.ndarray:
    """Random rotations: a uniform yaw about y and a tilt of the y axis up to ``tilt_deg``."""
    yaw = rng.uniform(0, 2 * np.pi, n)
    cy, sy = np.cos(yaw), np.sin(yaw)
    Ry = np.zeros((n, 3, 3))
    Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 1, 1], Ry[:, 2, 0], Ry[:, 2, 2] = cy, sy, 1, -sy, cy
    axis = rng.normal(size=(n, 3))
    axis[:, 1] = 0
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return _axis_angle(axis, np.deg2rad(rng.uniform(0, tilt_deg, n))) @ Ry


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    K = np.zeros((len(axis), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K = K - np.swapaxes(K, 1, 2)
    a = angle[:, None, None]
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)


def _rt(R: np.ndarray, s: np.ndarray, t: np.ndarray, dtype) -> np.ndarray:
    RT = np.zeros((len(R), 4, 4))
    RT[:, :3, :3] = R * s[:, None, None]
    RT[:, :3, 3] = t
    RT[:, 3, 3] = 1
    return RT.astype(dtype)


def synthesize(
    n_images: int = 2754,
    mean_objects: float = 4.7,
    seed: int = 0,
    p_miss: float = 0.08,
    p_dup: float = 0.05,
    p_wrong: float = 0.03,
    p_fp: float = 0.12,
    rot_noise_deg: float = 6.0,
    t_noise_cm: float = 2.0,
    s_noise: float = 0.08,
) -> list[dict]:
    """Per-image NOCS result dicts (1-based class ids, float32 predictions, distinct scores)."""
    rng = np.random.default_rng(seed)
    results = []
    n_obj = rng.poisson(mean_objects, n_images).clip(0, 12)
    for n in n_obj:
        cls = rng.integers(1, 7, n)
        R = _rotation(rng, n)
        s = rng.uniform(0.12, 0.35, n)
        ext = _EXTENTS[cls - 1] * rng.uniform(0.9, 1.1, (n, 3))
        ext /= np.linalg.norm(ext, axis=1, keepdims=True)
        t = np.stack([rng.uniform(-0.25, 0.25, n), rng.uniform(-0.2, 0.2, n), rng.uniform(0.5, 1.3, n)], 1)
        hv = np.where(cls == 6, rng.random(n) > 0.3, 1).astype(np.int64)
        hv[(cls != 6) & (rng.random(n) < 0.05)] = 0  # ignored for non-mugs
        # predictions
        src = [i for i in range(n) if rng.random() > p_miss]
        src += [i for i in src if rng.random() < p_dup]
        m = len(src)
        src = np.asarray(src, dtype=np.int64)
        pcls = cls[src].copy()
        wrong = rng.random(m) < p_wrong
        pcls[wrong] = rng.integers(1, 7, wrong.sum())
        noise = _axis_angle(_unit(rng.normal(size=(m, 3))), np.deg2rad(np.abs(rng.normal(0, rot_noise_deg, m))))
        pR = noise @ R[src] if m else np.zeros((0, 3, 3))
        ps = s[src] * np.exp(rng.normal(0, s_noise, m))
        pext = ext[src] * np.exp(rng.normal(0, s_noise / 2, (m, 3)))
        pext /= np.linalg.norm(pext, axis=1, keepdims=True) if m else 1
        pt = t[src] + rng.normal(0, t_noise_cm / 100, (m, 3))
        n_fp = rng.binomial(max(n, 1), p_fp)
        fR = _rotation(rng, n_fp, 90)
        fext = _EXTENTS[rng.integers(0, 6, n_fp)]
        ft = np.stack([rng.uniform(-0.3, 0.3, n_fp), rng.uniform(-0.25, 0.25, n_fp), rng.uniform(0.5, 1.4, n_fp)], 1)
        results.append(
            dict(
                gt_class_ids=cls.astype(np.int32),
                gt_RTs=_rt(R, s, t, np.float64),
                gt_scales=ext,
                gt_handle_visibility=hv,
                gt_bboxes=np.ones((n, 4), dtype=np.int32),
                pred_class_ids=np.concatenate([pcls, rng.integers(1, 7, n_fp)]).astype(np.int64),
                pred_RTs=np.concatenate(
                    [_rt(pR, ps, pt, np.float32), _rt(fR, rng.uniform(0.12, 0.35, n_fp), ft, np.float32)]
                ),
                pred_scales=np.concatenate([pext, fext]).astype(np.float32),
                pred_bboxes=np.ones((m + n_fp, 4), dtype=np.int32),
            )
        )
    total = sum(len(r["pred_class_ids"]) for r in results)
    scores = (rng.permutation(total) + 1) / (total + 1)  # distinct, also after the float32 cast
    k = 0
    for r in results:
        p = len(r["pred_class_ids"])
        r["pred_scores"] = scores[k : k + p].astype(np.float32)
        k += p
    return results


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _time(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, default=2754)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=5, help="runs of ours (median reported)")
    ap.add_argument("--iou", default="nocs", choices=("nocs", "catre", "exact"))
    ap.add_argument("--reference", help="path to the official utils/evaluation_utils.py (run once, then compared)")
    args = ap.parse_args(argv)

    from agpose.metrics import evaluate_results

    results = synthesize(args.images, seed=args.seed)
    n_gt = sum(len(r["gt_class_ids"]) for r in results)
    n_pred = sum(len(r["pred_class_ids"]) for r in results)
    print(f"set: {len(results)} images, {n_gt} GT, {n_pred} predictions (seed {args.seed})")
    evaluate_results(results[:50], iou=args.iou)  # warm-up
    ours_t, ours = _time(lambda: evaluate_results(results, iou=args.iou), args.repeat)
    print(f"ours ({args.iou}): {ours_t:.3f} s (median of {args.repeat})")
    print(
        f"  mean IoU25 {ours['mean/IoU25']:.4f} IoU50 {ours['mean/IoU50']:.4f} IoU75 {ours['mean/IoU75']:.4f}"
        + (
            f" 5deg2cm {ours['mean/5deg2cm']:.4f} 10deg5cm {ours['mean/10deg5cm']:.4f}"
            if "mean/5deg2cm" in ours
            else ""
        )
    )
    if not args.reference:
        return 0
    if args.iou == "exact":
        print("the reference has no exact IoU; nothing to compare")
        return 0
    path = args.reference
    if args.iou == "catre":
        path = str(__import__("pathlib").Path(path).with_name("CATRE_evaluation_utils.py"))
    spec = importlib.util.spec_from_file_location("_nocs_reference", path)
    ref = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ref)
    synset = ["BG", "bottle", "bowl", "camera", "can", "laptop", "mug"]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        t0 = time.perf_counter()
        if args.iou == "catre":
            iou_aps, pose_aps = ref.compute_CATRE_IoU(results, synset, iou_3d_thresholds=[0.1, 0.25, 0.5, 0.75]), None
        else:
            iou_aps, pose_aps = ref.compute_independent_mAP(
                results,
                synset,
                degree_thresholds=[5, 10],
                shift_thresholds=[2, 5],
                iou_3d_thresholds=[0.1, 0.25, 0.5, 0.75],
            )
        ref_t = time.perf_counter() - t0
    from agpose.metrics.functional import NOCSEvaluation, to_flat_dict

    expected = to_flat_dict(
        NOCSEvaluation(
            iou_aps,
            pose_aps,
            np.array([0.1, 0.25, 0.5, 0.75]),
            np.array([5.0, 10.0, 360.0]),
            np.array([2.0, 5.0, 100.0]),
        )
    )
    worst = max(abs(ours[k] - v) if not (np.isnan(v) and np.isnan(ours[k])) else 0.0 for k, v in expected.items())
    same_keys = set(expected) == set(ours)
    print(f"reference: {ref_t:.3f} s (one run); speed-up x{ref_t / ours_t:.1f}")
    print(f"numbers agree: {same_keys and worst <= 1e-6} (max |diff| {worst:.3g} over {len(expected)} APs)")
    return 0 if same_keys and worst <= 1e-6 else 1


if __name__ == "__main__":
    sys.exit(main())
