"""Forward and forward+backward time per sample and FLOPs per sample of an AG-Pose preset.

    python benchmarks/model_step.py                 # paper preset, B=8, CPU (and CUDA when present)
    python benchmarks/model_step.py --batch 2 --preset agpose_official --repeats 3

FLOPs are counted with ``torch.utils.flop_counter.FlopCounterMode`` (conv and matmul only, 1 MAC = 2 FLOPs,
as in the reference sheet), forward in eval mode at the given batch, reported per sample.
"""

from __future__ import annotations

import argparse
import time

import torch
from torch.utils.flop_counter import FlopCounterMode
from train_step import make_batch  # the same synthetic batch as benchmarks/train_step.py

from agpose.config import compose, options
from agpose.losses import LossSet
from agpose.models import AGPose


def timed(fn, repeats: int, device: torch.device) -> float:
    fn()  # warm-up
    if device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - t0) / repeats


def run(preset: str, b: int, n: int, repeats: int, device: torch.device) -> None:
    torch.manual_seed(0)
    model = AGPose.from_preset(preset).to(device)
    official = preset == "agpose_official"
    s = int(compose("train", [f"recipe={'official' if official else 'paper'}"]).data.image_size)  # 224 / 192
    batch = {k: v.to(device) for k, v in make_batch(b, n, s).items()}
    losses = LossSet.from_preset("official" if official else "div_ocd")

    model.eval()
    with FlopCounterMode(display=False) as counter:  # (not under no_grad: its module tracker needs autograd)
        model(batch)
    flops = counter.get_total_flops() / b

    def forward() -> None:
        with torch.no_grad():
            model(batch)

    def forward_backward() -> None:
        model.zero_grad(set_to_none=True)
        losses(model(batch), batch)["loss"].backward()

    t_fwd = timed(forward, repeats, device)
    model.train()
    t_fb = timed(forward_backward, repeats, device)
    print(
        f"{preset:8s} {device.type:4s} B={b:<3d} S={s} N={n}  forward {1e3 * t_fwd / b:8.1f} ms/sample  "
        f"forward+backward {1e3 * t_fb / b:8.1f} ms/sample  FLOPs {flops / 1e9:6.2f} G/sample (eval forward)"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="agpose", choices=options("model"), help="a file of conf/model/")
    p.add_argument("--batch", type=int, action="append", help="batch size(s); default 8")
    p.add_argument("--points", type=int, default=1024)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])
    print(f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads")
    for device in devices:
        for b in args.batch or [8]:
            run(args.preset, b, args.points, args.repeats, device)


if __name__ == "__main__":
    main()
