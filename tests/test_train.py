"""The experiment framework end to end: every config group option with fast_dev_run, loggers, the exact
ablation command, eval == end-of-training test, exact resume (bad input: tests/test_bad_input.py)."""

from __future__ import annotations

import io
import itertools
import json
import logging
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

from agpose import joblog
from agpose.config import options
from agpose.errors import CheckpointError, ConfigError
from agpose.train import CONFIG_DIR, train
from conftest import layout_tree

REPO = Path(__file__).resolve().parents[1]
# small and fast: CPU, tiny batches and crops, no workers, no checkpoint files (100-290 MB each; a test that
# reads them adds CKPT after FAST); the network is the configured one
FAST = [
    "data.batch_size=2",
    "data.num_workers=0",
    "data.image_size=32",
    "data.val_max_frames=2",
    "trainer.accelerator=cpu",
    "callbacks=none",
]
CKPT = ["callbacks=default"]


def make_cfg(
    tmp_path: Path, data_root: Path, overrides: list[str], config_name: str = "train", config_dir: str = CONFIG_DIR
) -> DictConfig:
    fast = FAST if config_name == "train" else [o for o in FAST if o != "callbacks=none"]  # eval has no callbacks
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=config_dir):
        cfg = compose(
            config_name=config_name, return_hydra_config=True, overrides=[f"data.root={data_root}", *fast, *overrides]
        )
    with open_dict(cfg):
        cfg.paths.root_dir = str(tmp_path)
        cfg.paths.output_dir = str(tmp_path / "run")
        cfg.paths.log_dir = str(tmp_path / "logs")
        cfg.hydra.runtime.output_dir = str(tmp_path / "run")
        cfg.hydra.job.num = 0
    HydraConfig().set_config(cfg)
    return cfg


def run_train(tmp_path: Path, data_root: Path, overrides: list[str]) -> tuple[dict, DictConfig]:
    from agpose.runner import run

    cfg = make_cfg(tmp_path, data_root, overrides)
    metrics = run(cfg, train)
    record = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert record["status"] == "completed"
    assert record["metrics"] is not None and set(record["metrics"]) == set(metrics)
    return metrics, cfg


