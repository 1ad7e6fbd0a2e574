"""The documented commands, run literally as a user types them.

Every multirun of the README and of ``sweeps/`` used to crash as typed (``hydra.sweep.dir`` could not be
resolved) while the tests passed, because each test added ``hydra.sweep.dir=...`` and ``data.root=...``.
Here a command runs as a subprocess in a fresh working directory and gets nothing added but
``trainer.fast_dev_run=true`` where it is not a smoke test already: no ``hydra.*``, path or data override
(a benchmark experiment's single run also gets a smaller batch, ``BENCHMARK_SMOKE_BATCH``: its full-size step
is the headline grid's, run as typed).
The working directory's ``data/`` holds the session's synthetic tree at the default places, as a user's
would after the first run: ``data/synthetic`` for ``data=synthetic``, and the same tree's NOCS-layout
folders directly under ``data/`` for ``data=camera25|real275|camera_real`` (the readers read it as NOCS), and a
synthetic HouseCat6D tree at ``data/housecat6d`` for ``data=housecat6d``.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
import yaml

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "sweeps").glob("*.md"))]
JOB_FOLDER_LIMIT = 5 * 2**20  # bytes: a fast_dev_run job folder (no checkpoints)


def documented_commands() -> list[str]:
    """Every ``python -m agpose...`` command of the README and sweeps/*.md (code blocks and inline code)."""
    commands = []
    for doc in DOCS:
        text = doc.read_text()
        blocks = re.findall(r"```bash\n(.*?)```", text, flags=re.S)
        lines = [line for block in blocks for line in block.replace("\\\n", " ").splitlines()]
        lines += re.findall(r"`(python -m agpose[^`]*)`", text)
        for line in lines:
            for part in line.split("#")[0].split("&&"):
                part = " ".join(part.split())
                if part.startswith("python -m agpose"):
                    commands.append(part)
    return sorted(set(commands))


def is_multirun(command: str) -> bool:
    return any(a in ("-m", "--multirun") for a in command.split()[3:])


COMMANDS = documented_commands()
#: the documented smoke tests of a grid: multiruns with fast_dev_run
GRID_SMOKE = [c for c in COMMANDS if is_multirun(c) and "trainer.fast_dev_run=true" in c]
#: single runs of agpose.train without placeholders; DDP on GPUs or several nodes is not for a 2-core CI (DDP
#: over 2 CPU processes is)
SINGLE_RUNS = [
    c
    for c in COMMANDS
    if c.split()[2] == "agpose.train"
    and not is_multirun(c)
    and "<" not in c
    and "trainer=ddp" not in c  # the CPU try-out: test_documented_ddp_try_out_trains_on_two_cpu_processes
    and "data.root=data/raw" not in c  # the raw-download pipeline, run as a block: tests/test_build_nocs.py
]
#: third-party console lines a user cannot act on, which a documented command must not print
NOISE = re.compile(r"Tip:|LeafSpec|'pin_memory' argument")
#: the README's DDP try-out on two CPU processes
DDP_TRY_OUT = "python -m agpose.train trainer=ddp trainer.accelerator=cpu trainer.devices=2 trainer.fast_dev_run=true"


@pytest.fixture
def workdir(tmp_path: Path, synthetic_root: Path, housecat6d_root: Path, bop_root: Path) -> Path:
    """A fresh working directory with the synthetic tree at data/synthetic and its NOCS folders in data/, a
    synthetic HouseCat6D tree at data/housecat6d and a synthetic BOP tree at data/bop."""
    cwd = tmp_path / "work"
    data = cwd / "data"
    data.mkdir(parents=True)
    for child in synthetic_root.iterdir():
        (data / child.name).symlink_to(child)
    (data / "synthetic").symlink_to(synthetic_root)
    (data / "housecat6d").symlink_to(housecat6d_root)
    (data / "bop").symlink_to(bop_root)
    return cwd


def run_documented(
    command: str,
    cwd: Path,
    *extra: str,
    timeout: int = 900,
    torch_home: Path | None = None,
    python_path: Path | None = None,
) -> subprocess.CompletedProcess:
    """Run ``command`` as typed (``python`` is this interpreter), with ``extra`` arguments appended;
    ``torch_home``: torch.hub's cache there instead of the session's (which holds the pretrained files);
    ``python_path``: a folder to import from (the callbacks of ``tests/ddp_probe.py``)."""
    argv = shlex.split(command)
    assert argv[0] == "python", command
    env = {k: v for k, v in os.environ.items() if not k.startswith(("HYDRA_", "WANDB_"))}
    if torch_home is not None:
        env["TORCH_HOME"] = str(torch_home)
    if python_path is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(python_path), os.environ.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, *argv[1:], *extra], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


def folder_size(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file() and not p.is_symlink())


def sweep_grid_size(command: str, sweep: Path) -> int:
    """The number of jobs the command asks for: the product of its sweeps (and the experiment file's)."""
    params = yaml.safe_load((sweep / "multirun.yaml").read_text())["hydra"]["sweeper"]["params"] or {}
    sizes = {key: len(str(value).split(",")) for key, value in params.items()}
    for arg in shlex.split(command):
        key, _, value = arg.partition("=")
        if "," in value and not value.startswith("["):
            sizes[key] = len(value.split(","))
    n = 1
    for size in sizes.values():
        n *= size
    return n


def test_the_docs_have_the_commands() -> None:
    """The headline command and a smoke test of a whole grid at the CPU budget are documented (and so run below;
    every job of every grid runs in-process: tests/test_train.py::test_fast_dev_run_every_experiment_job)."""
    assert "python -m agpose.train experiment=ablate_kpt -m kpt=16,32 trainer.fast_dev_run=true" in GRID_SMOKE
    assert any("-m recipe=demo trainer.fast_dev_run=true" in c for c in GRID_SMOKE), GRID_SMOKE
    assert "python -m agpose.train" in SINGLE_RUNS and len(SINGLE_RUNS) >= 5


@pytest.mark.slow
@pytest.mark.parametrize("command", GRID_SMOKE)
def test_documented_grid_runs_as_typed(command: str, workdir: Path) -> None:
    """The multirun exits 0, leaves one small folder per job with its metrics.json, and makes its table, on a
    machine as a new user's: no network and nothing in torch.hub's cache (a smoke run needs no download)."""
    proc = run_documented(command, workdir, torch_home=workdir / "empty_torch_home")
    assert proc.returncode == 0, proc.stderr[-3000:]
    task = re.search(r"\bexperiment=(\w+)", command).group(1)
    sweeps = list((workdir / "logs" / task / "multiruns").iterdir())
    assert len(sweeps) == 1, sweeps
    sweep = sweeps[0]
    jobs = sorted(p for p in sweep.iterdir() if p.is_dir() and p.name.isdigit())
    assert len(jobs) == sweep_grid_size(command, sweep)
    for job in jobs:
        record = json.loads((job / "metrics.json").read_text())
        assert record["status"] == "completed" and "mean/5deg2cm" in record["metrics"], record
        assert record["training"]["smoke"] and not record["training"]["as_recipe"], record["training"]
        assert not list(job.rglob("*.ckpt")), "a smoke run wrote checkpoints"
        assert folder_size(job) < JOB_FOLDER_LIMIT, f"{job}: {folder_size(job)} bytes"
        # the job log holds what the console showed: the metric tables and the epoch summary
        log = (job / "train.log").read_text()
        assert "test (epoch" in log and "│ mean" in log and "mean train/loss" in log
    table = run_documented(f"python -m agpose.tables {sweep}", workdir)
    assert table.returncode == 0, table.stderr
    number = int(yaml.safe_load((jobs[0] / ".hydra" / "config.yaml").read_text())["experiment_table"][5:])
    assert f"Table {number}" in table.stdout and table.stdout.count("synthetic") >= 1
    assert f"**smoke run: {len(jobs)} of {len(jobs)} jobs ran trainer.fast_dev_run" in table.stdout
    assert "smoke run (trainer.fast_dev_run): 1 step" in table.stdout


#: the batch of a benchmark experiment's smoke step (``experiment=camera25|real275|housecat6d``, batch 24 or 36
#: at 192 or 224 px as typed: 50-100 s of a CI core for one step). The paper recipe's full-size step runs as typed
#: in the headline grid (``ablate_kpt -m kpt=16,32``); 4 keeps the CAMERA:REAL split of a mixed batch (3 + 1).
BENCHMARK_SMOKE_BATCH = 4


@pytest.mark.slow
@pytest.mark.parametrize("command", SINGLE_RUNS)
def test_documented_single_run_executes(command: str, workdir: Path) -> None:
    """Each short README command runs (as a fast_dev_run) and writes a completed metrics.json; a GPU
    command on a machine without one stops at start with one error line. A benchmark experiment
    (``experiment=...``) that is not a smoke run already runs its smoke step at ``BENCHMARK_SMOKE_BATCH``."""
    smoke = "debug=default" in command or "fast_dev_run" in command
    extra = [] if smoke else ["trainer.fast_dev_run=true"]
    if not smoke and "experiment=" in command:
        extra.append(f"data.batch_size={BENCHMARK_SMOKE_BATCH}")
    proc = run_documented(command, workdir, *extra)
    if "trainer=gpu" in command and not torch.cuda.is_available():
        assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [
            line for line in proc.stderr.strip().splitlines() if line.startswith("error: trainer.accelerator=gpu")
        ], proc.stderr[-2000:]
        return
    assert proc.returncode == 0, proc.stderr[-3000:]
    console = proc.stdout + proc.stderr
    assert not NOISE.findall(console), console[-2000:]
    records = list((workdir / "logs").rglob("metrics.json"))
    assert len(records) == 1 and json.loads(records[0].read_text())["status"] == "completed"
    assert not list((workdir / "logs").rglob("*.ckpt"))


@pytest.mark.slow
def test_documented_ddp_try_out_trains_on_two_cpu_processes(workdir: Path, ddp_lock: None) -> None:
    """The README's DDP try-out as typed, with a probe callback (``tests/ddp_probe.py``) and the point
    augmentation that ``recipe=demo`` switches off: it trains on 2 CPU processes (gloo, plain BatchNorm); after
    its optimiser step both ranks hold the same weights, which moved from the initial ones; each rank drew its
    own point augmentation. Rank 0 alone writes the run folder and says so: one job log, no sync_dist warning
    (the epoch-level values are reduced across the processes), "metrics written" once."""
    assert DDP_TRY_OUT in COMMANDS
    probe = workdir / "probe"
    proc = run_documented(
        DDP_TRY_OUT,
        workdir,
        "augment.points=true",
        "+callbacks.probe._target_=ddp_probe.RankProbe",
        f"+callbacks.probe.out={probe}",
        python_path=REPO / "tests",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    console = proc.stdout + proc.stderr
    assert not NOISE.findall(console), console[-2000:]
    (run,) = (workdir / "logs" / "train" / "runs").iterdir()
    log = (run / "train.log").read_text()
    assert "trainer.sync_batchnorm=false" in log
    assert all(
        part in log for part in ("val (epoch 0, 1 frame on process 0 in", "epoch 1/1: step 1", "test (epoch")
    )  # every stage ran
    assert sorted(p.name for p in run.glob("*.log")) == ["train.log"]  # rank 1 did not fail: no log of its own
    for text in (log, proc.stdout, proc.stderr):
        assert "sync_dist" not in text
    assert proc.stdout.count("metrics written to") == 1
    assert json.loads((run / "metrics.json").read_text())["status"] == "completed"
    assert not list((workdir / "logs").rglob("*.ckpt"))
    ranks = [torch.load(probe / f"rank{r}.pt", weights_only=False) for r in (0, 1)]
    assert [(r["world_size"], r["step"]) for r in ranks] == [(2, 1), (2, 1)]
    a, b = ranks[0]["final"], ranks[1]["final"]
    assert a.keys() == b.keys() == ranks[0]["initial"].keys()
    for key in a:  # DDP averaged the gradients: every parameter is the same on both ranks
        assert torch.equal(a[key], b[key]), key
    for key in a:  # and both started from the same weights (seed=1)
        assert torch.equal(ranks[0]["initial"][key], ranks[1]["initial"][key]), key
    moved = sum(not torch.equal(ranks[0]["initial"][k], a[k]) for k in a)
    assert moved > 0.9 * len(a), f"only {moved} of {len(a)} parameters changed in training"
    assert len(ranks[0]["rotations"]) == len(ranks[1]["rotations"]) == 1
    for r0, r1 in zip(ranks[0]["rotations"], ranks[1]["rotations"]):
        assert r0.shape == (4, 3, 3) and not torch.allclose(r0, r1)  # each rank drew its own augmentation


def wandb_run_files(run: Path) -> list[Path]:
    return sorted(run.glob("wandb/offline-run-*/*.wandb"))


