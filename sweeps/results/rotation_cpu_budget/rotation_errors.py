"""Rotation errors of a trained run per category, on seen and on held-out instances (GT boxes and masks).

    python sweeps/results/rotation_cpu_budget/rotation_errors.py RUN_DIR [N_ITEMS] [SOURCES]

SOURCES (comma-separated, default all three): ``camera`` and ``real`` are the training splits (the shapes
the network trained on), ``real_test`` the held-out REAL-like test frames (unseen shapes). Each item is one
instance cropped as in training (GT box, GT mask, no augmentation); the network runs in eval mode. For
each category: the median geodesic error (the y-axis error for the symmetric classes), the median error
of the y (up) axis alone, the share under 10 degrees and a histogram; and, to tell the NOCS head from the
pose regressor, the median error of the rotation that a least-squares fit (Umeyama, with scale) of the
predicted keypoint NOCS to the predicted keypoints gives (``nocs-fit``: ``agpose.models.rotation.fit_rotation``,
what ``model.net.test_rotation=keypoint_fit`` reads at test). The first column is always the regressed
rotation, whatever readout the run tested with. Prints markdown-like lines.
"""

import sys
from pathlib import Path

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

import agpose  # noqa: F401  (registers the config resolvers)
from agpose.checkpoint import read_checkpoint
from agpose.data import nocs
from agpose.data.constants import REAL_INTRINSICS
from agpose.geometry import CATEGORIES, SYMMETRIC_IDS
from agpose.models.rotation import fit_rotation

BINS = [0, 10, 20, 45, 90, 135, 180]


def angle_deg(cos: torch.Tensor) -> float:
    return float(torch.rad2deg(torch.acos(cos.clamp(-1, 1))))


def errors(net, cfg, source: str, n_items: int) -> tuple[dict, dict, dict]:
    ds = nocs.NOCSTrainDataset(
        cfg.data.root,
        source,
        image_size=cfg.data.image_size,
        num_points=cfg.data.num_points,
        point_noise=False,
        color_jitter=False,
        image_noise=False,
        seed=123,
    )
    if getattr(net, "test_rotation", "regressed") != "regressed":
        raise ValueError("errors() needs the network's regressed readout (net.test_rotation='regressed')")
    full, up, fit = ({c: [] for c in range(len(CATEGORIES))} for _ in range(3))
    with torch.no_grad():
        for start in range(0, n_items, 16):
            items = [ds[(i % len(ds), 1000 + i)] for i in range(start, min(start + 16, n_items))]
            batch = {k: torch.stack([it[k] for it in items]) for k in ("pts", "rgb", "choose", "category", "rotation")}
            out = net(batch)
            R, R_gt = out["rotation"], batch["rotation"]
            R_fits = fit_rotation(out["keypoints"].float(), out["keypoints_nocs"].float())
            for j, c in enumerate(batch["category"].tolist()):
                R_fit = R_fits[j]
                fit[c].append(
                    angle_deg((R_fit[:, 1] * R_gt[j, :, 1]).sum())
                    if c in SYMMETRIC_IDS
                    else angle_deg(((R_fit.T @ R_gt[j]).trace() - 1) / 2)
                )
                y_err = angle_deg((R[j, :, 1] * R_gt[j, :, 1]).sum())
                up[c].append(y_err)
                full[c].append(y_err if c in SYMMETRIC_IDS else angle_deg(((R[j].T @ R_gt[j]).trace() - 1) / 2))
    return full, up, fit


def main() -> None:
    run = Path(sys.argv[1])
    n_items = int(sys.argv[2]) if len(sys.argv) > 2 else 192
    sources = sys.argv[3].split(",") if len(sys.argv) > 3 else ["camera", "real", "real_test"]
    cfg = OmegaConf.load(run / ".hydra/config.yaml")
    cfg.paths.output_dir = str(run)
    cfg.model.net.test_rotation = "regressed"  # the regressed column; the fit is computed beside it
    module = instantiate(cfg.model)
    module.load_state_dict(read_checkpoint(run / "checkpoints/last.ckpt")["state_dict"])
    net = module.net.eval()
    # the held-out REAL-like test frames read as a training split (their labels have the same keys)
    nocs.TRAIN_SOURCES["real_test"] = ("real/test_list.txt", "obj_models/real_test.pkl", REAL_INTRINSICS, 1)
    for source in sources:
        full, up, fit = errors(net, cfg, source, n_items)
        print(f"== {source}")
        for c, name in enumerate(CATEGORIES):
            a = np.array(full[c])
            if len(a):
                print(
                    f"{name:>7} n={len(a):3d} median {np.median(a):6.1f}  <10deg {100 * np.mean(a < 10):5.1f}%  "
                    f"up-axis median {np.median(up[c]):5.1f}  nocs-fit median {np.median(fit[c]):6.1f}  histogram {BINS}: {np.histogram(a, BINS)[0].tolist()}"
                )


if __name__ == "__main__":
    main()
