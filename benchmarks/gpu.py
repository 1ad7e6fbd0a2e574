"""The whole GPU story in one command: step times, memory, point operations, data loading, inference, a short run.

    python benchmarks/gpu.py --out benchmarks/results/<date>_<gpu>    # on a GPU: at most about 8 minutes
    python benchmarks/gpu.py --dry-run --out /tmp/gpu_dry             # CPU, tiny sizes, a few minutes

It prints one row per measurement and writes ``report.json`` and ``report.md`` to ``--out``. Parts, each with
its own time limit; a part that fails or runs out of time is reported as such and the others go on:

* ``machine``: GPU name and memory, driver and CUDA, torch, CPU count.
* ``train_official``: a training step of the released network (``experiment=official_resnet`` and
  ``official_dino``: batch 40, 224 px, 1,024 points) through Lightning's loop exactly as ``agpose.train`` runs
  it (the LightningModule, its loss and optimiser), on one fixed batch, in float32, TF32, ``bf16-mixed`` and
  ``bf16-mixed`` with ``model.compile=true``: median step time after warm-up (synchronised), samples/s, peak
  memory, and the projected time of the released 120,000-step recipe beside the ~35 h that the released code
  (with its CUDA kernels) is quoted at on an RTX 4090 (issue 26; not measured here).
* ``train_paper``: the paper preset (``recipe=paper``: batch 24, 192 px) the same way (float32, TF32, bf16).
* ``point_ops``: FPS, ball query, kNN and three-NN as the released network calls them in one training step
  (the calls are timed in place, synchronised): calls per step, time per call, share of the float32 step.
* ``data_loader``: training samples/s of the data module (released crop and batch, the config's workers capped
  at the CPU count) on a synthetic tree, against what the measured step consumes.
* ``inference``: frames/s of ``agpose.predict.Predictor`` (the released network) on a synthetic frame.
* ``run_200_steps``: ``python -m agpose.train experiment=official_resnet trainer=gpu`` for 200 steps on the
  synthetic data, with its loss curve: training on CUDA runs end to end and the loss falls.

``--dry-run`` runs the same functions on the CPU at tiny sizes (batch 2, 32 px, 512 points, one step, no warm-up, a
4-step run, compile with the ``eager`` backend: dynamo traces, nothing is generated), where the CUDA-only calls have stand-ins: ``synchronize`` is a no-op, the
timer is ``perf_counter``, the peak memory is the process's peak RSS. A test runs it in CI.

Pretrained weights are not needed: the image backbones start from random weights (speed does not depend on
them). The parts run in a child process that writes each result as it finishes; a part that kills its process
(a CUDA fault) is reported failed and a new child runs the rest.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

PARTS = ("machine", "train_official", "train_paper", "point_ops", "data_loader", "inference", "run_200_steps")
#: Seconds each part may take on a GPU (they add up to 8 minutes, to fit a device lent for a few minutes) and in
#: the dry run. The dry run's limits only stop a hang: they leave a slow or busy CPU several times what the parts
#: take on an idle 2-core machine (the CPU's speed is not what the dry run checks: a 90 s limit on train_official
#: once failed its test on a loaded 2-core machine).
LIMITS = {
    "machine": (20, 60),
    "train_official": (190, 600),
    "train_paper": (50, 200),
    "point_ops": (30, 120),
    "data_loader": (40, 120),
    "inference": (20, 120),
    "run_200_steps": (130, 300),
}
RELEASED_4090_HOURS = 35.0
RECIPE_STEPS = 120_000
#: The released recipe's sizes, and the dry run's.
FULL = {"warmup": 3, "repeats": 10, "run_steps": 200, "loader_batches": 20, "infer_repeats": 10}
DRY = {"warmup": 0, "repeats": 1, "run_steps": 4, "loader_batches": 2, "infer_repeats": 1}
DRY_SHAPE = ["data.batch_size=2", "data.image_size=32", "data.num_points=512", "kpt=16"]
OFFLINE = ["pretrained_if_missing=random"]  # random image weights: no download, same speed
EXPERIMENTS = {
    "official_resnet": ["experiment=official_resnet", *OFFLINE],
    "official_dino": ["experiment=official_dino", *OFFLINE, "model.net.rgb_backbone.if_missing=random"],
    "paper": ["recipe=paper", *OFFLINE],
}


class PartTimeout(Exception):
    """A part ran past its time limit."""


# ------------------------------------------------------------------------------- device stand-ins
def device() -> Any:
    import torch

    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def synchronize(dev: Any) -> None:
    """Wait for the device's queued work (CUDA); nothing to wait for on the CPU."""
    import torch

    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def reset_peak_memory(dev: Any) -> None:
    import torch

    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)


