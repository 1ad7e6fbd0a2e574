"""Samples per second of the NOCS readers (training: in-process, one worker, all workers; test: frames).

    python benchmarks/data_loading.py                       # generates a small synthetic tree in a temp dir
    python benchmarks/data_loading.py --root data/synthetic --samples 400 --image-size 192
    python benchmarks/data_loading.py --no-fill             # without the IP-Basic hole filling

Training samples come from the camera_real mix (3:1) through ``NOCSDataModule``'s loader, so the figures
include worker start-up amortised over ``--samples``; the test reader is timed in-process (frames and
kept instances per second). Also prints the cost of the hole filling on a full frame and on one crop window.

Then, side by side, whether the loader keeps up with training (paper preset, ``--batch`` x ``--image-size``,
``div_ocd``, Adam; torch's default threads): the training step alone, on one batch held in memory, and
training fed by the loader with the default number of workers (``conf/data``: 2), in samples per second.
When the two are equal, loading is not the bottleneck (on a small machine the workers share its cores with
the step, which the second figure includes). ``--steps 0`` leaves this part out.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import torch

from agpose.data.datamodule import NOCSDataModule
from agpose.data.depth import fill_missing
from agpose.data.nocs import NOCSTestDataset
from agpose.data.reader import load_depth
from agpose.losses import LossSet
from agpose.models import AGPose

DEFAULT_WORKERS = 2  # conf/data/*.yaml: data.num_workers


def time_train(root, workers: int, samples: int, batch: int, args) -> float:
    dm = NOCSDataModule(
        "camera_real",
        root=root,
        image_size=args.image_size,
        num_points=args.num_points,
        batch_size=batch,
        num_mini_batch_per_epoch=max(1, samples // batch),
        num_workers=workers,
        persistent_workers=False,
        fill_holes=not args.no_fill,
        seed=0,
    )
    dm.setup("fit")
    t = time.perf_counter()
    n = sum(len(b["path"]) for b in dm.train_dataloader())
    return n / (time.perf_counter() - t)


def time_training(root, workers: int, steps: int, args, fed: bool) -> float:
    """Samples/s of ``steps`` training steps, each on the loader's next batch (``fed``) or on its first."""
    dm = NOCSDataModule(
        "camera_real",
        root=root,
        image_size=args.image_size,
        num_points=args.num_points,
        batch_size=args.batch,
        num_mini_batch_per_epoch=steps + 1,
        num_workers=workers,
        persistent_workers=False,
        fill_holes=not args.no_fill,
        seed=0,
    )
    dm.setup("fit")
    torch.manual_seed(0)
    model, losses = AGPose.from_preset("agpose").train(), LossSet.from_preset("div_ocd")
    opt = torch.optim.Adam(model.parameters(), lr=1e-4, fused=True)  # as conf/model/agpose.yaml

    def step(batch) -> None:
        opt.zero_grad(set_to_none=True)
        losses(model(batch), batch)["loss"].backward()
        opt.step()

    batches = iter(dm.train_dataloader())
    first = next(batches)
    step(first)  # warm-up; the workers fill their queues meanwhile
    t = time.perf_counter()
    for _ in range(steps):
        step(next(batches) if fed else first)
    return steps * args.batch / (time.perf_counter() - t)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--root", default=None, help="data root (default: generate a small synthetic tree)")
    p.add_argument("--samples", type=int, default=160, help="training samples per measurement")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--test-frames", type=int, default=20)
    p.add_argument("--image-size", type=int, default=224)
    p.add_argument("--num-points", type=int, default=1024)
    p.add_argument("--no-fill", action="store_true", help="turn the hole filling off")
    p.add_argument("--steps", type=int, default=4, help="timed training steps per side-by-side figure (0: none)")
    args = p.parse_args(argv)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the readers alone, as in a worker

    tmp = None
    root = args.root
    if root is None:
        from agpose.data.synthetic import generate

        tmp = tempfile.TemporaryDirectory()
        root = generate(
            os.path.join(tmp.name, "data"), n_train=10, n_test=max(1, args.test_frames // 2), seed=0, progress=False
        )
    cpus = os.cpu_count() or 1
    print(f"root {root}; S={args.image_size} N={args.num_points} fill_holes={not args.no_fill}; {cpus} CPUs")

    depth = load_depth(next(Path(root, "real").glob("train/*/*_depth.png")))
    for label, kw in (("full frame", {}), ("one 200x200 window", {"window": (140, 340, 220, 420)})):
        fill_missing(depth, **kw)
        t = time.perf_counter()
        for _ in range(5):
            fill_missing(depth, **kw)
        print(f"fill_missing, {label}: {(time.perf_counter() - t) / 5 * 1e3:.1f} ms")

    for workers in (0, 1, cpus):
        rate = time_train(root, workers, args.samples, args.batch, args)
        print(
            f"train reader (camera_real), {workers} worker(s){' (in-process)' if workers == 0 else ''}: "
            f"{rate:.1f} samples/s"
        )

    ds = NOCSTestDataset(
        root, "REAL275", image_size=args.image_size, num_points=args.num_points, fill_holes=not args.no_fill
    )
    n = min(len(ds), args.test_frames)
    ds[0]
    t = time.perf_counter()
    inst = sum(int(ds[i]["kept"].sum()) for i in range(n))
    dt = time.perf_counter() - t
    print(f"test reader (REAL275), in-process: {n / dt:.1f} frames/s, {inst / dt:.1f} instances/s")

    if args.steps > 0:
        torch.set_num_threads(threads)
        loader = time_train(root, DEFAULT_WORKERS, args.samples, args.batch, args)
        alone = time_training(root, DEFAULT_WORKERS, args.steps, args, fed=False)
        fed = time_training(root, DEFAULT_WORKERS, args.steps, args, fed=True)
        print(
            f"side by side (paper preset, B={args.batch}, S={args.image_size}, {threads} threads, "
            f"{DEFAULT_WORKERS} workers):"
        )
        print(f"  loader alone          {loader:7.2f} samples/s")
        print(f"  training step alone   {alone:7.2f} samples/s")
        print(
            f"  training from loader  {fed:7.2f} samples/s  ({100 * fed / alone:.0f}% of the step alone: "
            f"{'loading is not the bottleneck' if fed >= 0.9 * alone else 'loading slows training down'})"
        )
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
