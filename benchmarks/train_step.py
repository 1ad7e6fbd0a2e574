"""Training-step throughput of an AG-Pose preset on this machine, against its practical matmul peak.

    python benchmarks/train_step.py                      # paper preset: B=24 S=192 (paper) and B=8 S=64 (demo)
    python benchmarks/train_step.py --batch 8 --crop 64  # one configuration
    python benchmarks/train_step.py --batch 4 --crop 192 --repeats 5 --profile
    python benchmarks/train_step.py --backbone dino --batch 8 --crop 224   # the released default's backbone

Each configuration runs with both image backbones side by side (``--backbone both``, the default): the
PSP-ResNet-18 and the frozen DINOv2 ViT-S/14 (random weights here: speed does not depend on them; the ViT
runs without autograd, so it holds no activations for backward).

One training step = forward in train mode (online augmentation included), ``LossSet.from_preset('div_ocd')``,
backward, ``torch.optim.Adam(fused=True)`` step as configured in ``conf/model/agpose.yaml``
(``zero_grad(set_to_none=True)`` first). Figures printed per configuration:

* step time: median (and min) over ``--repeats`` timed steps after ``--warmup`` steps, and samples/s;
* FLOPs per sample: ``torch.utils.flop_counter.FlopCounterMode`` on the forward in eval mode (conv and
  matmul only, 1 MAC = 2 FLOPs: the counting of the reference sheet, sec. 5), and the training step
  estimated as 3x the forward (backward ~ 2x forward);
* peak RSS: the process's peak resident memory so far (``getrusage``), a CPU stand-in for the memory the
  same shapes take on a GPU (run one configuration per process to read it for that configuration);
* achieved rate: that estimate / the median step time, as a percentage of the float32 matmul rate of
  ``--peak-size`` square matrices measured in the same run (the machine's practical peak at the same
  thread count; median of several products).

The machine may be shared: medians of several repeats are reported, with the min and the CPU load of
other processes during the timed steps. On a 2-core machine that another job keeps busy, PyTorch's
OpenMP threads spin-wait for each other and every parallel op can stall for a scheduler time slice:
a step took 20-26 s with 2 threads against 3.4-4.4 s with ``--threads 1`` or with
``OMP_WAIT_POLICY=PASSIVE`` in the environment (both measured with one core busy elsewhere). Compare
figures only at the same thread setting and load.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from agpose.losses import LossSet
from agpose.models import AGPose


def make_batch(b: int, n: int, s: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """A synthetic batch with the keys the model and ``LossSet`` read (object-sized cloud, 0.7 m away)."""
    g = torch.Generator().manual_seed(seed)
    pts = torch.randn(b, n, 3, generator=g) * 0.05 + torch.tensor([0.0, 0.0, 0.7])
    return {
        "pts": pts,
        "rgb": torch.randn(b, 3, s, s, generator=g),
        "choose": torch.randint(0, s * s, (b, n), generator=g),
        "category": torch.arange(b) % 6,
        "rotation": torch.eye(3).expand(b, 3, 3).clone(),
        "translation": torch.tensor([0.0, 0.0, 0.7]).expand(b, 3).clone(),
        "size": torch.full((b, 3), 0.1),
        "model_points": torch.rand(b, 1024, 3, generator=g) - 0.5,
    }


def _cpu_snapshot() -> tuple[int, int] | None:
    """(busy jiffies of the whole machine, jiffies of this process) from /proc, or None off Linux."""
    try:
        with open("/proc/stat") as f:
            c = [int(x) for x in f.readline().split()[1:]]
        with open("/proc/self/stat") as f:
            s = f.read().rsplit(")", 1)[1].split()
        return sum(c) - c[3] - c[4], int(s[11]) + int(s[12])
    except (OSError, ValueError, IndexError):
        return None


def other_load(a, b, wall: float) -> float:
    """CPU cores used by *other* processes between two snapshots (nan when unknown)."""
    if a is None or b is None or wall <= 0:
        return float("nan")
    return ((b[0] - a[0]) - (b[1] - a[1])) / os.sysconf("SC_CLK_TCK") / wall


def peak_rss_gib() -> float:
    """The process's peak resident memory so far, GiB (``ru_maxrss`` is in KiB on Linux)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def matmul_rate(size: int, repeats: int = 7) -> float:
    """Median float32 FLOP/s of a ``size x size @ size x size`` product (2 size^3 FLOPs)."""
    a = torch.randn(size, size)
    b = torch.randn(size, size)
    c = torch.empty(size, size)
    torch.mm(a, b, out=c)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        torch.mm(a, b, out=c)
        times.append(time.perf_counter() - t0)
    return 2.0 * size**3 / statistics.median(times)


