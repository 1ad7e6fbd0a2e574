"""Bad input at every entry point gives one ``error:`` line that names the file or key and the fix, exit
status 2 and no traceback: agpose.train, agpose.eval, agpose.predict, agpose.metrics, agpose.data.prepare,
agpose.data.synthetic (agpose.tables and load_official: tests/test_tables.py, tests/test_official_keys.py).

Config cases run in-process through ``agpose.runner.run`` (the function the CLIs' Hydra mains call); a few
run through the real command line, to show what a user sees."""

from __future__ import annotations

import json
import pickle
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from agpose.checkpoint import read_checkpoint
from agpose.config import options
from agpose.errors import CheckpointError
from agpose.eval import evaluate
from agpose.runner import run
from agpose.train import train
from test_train import cli, make_cfg

FRAME = "real/test/scene_1/0000"


def one_error_line(text: str) -> str:
    """The single ``error:`` line of ``text`` (asserting there is exactly one, and no traceback)."""
    lines = [line for line in text.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in text, text[-3000:]
    return lines[0][len("error: ") :]


def fails(
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    root: Path,
    overrides: list[str],
    job=train,
    config: str = "train",
) -> str:
    """Run a job in-process as the CLI does; it must exit 2 with one error line, recorded in metrics.json."""
    cfg = make_cfg(tmp_path, root, overrides, config)
    with pytest.raises(SystemExit) as exc:
        run(cfg, job)
    assert exc.value.code == 2
    message = one_error_line(capsys.readouterr().err)
    record = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert record["status"] == "failed" and record["error"] == message
    return message


@pytest.fixture(scope="module")
def damaged(checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A truncated checkpoint (a job killed while writing it), a bare state dict that is neither ours nor the
    released code's, a text file,
    and the weights-only fixture with an (empty) training state added, as last.ckpt has one."""
    folder = tmp_path_factory.mktemp("damaged")
    data = checkpoint.read_bytes()
    (folder / "truncated.ckpt").write_bytes(data[: len(data) // 2])
    ckpt = torch.load(checkpoint, weights_only=False)
    torch.save({k[len("net.") :]: v for k, v in list(ckpt["state_dict"].items())[:5]}, folder / "official.pth")
    (folder / "notes.ckpt").write_text("not a checkpoint\n")
    torch.save({**ckpt, "optimizer_states": [], "lr_schedulers": []}, folder / "last.ckpt")
    return {
        "truncated": folder / "truncated.ckpt",
        "official": folder / "official.pth",
        "text": folder / "notes.ckpt",
        "resumable": folder / "last.ckpt",
    }


# ----------------------------------------------------------------------------- agpose.train: config values
@pytest.mark.parametrize(
    "override,message",
    [
        ("kpt=abc", "kpt='abc': must be an integer (e.g. kpt=96)"),
        ("kpt=0", "kpt=0: must be >= 1 (e.g. kpt=96)"),
        ("K=5000", "K=5000: GAFA neighbours must be an integer in 1..data.num_points=512 (e.g. K=16)"),
        # a loss term reading an output the network does not produce (the paper network has no Reconstructor)
        ("loss=official", "loss.terms.recon: needs the network output 'reconstruction', which this network does"),
        ("data.batch_size=0", "data.batch_size=0: must be >= 1 (e.g. data.batch_size=24)"),
        ("data.num_workers=-1", "data.num_workers=-1: must be >= 0 (e.g. data.num_workers=2)"),
        ("data.image_size=100", "data.image_size=100: the RGB crop must be a multiple of 8"),
        ("data.on_bad_frame=ignore", "data.on_bad_frame='ignore': must be one of raise, skip"),
        ("model.net.test_rotation=fit", "model.net.test_rotation='fit': must be one of regressed, keypoint_fit"),
        (
            "data.train_categories=[cup]",
            "data: ValueError: train categories (data.train_categories) must be a non-empty list of",
        ),
        ("model.optimizer.lr=fast", "model.optimizer.lr='fast': must be a number (e.g. model.optimizer.lr=5e-4)"),
        ("model.optimizer.lr=0", "model.optimizer.lr=0: must be > 0 (e.g. model.optimizer.lr=5e-4)"),
        ("trainer.max_epochs=abc", "trainer.max_epochs='abc': must be an integer or null"),
        (
            "callbacks.last_checkpoint.every_n_train_steps=0",
            "callbacks.last_checkpoint.every_n_train_steps=0: must be >= 1",
        ),
        # refused by a constructor: the config node and the constructor's own words
        ("trainer.precision=17", "trainer: ValueError: Precision 17 is invalid. Allowed precision values:"),
        ("data.mix_ratio=[1,-1]", "data: ValueError: mix_ratio must be two non-negative numbers, got [1, -1]"),
    ],
)
def test_train_bad_config_value(capsys, tmp_path: Path, synthetic_root: Path, override: str, message: str) -> None:
    assert fails(capsys, tmp_path, synthetic_root, [override, "logger=csv"]).startswith(message)


def test_train_missing_data_root(capsys, tmp_path: Path) -> None:
    message = fails(capsys, tmp_path, tmp_path / "nowhere", ["data=real275", "logger=csv"])
    assert message.startswith(f"data.root={tmp_path / 'nowhere'}: the folder does not exist")
    assert "python -m agpose.data.prepare ROOT" in message


def test_train_data_root_of_the_wrong_layout(capsys, tmp_path: Path) -> None:
    root = tmp_path / "downloads"
    (root / "NOCS" / "Real").mkdir(parents=True)  # an unpacked archive, not the prepared layout
    message = fails(capsys, tmp_path, root, ["data=real275", "logger=csv", "trainer.fast_dev_run=true"])
    assert message.startswith(f"missing real training list: {root / 'real' / 'train_list.txt'}")
    assert "python -m agpose.data.prepare ROOT" in message


def test_train_synthetic_root_that_is_a_users_folder(capsys, tmp_path: Path) -> None:
    root = tmp_path / "mine"
    root.mkdir()
    (root / "thesis.tex").write_text("my work\n")
    message = fails(capsys, tmp_path, root, ["logger=csv", "trainer.fast_dev_run=true"])
    # a data.root away from the default place must already hold a generated tree: nothing is written there
    assert (
        message.startswith(f"data.root={root}: no synthetic data there")
        and "python -m agpose.data.synthetic" in message
    )
    assert (root / "thesis.tex").read_text() == "my work\n" and sorted(p.name for p in root.iterdir()) == ["thesis.tex"]


def test_train_unreadable_frame_names_the_file(capsys, tmp_path: Path, synthetic_root: Path) -> None:
    root = tmp_path / "data"
    shutil.copytree(synthetic_root, root)
    bad = root / "camera" / "train" / "00000" / "0000_color.png"
    bad.write_bytes(bad.read_bytes()[:100])  # truncated PNG
    # every camera frame is drawn in an epoch, and through a worker process
    message = fails(
        capsys,
        tmp_path,
        root,
        [
            "logger=csv",
            "data.on_bad_frame=raise",  # the default skips bad training frames (test below)
            "data.num_workers=1",
            "data.batch_size=8",
            "trainer.max_epochs=1",
            "data.num_mini_batch_per_epoch=8",
            "test=false",
        ],
    )
    assert message.startswith("unreadable colour image") and str(bad) in message and "on_bad_frame='skip'" in message


def _break_frames(root: Path, n: int) -> list[Path]:
    """Delete the colour image of the first ``n`` REAL training frames and truncate the depth of the next
    ``n`` CAMERA ones; returns the broken files."""
    broken = []
    for i, f in enumerate(sorted((root / "real" / "train").rglob("*_color.png"))[:n]):
        f.unlink() if i % 2 == 0 else f.write_bytes(f.read_bytes()[:64])
        broken.append(f)
    for f in sorted((root / "camera_full_depths" / "train").rglob("*_composed.png"))[:n]:
        f.write_bytes(f.read_bytes()[:64])
        broken.append(f)
    return broken


@pytest.mark.slow
def test_training_skips_a_few_bad_frames_and_stops_on_many(
    capsys, caplog, tmp_path: Path, synthetic_root: Path
) -> None:
    """The fault test of a long run on real data: deleted and truncated files are skipped (another draw of the
    same source), counted as train/bad_frames and logged once per file; too many bad files stop the run."""
    root = tmp_path / "data"
    shutil.copytree(synthetic_root, root)
    broken = _break_frames(root, 1)  # 1 of the 8 REAL and 1 of the 8 CAMERA training frames
    # the tree is tiny (one bad file is 1/8 of its source): allow a larger share than the default 1%
    cfg = make_cfg(
        tmp_path / "few",
        root,
        [
            "logger=csv",
            "data.max_bad_fraction=0.5",
            "data.batch_size=8",  # 4 batches of 6 CAMERA + 2 REAL draws: every training frame is drawn
            "trainer.max_epochs=1",
            "data.num_mini_batch_per_epoch=4",
            "test=false",
            "trainer.log_every_n_steps=1",
        ],
    )
    with caplog.at_level("WARNING", logger="agpose.data.reader"):
        run(cfg, train)
    record = json.loads((tmp_path / "few" / "run" / "metrics.json").read_text())
    assert record["status"] == "completed"
    logged = [r.getMessage() for r in caplog.records if "skipped bad frame" in r.getMessage()]
    for f in broken:  # each bad file named once, with its fault
        assert sum(str(f) in m for m in logged) == 1, (f, logged)
    log_csv = next((tmp_path / "few" / "run" / "csv").rglob("metrics.csv")).read_text().splitlines()
    column = log_csv[0].split(",").index("train/bad_frames")
    counts = [float(row.split(",")[column]) for row in log_csv[1:] if row.split(",")[column]]
    assert counts and counts[-1] >= 1
    # many bad files: half of each source, the default limit of 1%
    many = tmp_path / "many_data"
    shutil.copytree(synthetic_root, many)
    _break_frames(many, 4)
    message = fails(
        capsys,
        tmp_path / "many",
        many,
        ["logger=csv", "trainer.max_epochs=1", "data.num_mini_batch_per_epoch=4", "test=false"],
    )
    assert re.match(
        r"\d+ of the \d+ training frames drawn in epoch 0 were bad files \(\d+\.\d%, more than data.max_bad_fraction=0.01\)",
        message,
    ), message


@pytest.mark.parametrize("world_size", [1, 2])
def test_bad_frame_limit_under_ddp_is_checked_at_epoch_end_over_every_process(world_size: int) -> None:
    """One process stops at the step its draws pass data.max_bad_fraction; under DDP none stops alone in the
    middle of an epoch (the others would wait in the next gradient all-reduce): at the epoch's end the bad and
    the drawn frames of every process are summed (one all-reduce) and all processes stop or go on together;
    train/bad_frames is then logged there, counting every process's bad frames since the start."""
    import functools
    from types import SimpleNamespace

    from agpose.data.bad_frames import BadFrameBudget
    from agpose.data.reader import DataError
    from agpose.lit_module import AGPoseModule

    other_rank = torch.tensor([0.0, 240.0])  # the other process drew 240 good frames this epoch
    reduced = []

    def reduce(counts: torch.Tensor, reduce_op: str) -> torch.Tensor:
        assert reduce_op == "sum"
        reduced.append(counts.tolist())
        return counts + other_rank

    module = AGPoseModule(net=torch.nn.Identity(), loss=None, optimizer=functools.partial(torch.optim.SGD, lr=0.1))
    logged: list[float] = []
    module.log = lambda name, value, **kwargs: logged.append(value) if name == "train/bad_frames" else None
    trainer = SimpleNamespace(world_size=world_size, current_epoch=0, strategy=SimpleNamespace(reduce=reduce))
    budget = BadFrameBudget(max_bad_fraction=0.01)

    def batch(bad: int) -> dict[str, torch.Tensor]:  # 8 samples, ``bad`` skipped draws in the first
        return {"pts": torch.zeros(8, 1, 3), "bad_draws": torch.tensor([bad] + [0] * 7)}

    # 15 batches of 8 frames, 2 bad draws in the first: 2 of 122 (1.6%) on this process, 2 of 362 (0.55%) on both
    if world_size == 1:
        with pytest.raises(DataError, match=r"^2 of the 106 training frames drawn in epoch 0 were bad files"):
            for step in range(15):
                budget.on_train_batch_start(trainer, module, batch(2 if step == 0 else 0), step)
        assert logged == [2.0] * 13  # train/bad_frames at every step, up to the one that stopped (106 draws)
        return
    for step in range(15):
        budget.on_train_batch_start(trainer, module, batch(2 if step == 0 else 0), step)
    assert reduced == [] and logged == []  # no collective and no count of this process alone per step
    budget.on_train_epoch_end(trainer, module)  # the epoch's end: under the limit over both processes
    assert reduced == [[2.0, 122.0]]
    other_rank[0] = 1.0  # the other process drew 1 bad one: train/bad_frames counts both processes' 3
    budget.check(trainer, module)
    assert logged == [2.0, 3.0] and budget.bad_frames == 2  # every process's count; this process's own
    trainer.current_epoch = 1
    budget.on_train_epoch_start(trainer, module)  # the next epoch
    for step in range(15):
        budget.on_train_batch_start(trainer, module, batch(0), step)
    other_rank[0] = 3.0  # the other process drew 3 bad ones this epoch: 3 of 360 (0.8%), 6 since the start
    budget.check(trainer, module)
    assert logged[-1] == 6.0
    other_rank[0] = 4.0  # 4 of 360 (1.1%)
    with pytest.raises(DataError, match=r"^4 of the 360 training frames drawn \(all processes\) in epoch 1"):
        budget.on_train_epoch_end(trainer, module)


def test_train_resume_from_a_bad_checkpoint(
    capsys, tmp_path: Path, synthetic_root: Path, checkpoint: Path, damaged: dict[str, Path]
) -> None:
    message = fails(capsys, tmp_path / "a", synthetic_root, [f"ckpt_path={tmp_path / 'gone.ckpt'}", "logger=csv"])
    assert message.startswith(f"ckpt_path={tmp_path / 'gone.ckpt'}: no such checkpoint file")
    message = fails(capsys, tmp_path / "b", synthetic_root, [f"ckpt_path={damaged['truncated']}", "logger=csv"])
    assert message.startswith(f"ckpt_path={damaged['truncated']}: not a readable checkpoint") and "truncated" in message
    resumable = damaged["resumable"]
    message = fails(capsys, tmp_path / "c", synthetic_root, [f"ckpt_path={resumable}", "logger=csv", "kpt=32"])
    assert message.startswith(
        f"ckpt_path={resumable}: the checkpoint's model differs from the configured one at model.net.detector.kpt"
    )
    assert message.endswith("resume with the overrides of the run that wrote it (its .hydra/overrides.yaml)")
    # an epoch_XXX.ckpt holds the weights only: resume from last.ckpt
    message = fails(capsys, tmp_path / "d", synthetic_root, [f"ckpt_path={checkpoint}", "logger=csv", "kpt=16"])
    assert message.startswith(f"ckpt_path={checkpoint}: holds the weights only (an epoch_XXX.ckpt)")
    assert "resume from last.ckpt in the same folder" in message


def test_train_resume_with_another_crop_warns(
    caplog, tmp_path: Path, synthetic_root: Path, damaged: dict[str, Path]
) -> None:
    from agpose.train import check_resume

    cfg = make_cfg(tmp_path, synthetic_root, [f"ckpt_path={damaged['resumable']}", "kpt=16"])  # crop 32, as stored
    with caplog.at_level("WARNING", logger="agpose.train"):
        check_resume(cfg)
        assert not caplog.records
        cfg.data.image_size = 64
        check_resume(cfg)
    assert [r.getMessage() for r in caplog.records] == [
        f"resuming {damaged['resumable']} with data.image_size=64 (the checkpoint's run: 32): training goes on, "
        "but not as the uninterrupted run would"
    ]


def test_train_resume_with_another_batch_or_mix_warns(
    caplog, tmp_path: Path, synthetic_root: Path, damaged: dict[str, Path]
) -> None:
    """The batch size and the CAMERA:REAL mix are stored too; another one than the checkpoint's run is allowed,
    with the warning that the run is no longer the uninterrupted one."""
    from agpose.train import check_resume

    ckpt = torch.load(damaged["resumable"], weights_only=False)
    path = tmp_path / "last.ckpt"
    torch.save({**ckpt, "agpose_batch_shape": {"batch_size": 2, "mix_ratio": [3, 1]}}, path)
    cfg = make_cfg(tmp_path, synthetic_root, [f"ckpt_path={path}", "kpt=16"])  # batch 2, mix 3:1, as stored
    with caplog.at_level("WARNING", logger="agpose.train"):
        check_resume(cfg)
        assert not caplog.records
        cfg.data.batch_size = 4
        cfg.data.mix_ratio = [1, 1]
        check_resume(cfg)
    assert [r.getMessage() for r in caplog.records] == [
        f"resuming {path} with data.batch_size=4 (the checkpoint's run: 2), data.mix_ratio=[1, 1] (the "
        "checkpoint's run: [3, 1]): training goes on, but not as the uninterrupted run would"
    ]


# ------------------------------------------------------------------------------------------- agpose.eval
def test_eval_bad_checkpoints(capsys, tmp_path: Path, synthetic_root: Path, damaged: dict[str, Path]) -> None:
    cfg = make_cfg(tmp_path / "none", synthetic_root, ["logger=csv"], "eval")
    with pytest.raises(SystemExit):
        run(cfg, evaluate)
    assert one_error_line(capsys.readouterr().err).startswith("ckpt_path is not given and no training run under")
    cases = {
        "truncated": "not a readable checkpoint",
        "text": "not a readable checkpoint",
        "official": "not a checkpoint of agpose.train (no 'state_dict' entry) nor of the released AG-Pose code",
    }
    for name, words in cases.items():
        path = damaged[name]
        message = fails(capsys, tmp_path / name, synthetic_root, [f"ckpt_path={path}", "logger=csv"], evaluate, "eval")
        assert message.startswith(f"ckpt_path={path}: {words}"), message


def test_read_checkpoint_of_another_lightning_program(tmp_path: Path) -> None:
    path = tmp_path / "other.ckpt"
    torch.save({"state_dict": {"encoder.weight": torch.zeros(2)}, "epoch": 3}, path)
    with pytest.raises(CheckpointError, match=r"holds no agpose.train weights \(no 'net\.\*' keys\)"):
        read_checkpoint(path)


# ----------------------------------------------------------------------------------- the real command line
def test_cli_train_and_eval(tmp_path: Path, synthetic_root: Path, damaged: dict[str, Path]) -> None:
    proc = cli(
        ["agpose.train", "kpt=0", f"data.root={synthetic_root}", "logger=csv", f"hydra.run.dir={tmp_path / 'a'}"],
        tmp_path,
    )
    assert proc.returncode == 2 and one_error_line(proc.stderr) == "kpt=0: must be >= 1 (e.g. kpt=96)"
    assert "job failed: kpt=0: must be >= 1" in (tmp_path / "a" / "train.log").read_text()  # the log holds it too
    proc = cli(
        [
            "agpose.eval",
            f"ckpt_path={damaged['truncated']}",
            f"data.root={synthetic_root}",
            f"hydra.run.dir={tmp_path / 'b'}",
        ],
        tmp_path,
    )
    assert proc.returncode == 2
    assert one_error_line(proc.stderr).startswith(f"ckpt_path={damaged['truncated']}: not a readable checkpoint")
    # a path with "=" (Lightning's names: epoch=3-step=300.ckpt) reaches the reader as typed, not Hydra's grammar
    named = tmp_path / "snapshots" / "epoch=3-step=300.ckpt"
    named.parent.mkdir()
    named.write_bytes(damaged["truncated"].read_bytes())
    proc = cli(["agpose.eval", f"ckpt_path={named}", f"hydra.run.dir={tmp_path / 'run=c'}"], tmp_path)
    assert proc.returncode == 2 and one_error_line(proc.stderr).startswith(
        f"ckpt_path={named}: not a readable checkpoint"
    )
    assert (tmp_path / "run=c" / "eval.log").is_file()
    proc = cli(["agpose.train", "model/gafa=lcoal"], tmp_path)  # a group option that does not exist
    assert proc.returncode == 2 and one_error_line(proc.stderr) == (
        f"model/gafa=lcoal: model/gafa has no option 'lcoal'; choose one of {', '.join(options('model/gafa'))} "
        "(the files of conf/model/gafa/)"
    )
    proc = cli(["agpose.train", "-m", "model/gafa=full,lcoal"], tmp_path)  # every value of a sweep is checked
    assert proc.returncode == 2 and "has no option 'lcoal'" in one_error_line(proc.stderr)
    proc = cli(["agpose.train", "trainer.max_step=20"], tmp_path)  # a key that does not exist: the keys near it
    assert proc.returncode == 2 and one_error_line(proc.stderr) == (
        "trainer.max_step=20: the config has no key trainer.max_step; did you mean trainer.max_steps or "
        "trainer.max_epochs?"
    )
    proc = cli(["agpose.train", "kpt=1", f"data.root={synthetic_root}"], tmp_path)  # passes kpt >= 1, not L_div
    assert proc.returncode == 2 and one_error_line(proc.stderr).startswith(
        "kpt=1: loss.terms.div needs at least 2 keypoints; use kpt>=2 (the paper: 96) or switch it off"
    )
    typo = synthetic_root.parent / "synthetc"
    proc = cli(["agpose.train", f"data.root={typo}"], tmp_path)  # a mistyped root is not filled with new data
    assert proc.returncode == 2 and one_error_line(proc.stderr).startswith(f"data.root={typo}: no synthetic data")
    assert not typo.exists()


# ----------------------------------------------------------------------------------------- agpose.predict
def predict(capsys, args: list[str]) -> tuple[int, str]:
    from agpose.predict import main

    try:
        code = main(args)
    except SystemExit as exc:  # argparse
        code = exc.code
    err = capsys.readouterr().err
    return code, err


def test_predict_bad_input(
    capsys, tmp_path: Path, synthetic_root: Path, checkpoint: Path, damaged: dict[str, Path]
) -> None:
    frame = {k: str(synthetic_root / f"{FRAME}_{k}.png") for k in ("color", "depth", "mask")}
    good = ["--color", frame["color"], "--depth", frame["depth"], "--mask", frame["mask"], "--instance", "1=mug"]

    code, err = predict(capsys, [str(damaged["truncated"]), *good])
    assert code == 2 and one_error_line(err).startswith(f"{damaged['truncated']}: not a readable checkpoint")
    code, err = predict(capsys, [str(checkpoint), *good[:1], str(tmp_path / "none.png"), *good[2:]])
    assert (
        code == 2
        and one_error_line(err)
        == f"missing colour image: {tmp_path / 'none.png'} (check the file given on the command line)"
    )
    code, err = predict(capsys, [str(checkpoint), *good[:-1], "1=cat"])
    assert code == 2 and "argument --instance: unknown class 'cat' in '1=cat'" in err
    assert "1 bottle, 2 bowl, 3 camera, 4 can, 5 laptop, 6 mug" in err
    code, err = predict(capsys, [str(checkpoint), *good, "--intrinsics", "600,600,320"])
    assert code == 2 and "argument --intrinsics: expected real, camera or fx,fy,cx,cy" in err
    code, err = predict(capsys, [str(checkpoint), *good[:-1], "77=mug"])
    assert code == 2 and one_error_line(err).startswith(f"{frame['mask']}: no pixel has the mask value(s) [77]")
    out = tmp_path / "poses.json"
    out.write_text("my earlier poses\n")
    code, err = predict(capsys, [str(checkpoint), *good, "--out", str(out)])
    assert (
        code == 2 and f"--out {out} exists: choose a new file name" in err and out.read_text() == "my earlier poses\n"
    )


# ----------------------------------------------------------------------------------------- agpose.metrics
def metrics_cli(capsys, path: Path) -> tuple[int, str]:
    from agpose.metrics.__main__ import main

    code = main([str(path)])
    captured = capsys.readouterr()
    assert not captured.out or code == 0, "an error goes to stderr"
    return code, captured.err


def test_metrics_folder_of_another_tool(capsys, tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    code, out = metrics_cli(capsys, empty)
    assert code == 2 and f"no results*.pkl in {empty}" in out
    peer = tmp_path / "peer"
    peer.mkdir()
    with open(peer / "results_0.pkl", "wb") as f:  # poses under other names, no scores
        pickle.dump(
            {
                "gt_class_ids": np.array([1]),
                "gt_RTs": np.eye(4)[None],
                "gt_scales": np.ones((1, 3)),
                "pred_class_ids": np.array([1]),
                "pred_poses": np.eye(4)[None],
            },
            f,
        )
    code, out = metrics_cli(capsys, peer)
    assert code == 2
    text = " ".join(out.split())  # Rich wraps long lines
    assert f"{peer / 'results_0.pkl'}: not a NOCS result, it lacks pred_RTs, pred_scales, pred_scores" in text
    assert "convert the other tool's output to it" in text
    (peer / "results_0.pkl").write_bytes(b"\x80\x04\x95")  # truncated
    code, out = metrics_cli(capsys, peer)
    assert code == 2 and "not a readable pickle" in " ".join(out.split()) and "results_0.pkl" in out


# ------------------------------------------------------------------------------ agpose.data.prepare / synthetic
def test_prepare_wrong_layout_lists_each_missing_item(capsys, tmp_path: Path) -> None:
    from agpose.data.prepare import main

    (tmp_path / "NOCS").mkdir()
    assert main([str(tmp_path), "--dataset", "real275"]) == 1
    out = capsys.readouterr().out
    assert re.search(r"\[MISSING\] REAL training list\s+" + re.escape(str(tmp_path / "real" / "train_list.txt")), out)
    assert "fix:" in out and out.rstrip().endswith("NOT ready: fix the MISSING items above")


def test_prepare_and_synthetic_refuse_a_users_folder(capsys, tmp_path: Path) -> None:
    from agpose.data import prepare, synthetic

    (tmp_path / "notes.txt").write_text("mine\n")
    assert prepare.main([str(tmp_path), "--generate"]) == 2
    assert one_error_line(capsys.readouterr().err).startswith(f"refusing to write synthetic data into {tmp_path}")
    assert synthetic.main([str(tmp_path), "--no-progress"]) == 2
    assert one_error_line(capsys.readouterr().err).startswith(f"refusing to write synthetic data into {tmp_path}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
