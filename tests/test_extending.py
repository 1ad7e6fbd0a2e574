"""docs/extending.md as a user follows it: its code blocks are ``tests/my_ablations.py``; a GAFA variant
and a keypoint detector are one class and one YAML file each, a loss term one function switched on from the
command line, a dataset one YAML file."""

from __future__ import annotations

import inspect
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra.utils import instantiate

import my_ablations
from agpose.config import CONFIG_DIR
from agpose.models.gafa import GAFA, FullBlock
from agpose.models.layers import count_parameters
from test_train import FAST, make_cfg

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "extending.md"


def blocks(kind: str) -> list[str]:
    return re.findall(rf"```{kind}\n(.*?)```", GUIDE.read_text(), flags=re.S)


def test_the_guide_shows_the_examples_code() -> None:
    """Each Python block is the suite's code with the imports it needs (so that it runs pasted as it is)."""
    source = inspect.getsource(my_ablations)
    python = blocks("python")
    assert len(python) == 3
    for block in python:
        imports = [line for line in block.splitlines() if line.startswith(("import ", "from "))]
        body = block.split("\n\n\n", 1)[1] if imports else block
        assert imports and all(line in source.splitlines() for line in imports), block[:80]
        assert body in source, body[:80]
        namespace: dict = {}
        exec(compile(block, "<guide block>", "exec"), namespace)  # the block on its own: imports and definitions
    assert yaml_files() == [
        "conf/model/gafa/mean_neighbours.yaml",
        "conf/model/detector/point_score.yaml",
        "conf/data/camera_to_real.yaml",
    ]


def conf_with_the_guides_file(tmp_path: Path, name: str) -> Path:
    """A copy of conf/ with the guide's YAML block for ``name`` added (no other file changed)."""
    conf = tmp_path / "conf"
    shutil.copytree(CONFIG_DIR, conf)
    path = conf / name.removeprefix("conf/")
    block = dict(zip(yaml_files(), blocks("yaml")))[name]
    # absent, or the guide's own file (a user who followed the guide has it): the test adds nothing else
    assert not path.exists() or path.read_text() == block, f"{name} exists and is not the guide's"
    path.write_text(block)
    return conf


def yaml_files() -> list[str]:
    """The file each YAML block of the guide goes to: named on the line before the block."""
    return re.findall(r"`(conf/[^`]+\.yaml)`:\n\n```yaml\n", GUIDE.read_text())


@pytest.mark.slow
def test_a_gafa_variant_is_one_class_and_one_yaml(tmp_path: Path, synthetic_root: Path) -> None:
    """The guide's YAML, added to a copy of conf/ (no other file changed), trains as ``model/gafa=mean_neighbours``
    and builds the guide's class, parameter-matched to ``full`` as Table 6's rows are."""
    conf = conf_with_the_guides_file(tmp_path, "conf/model/gafa/mean_neighbours.yaml")
    cfg = make_cfg(tmp_path, synthetic_root, ["model/gafa=mean_neighbours", "kpt=16"], config_dir=str(conf))
    gafa = instantiate(cfg.model.net.gafa)
    assert [type(b) for b in gafa.blocks] == [my_ablations.MeanNeighbourBlock]
    full = count_parameters(GAFA(FullBlock, gafa.dim, gafa.K))
    assert abs(count_parameters(gafa) - full) / full < 0.02
    cfg = make_cfg(tmp_path / "run", synthetic_root, ["model/gafa=mean_neighbours", "kpt=16",
                   "trainer.fast_dev_run=true"], config_dir=str(conf))  # fmt: skip
    from agpose.runner import run
    from agpose.train import train

    assert "mean/5deg2cm" in run(cfg, train)


@pytest.mark.slow
def test_a_loss_term_is_one_function_switched_on_from_the_command_line(tmp_path: Path, synthetic_root: Path) -> None:
    """The guide's command, run in a fresh folder that holds the guide's blocks pasted into ``my_ablations.py``
    (nothing of the suite on the import path), trains with its function as ``loss_spread`` beside the others."""
    (command,) = [line for block in blocks("bash") for line in block.splitlines() if line.startswith("python")]
    argv = shlex.split(command)
    extra = [f"data.root={synthetic_root}", *FAST, "kpt=16", "logger=csv", "trainer.max_steps=2",
             "trainer.max_epochs=1", "data.num_mini_batch_per_epoch=2", "trainer.log_every_n_steps=1", "test=false",
             "data.val_max_frames=1"]  # fmt: skip
    (tmp_path / "my_ablations.py").write_text("\n\n".join(blocks("python")))  # the user's file, as pasted
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run(
        [sys.executable, *argv[1:], *extra], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (csv,) = (tmp_path / "logs").rglob("metrics.csv")
    header = csv.read_text().splitlines()[0].split(",")
    assert {"train/loss_spread", "train/loss_cd", "train/loss_div", "train/loss"} <= set(header)


@pytest.mark.slow
def test_a_keypoint_detector_is_one_class_and_one_yaml(tmp_path: Path, synthetic_root: Path) -> None:
    """The guide's YAML builds the guide's detector, which keeps the detector contract, and trains."""
    conf = conf_with_the_guides_file(tmp_path, "conf/model/detector/point_score.yaml")
    cfg = make_cfg(tmp_path, synthetic_root, ["model/detector=point_score", "kpt=16"], config_dir=str(conf))
    net = instantiate(cfg.model.net)
    assert type(net.detector) is my_ablations.PointScoreDetector and net.detector.kpt == 16
    batch = {"pts": torch.randn(2, 512, 3) * 0.05, "rgb": torch.randn(2, 3, 32, 32),
             "choose": torch.randint(0, 32 * 32, (2, 512)), "category": torch.tensor([0, 4])}  # fmt: skip
    out = net(batch)
    torch.testing.assert_close(out["heatmap"].sum(-1), torch.ones(2, 16))
    assert out["keypoints"].shape == (2, 16, 3)
    cfg = make_cfg(tmp_path / "run", synthetic_root, ["model/detector=point_score", "kpt=16",
                   "trainer.fast_dev_run=true"], config_dir=str(conf))  # fmt: skip
    from agpose.runner import run
    from agpose.train import train

    assert "mean/5deg2cm" in run(cfg, train)


@pytest.mark.slow
def test_a_dataset_is_one_yaml(tmp_path: Path, synthetic_root: Path) -> None:
    """The guide's YAML, added to a copy of conf/ (no other file changed): the data module trains on the CAMERA
    frames alone and tests on REAL275, a run trains on it, and the tables report it as REAL275."""
    from agpose.runner import run
    from agpose.train import train

    conf = conf_with_the_guides_file(tmp_path, "conf/data/camera_to_real.yaml")
    cfg = make_cfg(tmp_path / "run", synthetic_root, ["data=camera_to_real", "kpt=16", "trainer.fast_dev_run=true"],
                   config_dir=str(conf))  # fmt: skip
    data = instantiate(cfg.data)
    data.setup()
    assert [d.source for d in data.train_set.datasets] == ["camera"] and data.test_set.split == "REAL275"
    assert "mean/5deg2cm" in run(cfg, train)
    record = json.loads((tmp_path / "run" / "run" / "metrics.json").read_text())
    assert (record["dataset"], record["benchmark"]) == ("camera_to_real", "REAL275")  # what agpose.tables reads