def wandb_records(path: Path) -> list[Any]:
    """The protobuf Records of an offline run's ``.wandb`` file (wandb reads it back only through its server):
    a 7-byte header, then LevelDB log blocks of 32 KiB, each record a 7-byte header (CRC, length, type: full,
    first, middle, last) and its bytes."""
    from wandb.proto import wandb_internal_pb2

    data, pos, chunks, records = path.read_bytes(), 7, b"", []
    while pos + 7 <= len(data):
        if 32768 - pos % 32768 < 7:  # the block's padding
            pos += 32768 - pos % 32768
            continue
        _, length, kind = struct.unpack("<IHB", data[pos : pos + 7])
        if kind == 0:
            break
        chunk, pos = data[pos + 7 : pos + 7 + length], pos + 7 + length
        chunks = chunk if kind in (1, 2) else chunks + chunk
        if kind in (1, 4):
            records.append(wandb_internal_pb2.Record.FromString(chunks))
    return records


def wandb_run_record(path: Path) -> Any:
    """The run record (id, name, group) of an offline run's ``.wandb`` file."""
    (run,) = [r.run for r in wandb_records(path) if r.WhichOneof("record_type") == "run"]
    return run


def wandb_history(path: Path, prefix: str) -> list[dict[str, Any]]:
    """The logged rows of an offline run that have keys under ``prefix``, as ``{key: value}``."""
    rows = [
        {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in r.history.item}
        for r in wandb_records(path)
        if r.WhichOneof("record_type") == "history"
    ]
    return [row for row in rows if any(k.startswith(prefix) for k in row)]


