"""The README's main job as a new user runs it, timed by phase: ``python -m agpose.train`` in a fresh folder.

    python benchmarks/main_job.py                    # a temp working folder, removed at the end
    python benchmarks/main_job.py --keep DIR         # in DIR (must not exist), kept: its logs/ and data/
    python benchmarks/main_job.py --no-eval          # the training command alone

Runs the command exactly as the README's Quick start types it (no override; the environment's ``HYDRA_*`` and
``WANDB_*`` variables removed), in an empty working folder, so the synthetic tree is generated as on a first run.
Then, unless ``--no-eval``, ``python -m agpose.eval test_rotation=regressed`` in the same folder: the same weights
read out with the pose regressor (the paper's readout). Prints the machine, the load of other processes, the
wall time of each command, and from the job log: the set-up before the first epoch (imports, data generation,
model build), each epoch's training and validation, the test, and both tables' mean 10°5cm. Run it on an idle
machine: the README quotes its total (issue 39).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

STAMP = re.compile(r"^\[(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3})\]")
EPOCH = re.compile(r"epoch (\d+)/\d+: step (\d+), .* (\d+) s$")
EVAL = re.compile(r"(val|test) \(epoch (\d+), (\d+) frames? in (\d+) s\)")


def stamped(log: Path) -> list[tuple[float, str]]:
    """The job log's lines that carry a timestamp, as (seconds since the epoch, message)."""
    out = []
    for line in log.read_text().splitlines():
        m = STAMP.match(line)
        if m:
            t = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
            out.append((t, line.split(" - ", 1)[-1]))
    return out


def run(command: str, cwd: Path, task: str) -> tuple[float, float, Path]:
    """Run a documented command as typed; returns its start time, its wall seconds and its run folder
    (``logs/<task>/runs/<time>``). A failed command stops the benchmark with its error output."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("HYDRA_", "WANDB_"))}
    start = time.time()
    proc = subprocess.run([sys.executable, *command.split()[1:]], cwd=cwd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"{command} failed:\n{proc.stderr[-3000:]}")
    (folder,) = (cwd / "logs" / task / "runs").iterdir()
    return start, time.time() - start, folder


def phases(log: Path, start: float) -> list[tuple[str, float]]:
    """(phase, seconds) from a training job log: the set-up before the first epoch, per epoch its training and
    validation (the epoch line's time includes the validation that ends it), the test."""
    rows: list[tuple[str, float]] = []
    val: dict[int, float] = {}
    for t, msg in stamped(log):
        if m := EVAL.search(msg):
            if m.group(1) == "val":
                val[int(m.group(2))] = float(m.group(4))
            else:
                rows.append((f"test ({m.group(3)} frames)", float(m.group(4))))
        elif m := EPOCH.search(msg):
            epoch, seconds = int(m.group(1)), float(m.group(3))
            if not rows:
                rows.append(("set-up: imports, data generation, model", t - seconds - start))
            v = val.get(epoch - 1, 0.0)
            rows += [
                (f"epoch {epoch}: training (to step {m.group(2)})", seconds - v),
                (f"epoch {epoch}: validation", v),
            ]
    return rows


def mean_10deg5cm(folder: Path) -> float | None:
    record = json.loads((folder / "metrics.json").read_text())
    value = (record.get("metrics") or {}).get("mean/10deg5cm")
    return None if value is None else 100 * value


def load() -> str:
    try:
        return "load average (1, 5, 15 min): " + ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "load average: unknown"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--keep", type=Path, default=None, help="run in this new folder and keep it")
    p.add_argument("--no-eval", action="store_true", help="time the training command alone")
    a = p.parse_args(argv)
    import torch

    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"torch {torch.__version__} ({torch.get_num_threads()} threads); {load()}")  # fmt: skip
    if a.keep is not None and a.keep.exists():
        p.error(f"--keep {a.keep}: the folder exists; give a new one (the job must start without data/)")
    work = a.keep or Path(tempfile.mkdtemp(prefix="agpose_main_job_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        start, wall, folder = run("python -m agpose.train", work, "train")
        print(f"\npython -m agpose.train: {wall / 60:.1f} min ({wall:.0f} s) in {work}")
        for name, seconds in phases(folder / "train.log", start):
            print(f"  {name:45s} {seconds:6.0f} s")
        print(f"  mean 10°5cm (the recipe's readout, keypoint fit): {mean_10deg5cm(folder):.1f}")
        if not a.no_eval:
            _, wall_eval, evaluated = run("python -m agpose.eval test_rotation=regressed", work, "eval")
            print(f"\npython -m agpose.eval test_rotation=regressed: {wall_eval:.0f} s")
            print(f"  mean 10°5cm (regressed rotation, the same weights): {mean_10deg5cm(evaluated):.1f}")
        print(f"\nafter the run: {load()}")
    finally:
        if a.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
