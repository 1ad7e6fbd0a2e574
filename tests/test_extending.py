"""docs/extending.md as a user follows it: its code blocks are ``tests/extending_examples.py``, a GAFA variant
is one class and one YAML file, a loss term one function switched on from the command line."""

from __future__ import annotations

import inspect
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from hydra.utils import instantiate

import extending_examples
from agpose.config import CONFIG_DIR
from agpose.models.gafa import GAFA, FullBlock
from agpose.models.layers import count_parameters
from test_train import FAST, make_cfg, probe_env

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "extending.md"


def blocks(kind: str) -> list[str]:
    return re.findall(rf"```{kind}\n(.*?)```", GUIDE.read_text(), flags=re.S)


def test_the_guide_shows_the_examples_code() -> None:
    source = inspect.getsource(extending_examples)
    python = blocks("python")
    assert len(python) == 2
    for block in python:
        assert block in source, block[:80]
    assert yaml_files() == ["conf/model/gafa/mean_neighbours.yaml"]


def yaml_files() -> list[str]:
    """The file each YAML block of the guide goes to: named on the line before the block."""
    return re.findall(r"`(conf/[^`]+\.yaml)`:\n\n```yaml\n", GUIDE.read_text())


@pytest.mark.slow
def test_a_gafa_variant_is_one_class_and_one_yaml(tmp_path: Path, synthetic_root: Path) -> None:
    """The guide's YAML, added to a copy of conf/ (no other file changed), trains as ``model/gafa=mean_neighbours``
    and builds the guide's class, parameter-matched to ``full`` as Table 6's rows are."""
    conf = tmp_path / "conf"
    shutil.copytree(CONFIG_DIR, conf)
    (yaml_block,), (name,) = blocks("yaml"), yaml_files()
    path = conf / name.removeprefix("conf/")
    assert not path.exists()
    path.write_text(yaml_block)
    cfg = make_cfg(tmp_path, synthetic_root, ["model/gafa=mean_neighbours", "kpt=16"], config_dir=str(conf))
    gafa = instantiate(cfg.model.net.gafa)
    assert [type(b) for b in gafa.blocks] == [extending_examples.MeanNeighbourBlock]
    full = count_parameters(GAFA(FullBlock, gafa.dim, gafa.K))
    assert abs(count_parameters(gafa) - full) / full < 0.02
    cfg = make_cfg(tmp_path / "run", synthetic_root, ["model/gafa=mean_neighbours", "kpt=16",
                   "trainer.fast_dev_run=true"], config_dir=str(conf))  # fmt: skip
    from agpose.runner import run
    from agpose.train import train

    assert "mean/5deg2cm" in run(cfg, train)


@pytest.mark.slow
def test_a_loss_term_is_one_function_switched_on_from_the_command_line(tmp_path: Path, synthetic_root: Path) -> None:
    """The guide's command trains with the guide's function as ``loss_spread`` beside the other terms."""
    (command,) = [line for block in blocks("bash") for line in block.splitlines() if line.startswith("python")]
    argv = shlex.split(command)
    extra = [f"data.root={synthetic_root}", *FAST, "kpt=16", "logger=csv", "trainer.max_steps=2",
             "trainer.max_epochs=1", "data.num_mini_batch_per_epoch=2", "trainer.log_every_n_steps=1", "test=false",
             "data.val_max_frames=1"]  # fmt: skip
    proc = subprocess.run(
        [sys.executable, *argv[1:], *extra], cwd=tmp_path, env=probe_env(), capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (csv,) = (tmp_path / "logs").rglob("metrics.csv")
    header = csv.read_text().splitlines()[0].split(",")
    assert {"train/loss_spread", "train/loss_cd", "train/loss_div", "train/loss"} <= set(header)