def watch_training_step(monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """Record the network's trainable parameters before and after training, their gradients after the last
    backward pass, and the last training loss, through the LightningModule's hooks."""
    from agpose.lit_module import AGPoseModule

    step: dict[str, Any] = {}
    original_start, original_end = AGPoseModule.on_train_start, AGPoseModule.on_train_end
    original_backward = AGPoseModule.on_after_backward

    def trainable(module: AGPoseModule) -> dict[str, torch.nn.Parameter]:
        return {n: p for n, p in module.net.named_parameters() if p.requires_grad}

    def on_train_start(self: AGPoseModule) -> None:
        original_start(self)
        step["before"] = {n: p.detach().clone() for n, p in trainable(self).items()}

    def on_after_backward(self: AGPoseModule) -> None:
        original_backward(self)
        step["grads"] = {n: None if p.grad is None else p.grad.detach().clone() for n, p in trainable(self).items()}

    def on_train_end(self: AGPoseModule) -> None:
        step["after"] = {n: p.detach().clone() for n, p in trainable(self).items()}
        step["loss"] = self.trainer.callback_metrics["train/loss"]
        original_end(self)

    monkeypatch.setattr(AGPoseModule, "on_train_start", on_train_start)
    monkeypatch.setattr(AGPoseModule, "on_after_backward", on_after_backward)
    monkeypatch.setattr(AGPoseModule, "on_train_end", on_train_end)
    return step


#: the config groups whose every option (every file of conf/<group>/ but the base the others inherit) gets a
#: fast_dev_run here, read from conf/ so that a new option is tested unasked
GROUPS = (
    "data",
    "model",
    "model/rgb_backbone",
    "model/detector",
    "model/gafa",
    "loss",
    "trainer",
    "recipe",
    "callbacks",
)
#: options that run only beside a partner option
PARTNERS = {"model=agpose_official": ["loss=official"], "loss=official": ["model=agpose_official"]}
#: options run elsewhere, and why
ELSEWHERE = {
    "trainer=gpu": "needs a CUDA device: test_device_trainer_options_compose checks what it configures",
    "trainer=ddp": "two processes: the DDP tests below and tests/test_commands.py",
    "data=housecat6d": "its own tree: experiment=housecat6d in test_fast_dev_run_every_experiment_job",
    "recipe=housecat6d": "its data: experiment=housecat6d in test_fast_dev_run_every_experiment_job",
}


#: the experiments of conf/experiment/, less the aliases (a file that only includes another, e.g. ``official``)
EXPERIMENTS = sorted(
    p.stem
    for p in (Path(CONFIG_DIR) / "experiment").glob("*.yaml")
    if set(yaml.safe_load(p.read_text())) != {"defaults"}
)


def experiment_jobs() -> list[tuple[str, ...]]:
    """``experiment=NAME`` and the overrides of one job of its grid (the product of the values of its
    ``hydra.sweeper.params``), for every job of every experiment file; one job for a file without a grid."""
    jobs = []
    for name in EXPERIMENTS:
        hydra_keys = yaml.safe_load((Path(CONFIG_DIR) / "experiment" / f"{name}.yaml").read_text()).get("hydra") or {}
        params = (hydra_keys.get("sweeper") or {}).get("params") or {}
        grid = [[f"{key}={value}" for value in str(values).split(",")] for key, values in params.items()]
        jobs += [(f"experiment={name}", *job) for job in itertools.product(*grid)]
    return jobs


def group_options() -> list[tuple[str, ...]]:
    """One run per option of :data:`GROUPS` (with its partners) that no experiment's grid sweeps (those run in
    test_fast_dev_run_every_experiment_job); the tests' default config (:data:`FAST`) once, for the options it
    chooses already (``model/gafa=full``, ``loss=div_ocd``, ...)."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=CONFIG_DIR):
        chosen = compose(config_name="train", overrides=FAST, return_hydra_config=True).hydra.runtime.choices
    swept = {override for job in experiment_jobs() for override in job[1:]}  # run by the experiments' grids
    runs: dict[tuple[str, ...], None] = {(): None}
    for group in GROUPS:
        for value in options(group):
            option = f"{group}={value}"
            if value != "base" and option not in ELSEWHERE and option not in swept and chosen.get(group) != value:
                runs[tuple(sorted([option, *PARTNERS.get(option, [])]))] = None
    GlobalHydra.instance().clear()
    return list(runs)


GROUP_OPTIONS = group_options()


@pytest.mark.slow
@pytest.mark.parametrize("overrides", GROUP_OPTIONS, ids=lambda o: ",".join(o) or "default")
def test_fast_dev_run_every_group_option(
    tmp_path: Path,
    synthetic_root: Path,
    overrides: tuple[str, ...],
    monkeypatch: pytest.MonkeyPatch,
    request: pytest.FixtureRequest,
) -> None:
    """A fast_dev_run of each option trains and tests; a data option on a tree of its own layout (conftest)."""
    step = watch_training_step(monkeypatch)
    data = [o.split("=", 1)[1] for o in overrides if o.startswith("data=")]
    root = layout_tree(str(compose_data(data[0]).layout), request, tmp_path) if data else synthetic_root
    metrics, cfg = run_train(tmp_path, root, ["trainer.fast_dev_run=true", "kpt=16", *overrides])
    assert_trained_and_tested(step, metrics, tmp_path / "run")


def compose_data(name: str) -> DictConfig:
    """The data node of ``data=<name>``."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=CONFIG_DIR):
        return compose(config_name="train", overrides=[f"data={name}"]).data


def assert_trained_and_tested(step: dict[str, Any], metrics: dict[str, float], run: Path) -> None:
    """The step trained the configured network: a finite loss, and every trainable tensor got a finite gradient
    and moved (a stub, a detached head or a module the option leaves out of the graph fails); the test wrote
    float metrics and the per-frame results as NOCS pickles in the run folder."""
    assert "mean/IoU25" in metrics and all(isinstance(v, float) for v in metrics.values())
    assert torch.isfinite(step["loss"])
    assert step["after"] and set(step["grads"]) == set(step["after"])
    no_grad = [n for n, g in step["grads"].items() if g is None or not torch.isfinite(g).all() or not g.any()]
    assert not no_grad, no_grad[:5]
    still = [n for n, value in step["after"].items() if torch.equal(value, step["before"][n])]
    assert not still, still[:5]
    assert list((run / "results" / "test").glob("results_*.pkl"))


@pytest.mark.parametrize("smoke", [True, 2, False])
def test_smoke_run_reads_only_the_batches_it_runs(tmp_path: Path, synthetic_root: Path, smoke: bool | int) -> None:
    """Each loader worker prefetches two batches: a fast_dev_run of n batches keeps at most n workers (the
    recipes' 8 would read 16 batches a stage to run one); pinned memory only with a GPU."""
    from agpose.build import build

    cfg = make_cfg(tmp_path, synthetic_root, [f"trainer.fast_dev_run={smoke}", "data.num_workers=8"])
    datamodule, _, trainer = build(cfg)
    assert datamodule.num_workers == {True: 1, 2: 2, False: 8}[smoke]
    assert datamodule.persistent_workers and not datamodule.pin_memory


@pytest.mark.slow
@pytest.mark.parametrize("job", experiment_jobs(), ids=" ".join)
def test_fast_dev_run_every_experiment_job(
    tmp_path: Path, synthetic_root: Path, housecat6d_root: Path, job: tuple[str, ...], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every job of every experiment's grid, read from its file (a new experiment or grid value is run unasked):
    a fast_dev_run with the experiment's recipe at the tests' small sizes, which trains every tensor of the
    job's network (the grids' group options run here, not in test_fast_dev_run_every_group_option). The
    README's whole-grid smoke command runs one grid as typed (tests/test_commands.py), this every job of all."""
    experiment = job[0].removeprefix("experiment=")
    root = housecat6d_root if experiment == "housecat6d" else synthetic_root  # its own layout
    kpt = [] if any(o.startswith("kpt=") for o in job) else ["kpt=16"]
    step = watch_training_step(monkeypatch)
    metrics, cfg = run_train(tmp_path, root, [*job, "trainer.fast_dev_run=true", *kpt, *FAST])
    assert_trained_and_tested(step, metrics, tmp_path / "run")
    assert cfg.task_name == experiment
    for override in job[1:]:  # the job's value reached the config
        key, value = override.split("=")
        chosen = cfg.hydra.runtime.choices.get(key) if "/" in key or key == "loss" else cfg.get(key)
        assert str(chosen) == value, (override, chosen)


def test_every_grid_has_its_jobs() -> None:
    """One job per cell of every experiment file's grid, as Hydra's sweep parser reads the grid (a value added to
    a grid is a job more, run unasked); one job for a file without a grid."""
    from agpose.config import compose as compose_config
    from agpose.wandb_sweep import sweep_grid

    jobs = experiment_jobs()
    for name in EXPERIMENTS:
        params = compose_config("train", [f"experiment={name}"], hydra_node=True).hydra.sweeper.get("params")
        cells = [[f"{key}={v}" for v in values] for key, values in sweep_grid(params).items()]
        assert [job[1:] for job in jobs if job[0] == f"experiment={name}"] == list(itertools.product(*cells)), name
    assert ("experiment=ablate_kpt", "kpt=128") in jobs and ("experiment=real275",) in jobs


def test_every_paper_experiment_has_a_file() -> None:
    assert set(EXPERIMENTS) >= {
        "ablate_detector",
        "ablate_kpt",
        "ablate_loss",
        "ablate_gafa",
        "ablate_k",
        "real275",
        "camera25",
    }


@pytest.mark.slow
@pytest.mark.parametrize("logger", ["wandb", "csv", "many"])
def test_loggers_write_offline(tmp_path: Path, synthetic_root: Path, logger: str, monkeypatch) -> None:
    monkeypatch.delenv("WANDB_MODE", raising=False)
    run_train(
        tmp_path,
        synthetic_root,
        [
            *CKPT,
            f"logger={logger}",
            "trainer.max_epochs=1",
            "trainer.limit_train_batches=2",
            "trainer.limit_val_batches=1",
            "trainer.limit_test_batches=1",
            "trainer.log_every_n_steps=1",
            "kpt=16",
            "data.num_mini_batch_per_epoch=2",
        ],
    )
    run = tmp_path / "run"
    if logger in ("wandb", "many"):
        offline = list((run / "wandb").glob("offline-run-*"))
        assert offline, "no offline wandb run folder"
        # the validation drawings, as the JPEG files of viz/ (wandb keeps a copy of each)
        assert list(offline[0].glob("files/media/images/val/boxes_*.jpg"))
    if logger in ("csv", "many"):
        metrics_csv = list((run / "csv").rglob("metrics.csv"))
        assert metrics_csv and "train/loss" in metrics_csv[0].read_text()
    # the best epoch's weights (with the network config), and the whole training state in last.ckpt
    best = torch.load(run / "checkpoints" / "best.ckpt", weights_only=False)
    last = torch.load(run / "checkpoints" / "last.ckpt", weights_only=False)
    assert "optimizer_states" not in best and best["agpose_model_config"] == last["agpose_model_config"]
    assert last["optimizer_states"] and last["global_step"] == best["global_step"] == 2
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["best.ckpt", "last.ckpt"]
    assert list((run / "viz" / "epoch_000").glob("*_boxes.jpg"))


@pytest.mark.slow
def test_last_ckpt_holds_every_epoch_end(
    tmp_path: Path, synthetic_root: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """With step checkpoints far apart (500), last.ckpt still holds the state at the end of each epoch;
    ``callbacks.model_checkpoint.every_n_epochs=2`` adds every second epoch's weights; best.ckpt holds the
    epoch of the best validation mean 5°2cm; metrics.json says what ran; the log gives the folder's size."""
    from agpose.lit_module import AGPoseModule

    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    seen: list[int | None] = []
    original = AGPoseModule.on_train_epoch_start

    def record_last_ckpt(self) -> None:
        seen.append(torch.load(last, weights_only=False, mmap=True)["global_step"] if last.exists() else None)
        original(self)

    monkeypatch.setattr(AGPoseModule, "on_train_epoch_start", record_last_ckpt)
    with caplog.at_level(logging.INFO, logger="agpose.runner"):
        run_train(
            tmp_path,
            synthetic_root,
            [
                *CKPT,
                "callbacks.model_checkpoint.every_n_epochs=2",
                "trainer.max_epochs=3",
                "data.num_mini_batch_per_epoch=2",
                "kpt=16",
                "logger=csv",
                "test=false",
                "data.val_max_frames=2",
            ],
        )
    assert seen == [None, 2, 4]
    checkpoints = tmp_path / "run" / "checkpoints"
    assert sorted(p.name for p in checkpoints.iterdir()) == ["best.ckpt", "epoch_001.ckpt", "last.ckpt"]
    assert torch.load(last, weights_only=False, mmap=True)["global_step"] == 6
    csv = next((tmp_path / "run" / "csv").rglob("metrics.csv")).read_text().splitlines()
    column = csv[0].split(",").index("val/mean/5deg2cm")
    scores = [float(line.split(",")[column]) for line in csv[1:] if line.split(",")[column]]
    assert len(scores) == 3
    best = torch.load(checkpoints / "best.ckpt", weights_only=False, mmap=True)
    assert best["epoch"] == scores.index(max(scores))  # the first epoch of the best score (ties keep it)
    record = json.loads((tmp_path / "run" / "metrics.json").read_text())["training"]
    assert (record["smoke"], record["steps"], record["planned_steps"], record["as_recipe"]) == (False, 6, 6, False)
    assert {"trainer.max_epochs=3", "data.num_mini_batch_per_epoch=2"} <= set(record["budget_overrides"])
    size = sum(p.stat().st_size for p in checkpoints.iterdir()) / 1e6
    assert f"of which checkpoints {size:.1f} MB" in caplog.text


def test_default_checkpoints_are_the_last_and_the_best(tmp_path: Path, synthetic_root: Path) -> None:
    """By default a run keeps last.ckpt and best.ckpt whatever its length (recipe=demo here, 3 epochs)."""
    run_train(
        tmp_path,
        synthetic_root,
        [*CKPT, "trainer.max_epochs=3", "data.num_mini_batch_per_epoch=1", "kpt=16", "logger=csv", "test=false"],
    )
    files = sorted(p.name for p in (tmp_path / "run" / "checkpoints").glob("*.ckpt"))
    assert files == ["best.ckpt", "last.ckpt"]


def test_validation_on_the_test_split_only_monitors(
    tmp_path: Path, synthetic_root: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """``data.val_split=test`` validates on the test split's first frames: no best.ckpt, and the log says so once;
    every file written records its selection, step and epoch."""
    with caplog.at_level(logging.INFO, logger="agpose.build"):
        run_train(
            tmp_path,
            synthetic_root,
            [*CKPT, "data.val_split=test", "trainer.max_epochs=2", "data.num_mini_batch_per_epoch=1", "kpt=16",
             "logger=csv", "test=false"],
        )  # fmt: skip
    checkpoints = tmp_path / "run" / "checkpoints"
    assert sorted(p.name for p in checkpoints.iterdir()) == ["last.ckpt"]
    said = [r.getMessage() for r in caplog.records if "only monitors" in r.getMessage()]
    assert said == [
        "validation on REAL275, its first 2 frames: frames of the test split, so it only monitors: no checkpoint "
        "is chosen by it (best.ckpt not written); data.val_split=CAMERA25 validates on frames of their own"
    ]
    last = torch.load(checkpoints / "last.ckpt", weights_only=False, mmap=True)
    assert last["agpose_weights"] == {"selection": "last", "step": 2, "epoch": 1, "epoch_complete": True}
    assert last["agpose_category_set"] == "nocs"  # what agpose.predict names the classes by


@pytest.mark.slow
def test_eval_reproduces_end_of_training_metrics(tmp_path: Path, synthetic_root: Path) -> None:
    from agpose.eval import evaluate

    short = [*CKPT, "trainer.max_epochs=1", "data.num_mini_batch_per_epoch=2", "kpt=16", "logger=csv"]
    train_metrics, _ = run_train(tmp_path / "train", synthetic_root, short)
    # a run folder: eval scores its last.ckpt, the weights the training run tested, and records them alike
    run_dir, ckpt = tmp_path / "train" / "run", tmp_path / "train" / "run" / "checkpoints" / "last.ckpt"
    tested = json.loads((run_dir / "metrics.json").read_text())["weights"]
    last = {"checkpoint": str(ckpt), "selection": "last", "step": 2, "epoch": 0, "epoch_complete": True}
    assert tested == last
    # a different model config on the command line: eval rebuilds the network stored in the checkpoint
    cfg = make_cfg(tmp_path / "eval", synthetic_root, [f"ckpt_path={run_dir}", "kpt=32", "data.image_size=64"], "eval")
    eval_metrics, record = evaluate(cfg)
    assert record == {"weights": last}
    assert eval_metrics.keys() == train_metrics.keys()
    for key, value in train_metrics.items():
        assert value == pytest.approx(eval_metrics[key], nan_ok=True), key

    # best.ckpt was chosen on the synthetic CAMERA25 frames: scoring it there is refused, unless allowed (then marked)
    best = run_dir / "checkpoints" / "best.ckpt"
    on_val = [f"ckpt_path={best}", "data.test_split=CAMERA25", "trainer.limit_test_batches=1"]
    with pytest.raises(CheckpointError, match=r"chosen by their val/mean/5deg2cm on CAMERA25 .*allow_test_selected"):
        evaluate(make_cfg(tmp_path / "refused", synthetic_root, on_val, "eval"))
    _, allowed = evaluate(make_cfg(tmp_path / "allowed", synthetic_root, [*on_val, "allow_test_selected=true"], "eval"))
    assert allowed["weights"]["selection"] == "best" and allowed["weights"]["selected_on_scored"] is True
    _, other = evaluate(
        make_cfg(tmp_path / "other", synthetic_root, [f"ckpt_path={best}", "trainer.limit_test_batches=1"], "eval")
    )
    assert (
        other["weights"]["val_split"] == "CAMERA25" and "selected_on_scored" not in other["weights"]
    )  # REAL275: held out

    # the main job's recipe tests with the keypoint-NOCS readout; test_rotation=regressed reads the same weights'
    # rotation off the pose regressor: other rotations, the same translations
    assert cfg.model.net.test_rotation == "keypoint_fit"
    cfg = make_cfg(tmp_path / "fit", synthetic_root, [f"ckpt_path={ckpt}", "test_rotation=regressed"], "eval")
    evaluate(cfg)

    def poses(folder: Path) -> np.ndarray:
        files = sorted((folder / "run" / "results" / "test").glob("results_*.pkl"))
        assert files, folder
        return np.concatenate([pickle.loads(f.read_bytes())["pred_RTs"] for f in files])

    regressed, fitted = poses(tmp_path / "eval"), poses(tmp_path / "fit")
    assert regressed.shape == fitted.shape and len(regressed) > 0
    np.testing.assert_allclose(fitted[:, :3, 3], regressed[:, :3, 3], atol=1e-6)
    assert np.abs(fitted[:, :3, :3] - regressed[:, :3, :3]).max() > 1e-2


@pytest.mark.slow
def test_resume_from_last_ckpt_is_exact(tmp_path: Path, synthetic_root: Path) -> None:
    base = [
        *CKPT,
        "~callbacks.model_checkpoint",
        "~callbacks.best_checkpoint",
        "data.num_mini_batch_per_epoch=2",
        "kpt=16",
        "logger=csv",
        "trainer.deterministic=true",
        "test=false",
        "data.val_max_frames=1",
    ]

    def weights(folder: Path) -> dict[str, torch.Tensor]:
        return torch.load(folder / "run" / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]

    run_train(tmp_path / "full", synthetic_root, [*base, "trainer.max_epochs=2"])
    full = weights(tmp_path / "full")
    shutil.rmtree(tmp_path / "full" / "run" / "checkpoints")  # in memory now; the disk holds at most two
    run_train(tmp_path / "first", synthetic_root, [*base, "trainer.max_epochs=1"])
    ckpt = tmp_path / "first" / "run" / "checkpoints" / "last.ckpt"
    run_train(tmp_path / "resumed", synthetic_root, [*base, "trainer.max_epochs=2", f"ckpt_path={ckpt}"])
    resumed, first = weights(tmp_path / "resumed"), weights(tmp_path / "first")
    assert full.keys() == resumed.keys()
    assert any(not torch.equal(full[k], first[k]) for k in full)  # the second epoch changed the weights
    for key in full:
        assert torch.equal(full[key], resumed[key]), key


def cli(args: list[str], cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "HYDRA_FULL_ERROR": "0"}
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.parametrize(
    "trainer,expected", [("gpu", {"accelerator": "gpu"}), ("ddp", {"strategy": "ddp", "devices": 2})]
)
def test_device_trainer_options_compose(tmp_path: Path, synthetic_root: Path, trainer: str, expected: dict) -> None:
    """gpu and ddp need devices this machine may not have: check what they configure."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=CONFIG_DIR):
        cfg = compose(config_name="train", overrides=[f"trainer={trainer}"])
    for key, value in expected.items():
        assert cfg.trainer[key] == value
    assert cfg.trainer.use_distributed_sampler is False


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["raise", "skip"])
def test_nonfinite_loss(tmp_path: Path, synthetic_root: Path, monkeypatch, mode: str) -> None:
    from agpose.losses import LossSet
    from agpose.runner import run

    original = LossSet.__call__
    calls = {"n": 0}

    def nan_every_other_call(self, outputs, batch):
        losses = original(self, outputs, batch)
        calls["n"] += 1
        if calls["n"] % 2 == 0:
            losses["loss"] = losses["loss"] * float("nan")
        return losses

    monkeypatch.setattr(LossSet, "__call__", nan_every_other_call)
    cfg = make_cfg(
        tmp_path,
        synthetic_root,
        [
            *CKPT,
            f"model.on_nonfinite_loss={mode}",
            "kpt=16",
            "logger=csv",
            "trainer.max_epochs=1",
            "data.num_mini_batch_per_epoch=3",
            "test=false",
            "trainer.log_every_n_steps=1",
        ],
    )
    ckpt = tmp_path / "run" / "checkpoints" / "last.ckpt"
    if mode == "raise":
        with pytest.raises(FloatingPointError, match=r"non-finite loss at step 1: .*frames \['"):
            run(cfg, train)
        record = json.loads((tmp_path / "run" / "metrics.json").read_text())
        assert record["status"] == "failed" and "non-finite loss" in record["error"]
        assert not ckpt.exists()
    else:
        run(cfg, train)
        state = torch.load(ckpt, weights_only=False)["state_dict"]
        assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point())
        csv = next((tmp_path / "run" / "csv").rglob("metrics.csv")).read_text()
        assert "train/skipped_steps" in csv


@pytest.mark.slow
def test_ddp_two_cpu_processes_match_single_process(tmp_path: Path, synthetic_root: Path, ddp_lock: None) -> None:
    """trainer=ddp on 2 CPU processes (gloo): the test metrics over the split frames equal one process's."""
    common = ["train=false", "kpt=16", "logger=csv", f"data.root={synthetic_root}", *FAST, "seed=3"]
    run_train(tmp_path / "single", synthetic_root, common)  # in this process: the same run, without a start-up
    ddp = cli(
        [
            "agpose.train",
            *common,
            "trainer=ddp",
            "trainer.accelerator=cpu",
            "trainer.devices=2",
            f"hydra.run.dir={tmp_path / 'ddp'}",
        ],
        cwd=tmp_path,
    )
    assert ddp.returncode == 0, ddp.stderr[-3000:]
    a = json.loads((tmp_path / "single" / "run" / "metrics.json").read_text())["metrics"]
    b = json.loads((tmp_path / "ddp" / "metrics.json").read_text())["metrics"]
    assert a == b
    # each rank evaluated its own block of frames, every frame once
    assert len(list((tmp_path / "ddp" / "results" / "test").glob("*.pkl"))) == 4


def probe_env() -> dict[str, str]:
    """The environment of a training subprocess that loads the callbacks of ``tests/ddp_probe.py``."""
    return {
        **os.environ,
        "HYDRA_FULL_ERROR": "0",
        "PYTHONPATH": os.pathsep.join([str(REPO / "tests"), os.environ.get("PYTHONPATH", "")]),
    }


def test_ddp_other_rank_logs_its_errors_only(tmp_path: Path) -> None:
    """A DDP process other than rank 0: the empty job log Hydra opened for it (Lightning names the job
    train_ddp_process_<rank>) is removed, its console keeps warnings and errors, and the file comes back with its
    errors alone; a shared train.log (torchrun) stays and gets the errors appended."""
    own, shared = tmp_path / "train_ddp_process_1.log", tmp_path / "train.log"
    shared.write_text("rank 0's record\n")
    console = io.StringIO()
    root = logging.getLogger()
    saved_handlers, saved_level = root.handlers[:], root.level
    root.handlers = [logging.FileHandler(own), logging.FileHandler(shared), logging.StreamHandler(console)]
    root.setLevel(logging.INFO)
    try:
        joblog.errors_only()
        assert not own.exists()
        log = logging.getLogger("agpose.test_rank1")
        log.info("config as rank 0 has it")
        assert not own.exists() and console.getvalue() == ""
        log.warning("a warning of rank 1")
        log.error("rank 1 failed")
        assert own.read_text() == "rank 1 failed\n"
        assert shared.read_text() == "rank 0's record\nrank 1 failed\n"
        assert console.getvalue() == "a warning of rank 1\nrank 1 failed\n"
    finally:
        for handler in root.handlers:
            handler.close()
        root.handlers = saved_handlers
        root.setLevel(saved_level)


@pytest.mark.slow
def test_ddp_training_equals_one_process_on_the_global_batches(
    tmp_path: Path, synthetic_root: Path, ddp_lock: None
) -> None:
    """Four optimiser steps of trainer=ddp on 2 CPU processes (4 samples each) equal, to float tolerance, four
    steps of one process whose batches are the two ranks' batches joined (``ddp_probe.GlobalBatches``).

    The network trains in eval mode (BatchNorm on its running statistics, no dropout, no point augmentation:
    ``ddp_probe.EvalModeTraining``), the configuration in which the two must agree: DDP's gradient is then the
    mean of the ranks' gradients, the gradient of the joined batch's mean loss. It runs in float64
    (``trainer.precision=64-true``) so that the float gaps of the reordered sums stay far below the keypoints'
    kNN choices over several steps; SGD with momentum and the configured cyclic schedule, as Adam would hide a
    gradient off by a constant factor (a mean taken over the wrong count)."""
    common = [
        "agpose.train",
        "kpt=16",
        "logger=csv",
        f"data.root={synthetic_root}",
        *FAST,
        "data.batch_size=8",
        "trainer.precision=64-true",
        "trainer.max_steps=4",
        "trainer.max_epochs=1",
        "data.num_mini_batch_per_epoch=4",
        "test=false",
        "model.optimizer._target_=torch.optim.SGD",
        "+model.optimizer.momentum=0.9",
        "model.scheduler.base_lr=0.01",
        "model.scheduler.max_lr=0.05",
        "model.scheduler.step_size_up=2",
        "+callbacks.eval_mode._target_=ddp_probe.EvalModeTraining",
        "model.net.test_rotation=regressed",  # eval mode while training: the regressor must produce the rotation
        "+callbacks.probe._target_=ddp_probe.RankProbe",
    ]
    runs = {
        "ddp": ["trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2"],
        "single": ["+callbacks.global_batches._target_=ddp_probe.GlobalBatches"],
    }
    final = {}
    for name, extra in runs.items():
        out = tmp_path / name
        proc = subprocess.run(
            [sys.executable, "-m", *common, *extra, f"+callbacks.probe.out={out / 'probe'}", f"hydra.run.dir={out}"],
            cwd=tmp_path,
            env=probe_env(),
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        final[name] = torch.load(out / "probe" / "rank0.pt", weights_only=False)
    initial, a, b = final["single"]["initial"], final["single"]["final"], final["ddp"]["final"]
    assert [(final[n]["world_size"], final[n]["step"]) for n in runs] == [(2, 4), (1, 4)]
    assert all(v.dtype == torch.float64 for v in a.values())
    for key in initial:
        assert torch.equal(initial[key], final["ddp"]["initial"][key]), key
    moved = {k: (a[k] - initial[k]).abs().max().item() for k in a}
    assert sum(m > 0 for m in moved.values()) > 0.9 * len(a)
    # Not bit for bit: the sums over the batch run in another order. Measured (float64, 4 steps): at most 7e-10
    # of the move, median 7e-14. Broken on purpose, the gaps are of the order of the move itself: one rank's
    # batch twice in place of the joined batch, or a loss summed over the samples instead of averaged.
    # (In float32 one step already gives gaps of 4e-4, and a few steps carry them into the kNN choices.)
    rel = {k: (a[k] - b[k]).abs().max().item() / max(moved[k], 1e-12) for k in a}  # 1e-12: a still one
    worst = max(rel, key=rel.get)
    assert rel[worst] < 1e-6, f"{worst}: ddp and single differ by {rel[worst]:.2e} of what training moved it"


@pytest.mark.slow
@pytest.mark.parametrize(
    "overrides",
    [["trainer.precision=bf16-mixed"], ["model.compile=true", "model.compile_backend=aot_eager"]],
    ids=["bf16-mixed", "compile"],
)
def test_mixed_precision_and_compile_step(tmp_path: Path, synthetic_root: Path, overrides: list[str]) -> None:
    """A fast_dev_run in bf16-mixed (training, validation and test), and a compiled one (its training and
    validation graphs; the test stage would compile the eval graph again for the test batch's shape)."""
    compiled = "model.compile=true" in overrides
    metrics, _ = run_train(
        tmp_path, synthetic_root, ["trainer.fast_dev_run=true", "kpt=16", *overrides, *(["test=false"] * compiled)]
    )
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["training"]["steps"] == 1
    if not compiled:
        assert "mean/IoU25" in metrics


@pytest.mark.slow
def test_accumulated_half_batches_take_one_step_per_two_batches(tmp_path: Path, synthetic_root: Path) -> None:
    """The README's setting for a smaller GPU: ``trainer.accumulate_grad_batches=2`` with twice the batches per
    epoch keeps the recipe's optimiser steps (and so its LR schedule)."""
    overrides = ["kpt=16", "trainer.max_epochs=1", "data.num_mini_batch_per_epoch=4", "test=false",
                 "trainer.accumulate_grad_batches=2"]  # fmt: skip
    run_train(tmp_path, synthetic_root, overrides)
    training = json.loads((tmp_path / "run" / "metrics.json").read_text())["training"]
    assert training["steps"] == 2 and training["planned_steps"] == 2, training


def test_eval_finds_the_weights_to_score(tmp_path: Path, synthetic_root: Path) -> None:
    """``agpose.eval`` with no ``ckpt_path``: the newest run under logs/train/runs that has a last.ckpt (a newer smoke
    run without one is passed over); a run folder: its last.ckpt; a folder without one: one error line."""
    from agpose.eval import find_checkpoint

    runs = tmp_path / "logs" / "train" / "runs"
    for name in ("2026-01-01_10-00-00", "2026-01-02_09-00-00"):
        (runs / name / "checkpoints").mkdir(parents=True)
        (runs / name / "checkpoints" / "last.ckpt").write_bytes(b"")
    (runs / "2026-01-03_08-00-00").mkdir()  # a smoke run: no checkpoints
    newest = runs / "2026-01-02_09-00-00" / "checkpoints" / "last.ckpt"
    assert find_checkpoint(make_cfg(tmp_path, synthetic_root, [], "eval")) == newest
    older = runs / "2026-01-01_10-00-00"
    assert find_checkpoint(make_cfg(tmp_path, synthetic_root, [f"ckpt_path={older}"], "eval")) == (
        older / "checkpoints" / "last.ckpt"
    )
    file = older / "checkpoints" / "last.ckpt"
    assert find_checkpoint(make_cfg(tmp_path, synthetic_root, [f"ckpt_path={file}"], "eval")) == file
    with pytest.raises(CheckpointError, match="a folder without checkpoints/last.ckpt"):
        find_checkpoint(make_cfg(tmp_path, synthetic_root, [f"ckpt_path={runs / '2026-01-03_08-00-00'}"], "eval"))
    empty = tmp_path / "empty"
    with pytest.raises(ConfigError, match="no training run under .* has checkpoints/last.ckpt"):
        find_checkpoint(make_cfg(empty, synthetic_root, [], "eval"))
