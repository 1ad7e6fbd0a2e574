"""Faults: a training process killed mid-epoch resumes from last.ckpt with no lost or repeated optimiser
step, and one failed job of a multirun is reported as failed while the others finish."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from agpose import tables
from test_train import CKPT, FAST, run_train

REPO = Path(__file__).resolve().parents[1]
STEPS_PER_EPOCH = 4
# one worker process, so the resumed loader's place in the epoch is restored through a worker too; no
# weights-only best.ckpt (only last.ckpt is compared; it would cost disk)
RESUME = [
    *FAST,
    *CKPT,
    "~callbacks.best_checkpoint",
    "data.num_workers=1",
    f"data.num_mini_batch_per_epoch={STEPS_PER_EPOCH}",
    "trainer.max_epochs=2",
    "kpt=16",
    "logger=csv",
    "trainer.deterministic=true",
    "test=false",
    "data.val_max_frames=1",
    "callbacks.last_checkpoint.every_n_train_steps=1",
]


def cli(args: list[str], cwd: Path) -> subprocess.Popen:
    """Start ``python -m ARGS``; its output goes to ``cwd/cli.log`` (a pipe nobody reads could fill and stall it)."""
    env = {**os.environ, "HYDRA_FULL_ERROR": "0", "PYTHONPATH": str(REPO / "src")}
    with open(cwd / "cli.log", "w") as log:
        return subprocess.Popen([sys.executable, "-m", *args], cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT)


def saved_step(path: Path) -> int | None:
    """The ``global_step`` of a checkpoint (lazily mapped: the weights are not read), None if absent."""
    try:
        return int(torch.load(path, map_location="cpu", weights_only=False, mmap=True)["global_step"])
    except (FileNotFoundError, RuntimeError, EOFError):
        return None


@pytest.mark.slow
def test_killed_mid_epoch_resumes_without_lost_or_repeated_steps(tmp_path: Path, synthetic_root: Path) -> None:
    total = 2 * STEPS_PER_EPOCH
    run_train(tmp_path / "full", synthetic_root, RESUME)  # the uninterrupted run
    full = torch.load(tmp_path / "full" / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert full["global_step"] == total
    shutil.rmtree(tmp_path / "full" / "run" / "checkpoints")  # in memory now; the disk holds at most two

    killed = tmp_path / "killed"
    last = killed / "checkpoints" / "last.ckpt"
    proc = cli(["agpose.train", f"data.root={synthetic_root}", *RESUME, f"hydra.run.dir={killed}"], cwd=tmp_path)
    target = STEPS_PER_EPOCH + 2  # two steps into the second epoch
    deadline = time.monotonic() + 600
    try:
        while (step := saved_step(last)) is None or step < target:
            assert proc.poll() is None, (
                f"training ended before it could be killed:\n{(tmp_path / 'cli.log').read_text()}"
            )
            assert time.monotonic() < deadline, "no mid-epoch checkpoint within 10 minutes"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    killed_at = saved_step(last)
    assert killed_at is not None and killed_at % STEPS_PER_EPOCH != 0 and killed_at < total  # mid-epoch

    run_train(tmp_path / "resumed", synthetic_root, [*RESUME, f"ckpt_path={last}"])
    resumed = torch.load(tmp_path / "resumed" / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert resumed["global_step"] == total  # no step lost ...
    # ... and none repeated or changed: every weight and Adam moment equals the uninterrupted run's
    for key, value in full["state_dict"].items():
        assert torch.equal(value, resumed["state_dict"][key]), key
    for a, b in zip(full["optimizer_states"][0]["state"].values(), resumed["optimizer_states"][0]["state"].values()):
        assert torch.equal(a["exp_avg"], b["exp_avg"]) and torch.equal(a["step"], b["step"])
    assert resumed["lr_schedulers"][0]["last_epoch"] == full["lr_schedulers"][0]["last_epoch"] == total
    assert resumed["loops"]["fit_loop"]["state_dict"]["combined_loader"] == [
        {"epoch": 1, "batches_done": STEPS_PER_EPOCH, "epoch_length": STEPS_PER_EPOCH}
    ]


@pytest.mark.slow
def test_failed_multirun_job_is_reported_and_the_others_finish(tmp_path: Path, synthetic_root: Path) -> None:
    """``python -m agpose.train -m kpt=0,16 ...`` as typed: job 0 fails on bad input inside the job (the command
    line's pre-check checks keys, not values), job 1 still runs; the sweep prints its folder at start and end,
    ends with one error line per failed job, naming its folder, and exits with status 2."""
    proc = cli(
        [
            "agpose.train",
            "-m",
            "kpt=0,16",
            f"data.root={synthetic_root}",
            *FAST,
            "trainer.fast_dev_run=true",
            "logger=csv",
        ],
        cwd=tmp_path,
    )
    proc.wait(timeout=900)
    out = (tmp_path / "cli.log").read_text()
    lines = out.splitlines()
    printed = [line.removeprefix("sweep folder: ").split(" (")[0] for line in lines if line.startswith("sweep folder:")]
    assert len(printed) == 2 and printed[0] == printed[1], out  # at start and at end
    sweep = Path(printed[0])
    assert sweep.parent.resolve() == (tmp_path / "logs" / "train" / "multiruns").resolve(), out
    assert proc.returncode == 2, out
    error = f"error: job 0 ({sweep / '0'}): kpt=0: must be >= 1 (e.g. kpt=96)"
    assert [line for line in lines if line.startswith("error:")] == [error] and lines[-1] == error, out
    assert "Traceback" not in out, out
    status = {n: json.loads((sweep / str(n) / "metrics.json").read_text()) for n in range(2)}
    assert status[1]["status"] == "completed", out  # the job after the failed one ran
    assert status[0]["status"] == "failed" and status[0]["error"] == "kpt=0: must be >= 1 (e.g. kpt=96)"
    assert "job failed: kpt=0: must be >= 1" in (sweep / "0" / "train.log").read_text()
    table = tables.build_table(tables.collect_runs(sweep))
    rows = {r.key: r for r in table.rows}
    assert rows["16"].status == "smoke"  # completed, as a fast_dev_run
    assert rows["0"].status == "failed" and "failed: kpt=0: must be >= 1" in rows["0"].note
    assert "failed: kpt=0" in table.to_markdown()


def test_sweep_exit_status_tells_bad_input_from_a_bug(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A job that failed on bad input is recorded as such in its metrics.json; the sweep exits with status 2 when
    all its failed jobs failed on bad input, and 1 when one failed on anything else (a bug, a killed job)."""
    from omegaconf import OmegaConf

    from agpose.errors import InputError
    from agpose.runner import run
    from agpose.sweep_report import SweepReport

    def raises(err: Exception):
        def job(cfg):
            raise err

        return job

    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "multirun.yaml").write_text("{}\n")
    for job, err in (("0", InputError("kpt=0: must be >= 1")), ("1", RuntimeError("a bug"))):
        (sweep / job / ".hydra").mkdir(parents=True)
        (sweep / job / ".hydra" / "overrides.yaml").write_text("[]\n")
        cfg = OmegaConf.create({"paths": {"output_dir": str(sweep / job)}, "data": {"dataset": "synthetic"}})
        with pytest.raises(SystemExit if job == "0" else RuntimeError):
            run(cfg, raises(err))
    kinds = [json.loads((sweep / job / "metrics.json").read_text())["error_kind"] for job in ("0", "1")]
    assert kinds == ["input", "exception"]
    config = OmegaConf.create({"hydra": {"sweep": {"dir": str(sweep)}, "job": {"name": "train"}}})
    with pytest.raises(SystemExit) as exited:
        SweepReport().on_multirun_end(config)
    assert exited.value.code == 1
    assert "error: job 1 (" in capsys.readouterr().err
    shutil.rmtree(sweep / "1")
    with pytest.raises(SystemExit) as exited:
        SweepReport().on_multirun_end(config)
    assert exited.value.code == 2