@pytest.mark.slow
def test_resume_a_run_folder_and_evaluate_it(workdir: Path) -> None:
    """`resume=RUN_DIR` goes on in the run's folder with its saved overrides; the resolved config reaches
    the loggers (wandb's offline run and the CSV logger's hparams.yaml); eval reads the checkpoint."""
    short = [
        "trainer.max_epochs=1",
        "data.num_mini_batch_per_epoch=2",
        "data.image_size=32",
        "data.batch_size=2",
        "data.val_max_frames=2",
        "data.num_workers=0",
        "logger=many",
        "kpt=12",
    ]
    first = run_documented("python -m agpose.train", workdir, *short)
    assert first.returncode == 0, first.stderr[-3000:]
    (run,) = (workdir / "logs" / "train" / "runs").iterdir()
    assert (run / "checkpoints" / "last.ckpt").is_file()
    # the config is in the loggers: the CSV logger's hparams.yaml, and the wandb run (a protobuf stream;
    # `data.on_bad_frame` is a key of the config and of nothing else that the run logs)
    (hparams,) = run.glob("csv/version_0/hparams.yaml")
    assert yaml.safe_load(hparams.read_text())["kpt"] == 12
    (started,) = wandb_run_files(run)
    assert b"on_bad_frame" in started.read_bytes()
    # the wandb run is named by the overrides, and its id kept in the run folder for a resume
    kept = json.loads((run / "wandb_run.json").read_text())
    assert wandb_run_record(started).run_id == kept["id"] and wandb_run_record(started).display_name == ",".join(short)
    # the drawings of the one validation: one list per kind, captioned with the frames' paths
    (boxes,) = wandb_history(started, "val/boxes/")
    drawn = sorted(p.name for p in (run / "viz" / "epoch_000").glob("*_boxes.jpg"))
    assert boxes["val/boxes/count"] == 2 == len(drawn) and len(wandb_history(started, "val/keypoints/")) == 1
    assert sorted(c.replace("/", "_") + "_boxes.jpg" for c in boxes["val/boxes/captions"]) == drawn
    assert "Images sizes do not match" not in first.stdout + first.stderr  # strips padded to one size

    resumed = run_documented(
        f"python -m agpose.train resume={run.relative_to(workdir)}", workdir, "trainer.max_epochs=2"
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert list((workdir / "logs" / "train" / "runs").iterdir()) == [run], "resume started a new run folder"
    # the same wandb run goes on (a second offline folder of it; `wandb sync` uploads them in order)
    assert [wandb_run_record(f).run_id for f in wandb_run_files(run)] == [kept["id"]] * 2
    last = torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert last["global_step"] == 4  # 2 epochs of 2 steps: it went on, not restarted
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["best.ckpt", "last.ckpt"]
    saved = yaml.safe_load((run / ".hydra" / "overrides.yaml").read_text())
    assert "kpt=12" in saved and "trainer.max_epochs=2" in saved  # its own overrides, and the new one
    log = (run / "train.log").read_text()
    assert log.count("test (epoch") == 2 and "Restored all states" in log
    assert json.loads((run / "metrics.json").read_text())["status"] == "completed"

    # eval with no checkpoint named: the newest run's last weights, said on the console and kept in metrics.json
    evaluated = run_documented("python -m agpose.eval", workdir)
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    (eval_run,) = (workdir / "logs" / "eval" / "runs").iterdir()
    assert (eval_run / "eval.log").is_file() and list((eval_run / "results" / "test").glob("results_*.pkl"))
    last_ckpt = (run / "checkpoints" / "last.ckpt").resolve()
    said = f"scoring {last_ckpt} on synthetic REAL275: the last weights of training (step 4, the end of epoch 1)"
    assert said in evaluated.stdout + evaluated.stderr and said in (eval_run / "eval.log").read_text()
    weights = json.loads((eval_run / "metrics.json").read_text())["weights"]
    assert (weights["checkpoint"], weights["selection"], weights["step"]) == (str(last_ckpt), "last", 4)
    # best.ckpt was chosen on the synthetic CAMERA25 frames: scoring it on them is refused with one line
    refused = run_documented(
        f"python -m agpose.eval ckpt_path={run}/checkpoints/best.ckpt data.test_split=CAMERA25", workdir
    )
    assert refused.returncode == 2 and "Traceback" not in refused.stderr, refused.stderr[-3000:]
    (line,) = [ln for ln in refused.stderr.splitlines() if ln.startswith("error:")]
    assert "chosen by their val/mean/5deg2cm on CAMERA25" in line and "allow_test_selected=true" in line


@pytest.mark.slow
def test_multirun_wandb_runs_are_named_and_grouped(workdir: Path) -> None:
    """Each job of a multirun is a wandb run of its own, named by its swept overrides (not by the others, nor
    the paths) and grouped by the sweep."""
    small = ["data.batch_size=2", "data.num_workers=0", "data.image_size=32", "callbacks=none", "train=false"]
    command = "python -m agpose.train -m kpt=12,16 model/gafa=local"
    proc = run_documented(command, workdir, *small, "trainer.limit_test_batches=1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    (sweep,) = (workdir / "logs" / "train" / "multiruns").iterdir()
    runs = [wandb_run_record(f) for job in ("0", "1") for f in wandb_run_files(sweep / job)]
    assert [r.display_name for r in runs] == ["kpt=12", "kpt=16"]
    assert [r.run_group for r in runs] == [f"train/{sweep.name}"] * 2 and runs[0].run_id != runs[1].run_id


def test_resume_refuses_a_folder_without_its_run(tmp_path: Path) -> None:
    (tmp_path / "run" / ".hydra").mkdir(parents=True)
    (tmp_path / "run" / ".hydra" / "overrides.yaml").write_text("- kpt=12\n")
    for target, expected in (
        (tmp_path / "nothing", "not a run folder of agpose.train"),
        (tmp_path / "run", "has no checkpoints/last.ckpt"),
    ):
        proc = run_documented(f"python -m agpose.train resume={target}", tmp_path)
        assert proc.returncode == 2 and proc.stderr.startswith(f"error: resume={target}: ") and expected in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1
