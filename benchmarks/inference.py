"""Inference speed of ``agpose.predict.Predictor``: frames per second on a synthetic REAL-like frame.

    python benchmarks/inference.py [--preset agpose|agpose_official] [--instances 5] [--repeats 5]

Reports one instance per frame (batch 1) and a typical REAL275 frame (about 4.7 detections: 12,942 GT
objects over 2,754 images), end to end (hole filling, cropping, sampling, network), on CPU and on CUDA
when present. The network is untrained; its speed does not depend on the weights.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from agpose.config import compose, options
from agpose.data.constants import REAL_INTRINSICS
from agpose.data.reader import load_color, load_depth
from agpose.data.synthetic import generate
from agpose.models import AGPose
from agpose.predict import Predictor


def frame(root: Path, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """The test frame of the generated tree with the most instances, its masks repeated up to ``k``."""
    best = None
    for meta in sorted((root / "real" / "test").rglob("*_meta.txt")):
        lines = [line.split() for line in meta.read_text().splitlines() if int(line.split()[1]) > 0]
        if best is None or len(lines) > len(best[1]):
            best = (meta, lines)
    base = str(best[0])[: -len("_meta.txt")]
    mask = np.asarray(Image.open(base + "_mask.png"))
    mask = mask[..., 2] if mask.ndim == 3 else mask
    masks = [mask == int(m[0]) for m in best[1]]
    cls = [int(m[1]) - 1 for m in best[1]]
    reps = -(-k // len(masks))
    return (
        load_color(base + "_color.png"),
        load_depth(base + "_depth.png"),
        np.stack((masks * reps)[:k]),
        (cls * reps)[:k],
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="agpose", choices=options("model"), help="a file of conf/model/")
    p.add_argument("--instances", type=int, default=5, help="detections of the 'typical frame' case")
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads, preset {args.preset}")
    with tempfile.TemporaryDirectory() as tmp:
        root = generate(
            Path(tmp) / "data", n_train=1, n_test=3, seed=0, n_models_train=1, n_models_test=1, progress=False
        )
        devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
        for device in devices:
            torch.manual_seed(0)
            recipe = "official" if args.preset == "agpose_official" else "paper"
            crop = int(compose("train", [f"recipe={recipe}"]).data.image_size)  # 224 / 192
            predictor = Predictor(AGPose.from_preset(args.preset), crop, device=device)
            for k in (1, args.instances):
                color, depth, masks, cls = frame(root, k)
                predictor(color, depth, REAL_INTRINSICS, masks, cls)  # warm-up
                if device == "cuda":
                    torch.cuda.synchronize()
                t0 = time.perf_counter()
                for _ in range(args.repeats):
                    predictor(color, depth, REAL_INTRINSICS, masks, cls)
                if device == "cuda":
                    torch.cuda.synchronize()
                dt = (time.perf_counter() - t0) / args.repeats
                print(f"{device:4s} {k} instance(s)/frame: {1 / dt:6.2f} frames/s ({1e3 * dt:7.1f} ms/frame)")


if __name__ == "__main__":
    main()