def forward_flops(model: AGPose, batch: dict[str, torch.Tensor]) -> float:
    """Forward FLOPs per sample (eval mode, conv + matmul, 1 MAC = 2 FLOPs)."""
    was_training = model.training
    model.eval()
    # Not under no_grad: FlopCounterMode's module tracker registers grad hooks on module inputs and
    # fails on parameters that require grad while autograd is off (torch 2.13).
    with FlopCounterMode(display=False) as counter:
        model(batch)
    model.train(was_training)
    return counter.get_total_flops() / batch["pts"].shape[0]


BACKBONES = {
    "resnet": ["model/rgb_backbone=resnet", "model.net.rgb_backbone.pretrained=null"],
    "dino": [
        "model/rgb_backbone=dino",
        "model.net.rgb_backbone.weights=null",
        "model.net.rgb_backbone.allow_random=true",
    ],
}


def run(
    preset: str, loss: str, backbone: str, b: int, s: int, n: int, warmup: int, repeats: int, peak: float, profile: bool
) -> None:
    torch.manual_seed(0)
    model = AGPose.from_preset(preset, BACKBONES[backbone])
    batch = make_batch(b, n, s)
    losses = LossSet.from_preset(loss)
    trainable = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(trainable, lr=1e-4, fused=True)  # as conf/model/agpose.yaml
    flops = forward_flops(model, batch)
    model.train()

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        losses(model(batch), batch)["loss"].backward()
        opt.step()

    for _ in range(warmup):
        step()
    times = []
    snap0, t_start = _cpu_snapshot(), time.perf_counter()
    for _ in range(repeats):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    busy = other_load(snap0, _cpu_snapshot(), time.perf_counter() - t_start)
    med, best = statistics.median(times), min(times)
    train_flops = 3.0 * flops * b
    rate = train_flops / med
    print(
        f"{preset} {backbone:6s} B={b:<3d} S={s:<3d} N={n}  step {med:7.3f} s (min {best:.3f})  {b / med:6.2f} samples/s  "
        f"forward {flops / 1e9:6.3f} GFLOP/sample  step ~{train_flops / 1e9:7.1f} GFLOP (3x fwd)  "
        f"{rate / 1e9:6.1f} GFLOP/s = {100 * rate / peak:5.1f}% of matmul  peak RSS {peak_rss_gib():.1f} GiB  "
        f"(other processes: {busy:.1f} cores)"
    )
    if profile:
        from torch.profiler import ProfilerActivity
        from torch.profiler import profile as prof

        with prof(activities=[ProfilerActivity.CPU], record_shapes=False) as p:
            step()
        print(p.key_averages().table(sort_by="self_cpu_time_total", row_limit=30))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="agpose", choices=("agpose", "agpose_official"), help="a file of conf/model/")
    p.add_argument("--loss", default="div_ocd", help="a file of conf/loss/ (official: the released terms)")
    p.add_argument("--backbone", default="both", choices=("resnet", "dino", "both"), help="the image backbone(s)")
    p.add_argument("--batch", type=int, help="batch size (with --crop: one configuration)")
    p.add_argument("--crop", type=int, help="crop side S (multiple of 8)")
    p.add_argument("--points", type=int, default=1024)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--peak-size", type=int, default=2048)
    p.add_argument("--threads", type=int, help="torch.set_num_threads (default: torch's choice)")
    p.add_argument("--profile", action="store_true", help="print a torch.profiler table of one more step")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.batch is None and args.crop is None:
        configs = [(24, 192), (8, 64)]
    else:
        configs = [(args.batch or 8, args.crop or 64)]
    peak = matmul_rate(args.peak_size)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads "
        f"(OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}, {os.cpu_count()} CPUs); float32 {args.peak_size}^2 matmul "
        f"{peak / 1e9:.1f} GFLOP/s"
    )
    backbones = ["resnet", "dino"] if args.backbone == "both" else [args.backbone]
    for b, s in configs:
        for backbone in backbones:
            run(args.preset, args.loss, backbone, b, s, args.points, args.warmup, args.repeats, peak, args.profile)
    peak_end = matmul_rate(args.peak_size)
    print(f"matmul again at the end: {peak_end / 1e9:.1f} GFLOP/s (a large change means the machine was busy)")


if __name__ == "__main__":
    main()