def test_sampler_resume_leaves_out_the_trained_batches() -> None:
    from agpose.data.datamodule import EpochBatchSampler, ResumableDataLoader

    sampler = EpochBatchSampler([10, 4], [3, 1], num_batches=5, seed=7)
    sampler.set_epoch(2)
    epoch2 = list(sampler)
    sampler.resume(2, 3)
    assert list(sampler) == epoch2[3:]  # the same draws, without the first three batches
    sampler.set_epoch(2)
    assert list(sampler) == epoch2  # the skip is used once
    with pytest.raises(ValueError, match="batches_done must be in 0..5"):
        sampler.resume(2, 6)

    class Keys(torch.utils.data.Dataset):
        def __getitem__(self, key):  # (source, frame, seed) -> itself
            return key

    loader = ResumableDataLoader(
        Keys(), batch_sampler=EpochBatchSampler([14], [2], 4, seed=0), collate_fn=lambda items: items
    )
    it = iter(loader)
    next(it), next(it)
    assert loader.state_dict() == {"epoch": 0, "batches_done": 2, "epoch_length": 4}
    loader.load_state_dict({"epoch": 0, "batches_done": 4, "epoch_length": 4})  # saved after the epoch's last step
    assert (loader.batch_sampler.epoch, loader.batch_sampler.skip) == (1, 0)
    loader.load_state_dict({"epoch": 0, "batches_done": 2, "epoch_length": 2})  # an epoch cut by limit_train_batches
    assert (loader.batch_sampler.epoch, loader.batch_sampler.skip) == (1, 0)
    loader.load_state_dict({"epoch": 3, "batches_done": 1, "epoch_length": 4})
    assert len(list(loader)) == 3 and loader.state_dict() == {"epoch": 3, "batches_done": 4, "epoch_length": 4}