def peak_memory_gib(dev: Any) -> float:
    """Peak GPU memory allocated since the last reset (CUDA); the process's peak RSS so far on the CPU."""
    import torch

    if dev.type == "cuda":
        return torch.cuda.max_memory_allocated(dev) / 2**30
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # kilobytes on Linux


def memory_label(dev: Any) -> str:
    return "peak GPU memory" if dev.type == "cuda" else "peak process RSS (CPU stand-in)"


def timed(fn: Callable[[], Any], dev: Any) -> float:
    """Seconds of ``fn()`` with the device synchronised before and after."""
    synchronize(dev)
    t0 = time.perf_counter()
    fn()
    synchronize(dev)
    return time.perf_counter() - t0


def median(xs: list[float]) -> float:
    s = sorted(xs)
    return s[len(s) // 2] if len(s) % 2 else 0.5 * (s[len(s) // 2 - 1] + s[len(s) // 2])


def is_oom(err: BaseException) -> bool:
    return "out of memory" in str(err).lower()


# ------------------------------------------------------------------------------------------ parts
def part_machine(ctx: dict[str, Any]) -> dict[str, Any]:
    import torch

    dev = device()
    row: dict[str, Any] = {"device": str(dev), "torch": torch.__version__, "cpus": os.cpu_count()}
    row["cpu"] = platform.processor() or platform.machine()
    if dev.type == "cuda":
        props = torch.cuda.get_device_properties(dev)
        row.update(gpu=props.name, gpu_memory_gib=round(props.total_memory / 2**30, 1), cuda=torch.version.cuda)
        try:
            smi = subprocess.run(
                ["nvidia-smi", "--query-gpu=driver_version", "--format=csv,noheader"],
                capture_output=True, text=True, timeout=10,
            )  # fmt: skip
            row["driver"] = smi.stdout.strip().splitlines()[0] if smi.returncode == 0 else "?"
        except (OSError, subprocess.TimeoutExpired, IndexError):
            row["driver"] = "?"
    else:
        row.update(gpu="none (dry run on the CPU)", gpu_memory_gib=0.0, cuda=torch.version.cuda or "none")
    return {"rows": [row]}


def compose_cfg(experiment: str, ctx: dict[str, Any], extra: Sequence[str] = ()) -> Any:
    from agpose.config import compose

    overrides = [*EXPERIMENTS[experiment], *(DRY_SHAPE if ctx["dry"] else []), *extra]
    return compose("train", [*overrides, f"paths.output_dir={ctx['work'] / 'out'}"])  # no Hydra run folder here


def fixed_batch(cfg: Any, dev: Any) -> dict[str, Any]:
    """One training batch of the config's shape (B, N, S): ``train_step.make_batch`` (object-sized clouds 0.7 m
    away) with the keys of the released loss's mixed batches (``pc_mask``, ``domain``), on ``dev``."""
    import torch
    from train_step import make_batch  # benchmarks/ is this script's folder, so it is on sys.path

    b, n, s = int(cfg.data.batch_size), int(cfg.data.num_points), int(cfg.data.image_size)
    batch = make_batch(b, n, s)
    batch["category"] = torch.arange(b) % int(cfg.data.num_categories)
    batch.update(pc_mask=torch.ones(b, n, dtype=torch.bool), domain=torch.arange(b) % 2)
    return {k: v.to(dev) for k, v in batch.items()}


#: The precision settings of a training step: (name, trainer.precision, float32 matmul precision, compile).
SETTINGS = {
    "float32": ("32-true", "highest", False),
    "tf32": ("32-true", "high", False),
    "bf16-mixed": ("bf16-mixed", "highest", False),
    "bf16-mixed+compile": ("bf16-mixed", "highest", True),
}


def train_steps(cfg: Any, setting: str, ctx: dict[str, Any], hooks: Callable[[], Any] | None = None) -> dict:
    """Median seconds of a training step of ``cfg``'s LightningModule under ``setting``, through Lightning's
    loop on one fixed batch; ``hooks`` (called after the warm-up steps) may wrap functions to time them."""
    import lightning as L
    import torch
    from hydra.utils import instantiate

    dev = ctx["device"]
    precision, matmul, compile_net = SETTINGS[setting]
    torch.set_float32_matmul_precision(matmul)
    torch.manual_seed(0)
    module = instantiate(cfg.model)  # the LightningModule as agpose.train builds it (agpose.build.build)
    if compile_net:
        module.compile_net, module.compile_backend = True, "inductor" if dev.type == "cuda" else "eager"
    batch = fixed_batch(cfg, dev)
    sizes = ctx["sizes"]
    times: list[float] = []
    state: dict[str, Any] = {}

    class Clock(L.Callback):
        def on_train_batch_start(self, trainer: Any, pl_module: Any, batch: Any, batch_idx: int) -> None:
            if batch_idx == sizes["warmup"]:
                reset_peak_memory(dev)
                state["undo"] = hooks() if hooks else None
            synchronize(dev)
            state["t0"] = time.perf_counter()

        def on_train_batch_end(self, trainer: Any, pl_module: Any, outputs: Any, batch: Any, batch_idx: int) -> None:
            synchronize(dev)
            if batch_idx >= sizes["warmup"]:
                times.append(time.perf_counter() - state["t0"])

    steps = sizes["warmup"] + sizes["repeats"]
    trainer = L.Trainer(
        accelerator="gpu" if dev.type == "cuda" else "cpu", devices=1, precision=precision, max_steps=steps,
        logger=False, enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
        num_sanity_val_steps=0, limit_val_batches=0, callbacks=[Clock()],
    )  # fmt: skip
    loader = [{k: v.cpu() for k, v in batch.items()}] * steps
    try:
        trainer.fit(module, train_dataloaders=torch.utils.data.DataLoader(loader, batch_size=None))
    finally:
        if state.get("undo"):
            state["undo"]()
    step = median(times)
    b = int(cfg.data.batch_size)
    return {"step_s": step, "samples_per_s": b / step, "memory_gib": peak_memory_gib(dev)}


def training_rows(experiments: list[str], settings: list[str], ctx: dict[str, Any]) -> dict[str, Any]:
    """One row per experiment and setting, the compiled settings last (their compilation is the slow part);
    each row is added to ``ctx["rows"]`` as it is measured, so that a part cut by its time limit keeps them."""
    dev, cfgs = ctx["device"], {exp: compose_cfg(exp, ctx) for exp in experiments}
    order = sorted(((e, s) for s in settings for e in experiments), key=lambda es: SETTINGS[es[1]][2])
    for exp, setting in order:
        cfg = cfgs[exp]
        shape = f"B={cfg.data.batch_size} S={cfg.data.image_size} N={cfg.data.num_points}"
        row: dict[str, Any] = {"experiment": exp, "setting": setting, "shape": shape}
        try:
            row.update(train_steps(cfg, setting, ctx))
            row["recipe_120k_h"] = row["step_s"] * RECIPE_STEPS / 3600
            row["status"] = "ok"
        except PartTimeout:
            raise
        except Exception as e:  # one setting failing does not stop the others
            row["status"] = "needs more memory than the GPU has" if is_oom(e) else f"failed: {type(e).__name__}: {e}"
            if dev.type == "cuda":
                import torch

                torch.cuda.empty_cache()
        ctx["rows"].append(row)
        ctx.setdefault("step_s", {})[(exp, setting)] = row.get("step_s")
    notes = [
        f"memory: {memory_label(dev)}",
        f"released code: ~{RELEASED_4090_HOURS:.0f} h for the recipe on an RTX 4090",
    ]
    return {"rows": ctx["rows"], "notes": notes}


def part_train_official(ctx: dict[str, Any]) -> dict[str, Any]:
    return training_rows(["official_resnet", "official_dino"], list(SETTINGS), ctx)


def part_train_paper(ctx: dict[str, Any]) -> dict[str, Any]:
    return training_rows(["paper"], ["float32", "tf32", "bf16-mixed"], ctx)


#: The point operations the network calls, by the module that calls them.
POINT_OPS = {
    "agpose.models.pointnet2": ("farthest_point_sample", "ball_query_multi", "three_nn"),
    "agpose.models.gafa": ("knn",),
    "agpose.models.detectors": ("farthest_point_sample",),
}


def part_point_ops(ctx: dict[str, Any]) -> dict[str, Any]:
    """Time every point-op call of the released network's float32 training step in place."""
    import importlib

    dev = ctx["device"]
    calls: dict[str, list[float]] = {}

    def wrap() -> Callable[[], None]:
        saved = []
        for mod_name, names in POINT_OPS.items():
            mod = importlib.import_module(mod_name)
            for name in names:
                fn = getattr(mod, name)
                saved.append((mod, name, fn))

                def timed_op(*a: Any, _fn: Callable = fn, _name: str = name, **k: Any) -> Any:
                    synchronize(dev)
                    t0 = time.perf_counter()
                    out = _fn(*a, **k)
                    synchronize(dev)
                    calls.setdefault(_name, []).append(time.perf_counter() - t0)
                    return out

                setattr(mod, name, timed_op)

        def undo() -> None:
            for mod, name, fn in saved:
                setattr(mod, name, fn)

        return undo

    cfg = compose_cfg("official_resnet", ctx)
    base = ctx.get("step_s", {}).get(("official_resnet", "float32")) or train_steps(cfg, "float32", ctx)["step_s"]
    train_steps(cfg, "float32", ctx, hooks=wrap)
    repeats = ctx["sizes"]["repeats"]
    rows = []
    for name, ts in sorted(calls.items()):
        per_step = sum(ts) / repeats
        rows.append({
            "op": name, "calls_per_step": len(ts) / repeats, "ms_per_call": 1e3 * median(ts),
            "ms_per_step": 1e3 * per_step, "share_of_step": per_step / base,
        })  # fmt: skip
    total = sum(r["ms_per_step"] for r in rows) / 1e3
    notes = [
        f"float32 step of official_resnet: {base:.3f} s; point ops {total:.3f} s of it ({100 * total / base:.1f}%)"
    ]
    return {"rows": rows, "notes": notes}


def synthetic_tree(ctx: dict[str, Any]) -> Path:
    """A synthetic NOCS tree for the data, inference and run parts (made once; a later child finds it)."""
    from agpose.data.synthetic import generate

    n_train, n_test = (2, 1) if ctx["dry"] else (16, 4)
    return generate(ctx["work"] / "data", n_train=n_train, n_test=n_test, seed=0, progress=False)


def part_data_loader(ctx: dict[str, Any]) -> dict[str, Any]:
    from hydra.utils import instantiate

    root = synthetic_tree(ctx)
    cfg = compose_cfg("official_resnet", ctx, [f"data.root={root}", "data.dataset=synthetic"])
    workers = min(int(cfg.data.num_workers), os.cpu_count() or 1)
    if ctx["dry"]:
        workers = 0
    data = instantiate(cfg.data, num_workers=workers, persistent_workers=False)
    data.setup("fit")
    loader = data.train_dataloader()
    it = iter(loader)
    next(it)  # workers started, first batch made
    n, t0 = 0, time.perf_counter()
    for _ in range(ctx["sizes"]["loader_batches"]):
        n += int(next(it)["pts"].shape[0])
    rate = n / (time.perf_counter() - t0)
    step = ctx.get("step_s", {}).get(("official_resnet", "bf16-mixed")) or ctx.get("step_s", {}).get(
        ("official_resnet", "float32")
    )
    need = int(cfg.data.batch_size) / step if step else None
    row = {"workers": workers, "samples_per_s": rate, "step_consumes_per_s": need}
    row["keeps_up"] = None if need is None else rate >= need
    return {"rows": [row]}


def part_inference(ctx: dict[str, Any]) -> dict[str, Any]:
    import numpy as np
    import torch
    from hydra.utils import instantiate

    from agpose.data.constants import REAL_INTRINSICS
    from agpose.data.reader import load_color, load_depth, load_mask, load_pickle
    from agpose.predict import Predictor

    dev = ctx["device"]
    root = synthetic_tree(ctx)
    cfg = compose_cfg("official_resnet", ctx)
    torch.set_float32_matmul_precision("highest")
    torch.manual_seed(0)
    net = instantiate(cfg.model.net)
    predictor = Predictor(net, int(cfg.data.image_size), int(cfg.data.num_points), device=dev)
    frame = root / "real" / "test" / "scene_1" / "0000"
    label = load_pickle(f"{frame}_label.pkl", "label")
    ids = np.asarray(label["instance_ids"]).reshape(-1)
    mask = load_mask(f"{frame}_mask.png")
    masks = np.stack([mask == i for i in ids])
    args = (load_color(f"{frame}_color.png"), load_depth(f"{frame}_depth.png"), REAL_INTRINSICS, masks)
    classes = np.asarray(label["class_ids"]).reshape(-1) - 1
    predictor(*args, classes)  # warm-up
    times = [timed(lambda: predictor(*args, classes), dev) for _ in range(ctx["sizes"]["infer_repeats"])]
    return {"rows": [{"instances_per_frame": len(ids), "frame_s": median(times), "frames_per_s": 1 / median(times)}]}


def part_run_200_steps(ctx: dict[str, Any]) -> dict[str, Any]:
    import csv

    root = synthetic_tree(ctx)
    steps = ctx["sizes"]["run_steps"]
    work = ctx["work"] / "run"
    args = [
        sys.executable, "-m", "agpose.train", "experiment=official_resnet",
        "trainer=gpu" if ctx["device"].type == "cuda" else "trainer=cpu", *OFFLINE,
        f"data.root={root}", "data.dataset=synthetic", f"trainer.max_steps={steps}", "trainer.log_every_n_steps=1",
        "logger=csv", "test=false", "data.val_max_frames=2", f"hydra.run.dir={work}", f"paths.log_dir={work}",
    ]  # fmt: skip
    if ctx["dry"]:
        args += [*DRY_SHAPE, "data.num_workers=0"]
    t0 = time.perf_counter()
    proc = subprocess.run(
        args, capture_output=True, text=True, cwd=ctx["work"], timeout=LIMITS["run_200_steps"][1 if ctx["dry"] else 0]
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"agpose.train exited {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}")
    files = sorted(work.rglob("metrics.csv"))
    curve = []
    for f in files:
        for rec in csv.DictReader(f.open()):
            if rec.get("train/loss"):
                curve.append((int(rec["step"]), float(rec["train/loss"])))
    k = max(1, len(curve) // 10)
    first, last = curve[:k], curve[-k:]
    mean = lambda xs: sum(v for _, v in xs) / len(xs)
    row = {
        "steps": len(curve), "wall_s": wall, "loss_first": mean(first), "loss_last": mean(last),
        "loss_falls": mean(last) < mean(first),
    }  # fmt: skip
    every = max(1, len(curve) // 20)
    return {"rows": [row], "curve": curve[::every] + ([curve[-1]] if len(curve) % every != 1 else [])}


# ------------------------------------------------------------------------------------- the child
def run_parts(parts: list[str], ctx: dict[str, Any], results: Path) -> None:
    """Run ``parts`` in order, appending each result to ``results`` (JSON lines) as it finishes."""

    def alarm(signum: int, frame: Any) -> None:
        raise PartTimeout()

    signal.signal(signal.SIGALRM, alarm)
    for name in parts:
        limit = LIMITS[name][1 if ctx["dry"] else 0]
        with results.open("a") as f:
            f.write(json.dumps({"part": name, "started": True}) + "\n")
        t0 = time.perf_counter()
        ctx["rows"] = []
        signal.alarm(limit)
        try:
            out = globals()[f"part_{name}"](ctx)
            bad = [r["status"] for r in out["rows"] if r.get("status", "ok") != "ok"]
            out["status"] = "ok" if not bad else f"{len(bad)} of {len(out['rows'])} rows failed"
        except PartTimeout:
            done = f" ({len(ctx['rows'])} rows done)" if ctx["rows"] else ""
            out = {"status": f"timed out after {limit} s{done}", "rows": ctx["rows"]}
        except Exception as e:
            out = {"status": "needs more memory than the GPU has" if is_oom(e) else f"failed: {type(e).__name__}: {e}"}
        finally:
            signal.alarm(0)
        out.update(part=name, seconds=round(time.perf_counter() - t0, 1))
        print(f"[{name}] {out['status']} ({out['seconds']} s)", file=sys.stderr, flush=True)
        with results.open("a") as f:
            f.write(json.dumps(out, default=str) + "\n")


def child_main(args: argparse.Namespace) -> int:

    ctx: dict[str, Any] = {"dry": args.dry_run, "device": device(), "work": Path(args.work)}
    ctx["sizes"] = DRY if args.dry_run else FULL
    results = Path(args.results)
    for line in results.read_text().splitlines() if results.exists() else []:  # steps measured by a child before
        rec = json.loads(line)
        for row in rec.get("rows", []):
            if row.get("step_s") and "setting" in row:
                ctx.setdefault("step_s", {})[(row["experiment"], row["setting"])] = row["step_s"]
    run_parts(args.parts.split(","), ctx, results)
    return 0


# ------------------------------------------------------------------------------------ the parent
def fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def markdown(report: dict[str, Any]) -> str:
    out = [f"# GPU benchmark ({'dry run on the CPU' if report['dry_run'] else 'GPU'}, {report['date']})", ""]
    out.append(f"`{report['command']}`, {report['wall_s']:.0f} s in all.")
    for part in report["parts"]:
        out += ["", f"## {part['part']}: {part['status']} ({part['seconds']} s)", ""]
        rows = part.get("rows") or []
        if rows:
            keys = list(dict.fromkeys(k for r in rows for k in r))
            out.append("| " + " | ".join(keys) + " |")
            out.append("|" + "---|" * len(keys))
            out += ["| " + " | ".join(fmt(r.get(k, "")) for k in keys) + " |" for r in rows]
        out += [f"- {n}" for n in part.get("notes", [])]
        if part.get("curve"):
            out.append("- loss curve (step, train/loss): " + ", ".join(f"({s}, {v:.3g})" for s, v in part["curve"]))
    return "\n".join(out) + "\n"


def parent_main(args: argparse.Namespace) -> int:
    out_dir = Path(args.out) if args.out else None
    if out_dir is not None and out_dir.exists() and any(out_dir.iterdir()):
        print(
            f"error: --out {out_dir} is not empty: choose a new folder (a report is never written over)",
            file=sys.stderr,
        )
        return 2
    if not args.dry_run and not cuda_visible():
        print(
            "error: no CUDA GPU visible: run it on a GPU machine, or pass --dry-run for the CPU check", file=sys.stderr
        )
        return 2
    parts = args.parts.split(",") if args.parts else list(PARTS)
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        print(f"error: unknown part(s) {unknown}; the parts are {', '.join(PARTS)}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="agpose_gpu_") as tmp:
        results = Path(tmp) / "results.jsonl"
        remaining = list(parts)
        while remaining:
            limit = sum(LIMITS[p][1 if args.dry_run else 0] for p in remaining) + 60
            cmd = [sys.executable, __file__, "--child", "--work", tmp, "--results", str(results)]
            cmd += ["--parts", ",".join(remaining)] + (["--dry-run"] if args.dry_run else [])
            try:
                proc = subprocess.run(cmd, timeout=limit, stderr=subprocess.PIPE, text=True)
                err = proc.stderr
            except subprocess.TimeoutExpired as e:
                err = (e.stderr or b"").decode() if isinstance(e.stderr, bytes) else (e.stderr or "")
            sys.stderr.write(err)
            records = [json.loads(line) for line in results.read_text().splitlines()] if results.exists() else []
            done = {r["part"] for r in records if "status" in r}
            started = [r["part"] for r in records if r.get("started") and r["part"] not in done]
            if started:  # the child died inside this part
                last = (err.strip().splitlines() or ["no message"])[-1]
                with results.open("a") as f:
                    f.write(
                        json.dumps({"part": started[0], "status": f"failed: the process died ({last})", "seconds": 0})
                        + "\n"
                    )
                done.add(started[0])
            remaining = [p for p in remaining if p not in done]
            if remaining and not started:
                break  # the child ended without starting them: do not loop
        records = [json.loads(line) for line in results.read_text().splitlines()] if results.exists() else []
    by_part = {r["part"]: r for r in records if "status" in r}
    report = {
        "date": time.strftime("%Y-%m-%d"), "dry_run": args.dry_run, "command": " ".join(["python", *sys.argv]),
        "wall_s": time.perf_counter() - t0,
        "parts": [by_part.get(p, {"part": p, "status": "not run", "seconds": 0}) for p in parts],
    }  # fmt: skip
    text = markdown(report)
    print(text)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "report.json").write_text(json.dumps(report, indent=2, default=str))
        (out_dir / "report.md").write_text(text)
        print(f"report written to {out_dir}/report.md and report.json")
    return 0 if all(p["status"] == "ok" for p in report["parts"]) else 1


def cuda_visible() -> bool:
    try:
        import torch

        return torch.cuda.is_available()
    except ImportError:
        return False


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", help="folder for report.json and report.md (new or empty)")
    p.add_argument("--dry-run", action="store_true", help="the same code on the CPU at tiny sizes (a few minutes)")
    p.add_argument("--parts", help=f"comma-separated subset of {','.join(PARTS)}")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--work", help=argparse.SUPPRESS)
    p.add_argument("--results", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    return child_main(args) if args.child else parent_main(args)


if __name__ == "__main__":
    sys.exit(main())
