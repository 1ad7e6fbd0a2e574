"""The README's commands stay true: every `python -m agpose.train/eval ...` line composes with the configs,
and every other `python -m agpose.*` command exists."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from agpose.cli import CONFIG_DIR, hoist_multirun_flag

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_commands() -> list[str]:
    text = README.read_text()
    blocks = re.findall(r"```bash\n(.*?)```", text, flags=re.S)
    inline = re.findall(r"`(python -m agpose[^`]*)`", text)
    lines = [line.split("#")[0].strip() for block in blocks for line in block.splitlines()]
    commands = []
    for line in lines + inline:
        for part in line.split("&&"):
            part = part.strip()
            if part.startswith("python -m agpose"):
                commands.append(part)
    return sorted(set(commands))


COMMANDS = readme_commands()
HYDRA_COMMANDS = [c for c in COMMANDS if c.split()[2] in ("agpose.train", "agpose.eval")]
OTHER_MODULES = sorted({c.split()[2] for c in COMMANDS} - {"agpose.train", "agpose.eval"})


def test_readme_has_the_commands() -> None:
    assert "python -m agpose.train" in COMMANDS
    assert any("+experiment=ablate_kpt" in c for c in HYDRA_COMMANDS)
    assert {"agpose.tables", "agpose.metrics", "agpose.data.prepare", "agpose.data.synthetic"} <= set(OTHER_MODULES)


@pytest.mark.parametrize("command", HYDRA_COMMANDS)
def test_readme_hydra_command_composes(command: str, tmp_path: Path) -> None:
    args = hoist_multirun_flag(shlex.split(command)[3:])
    multirun = bool(args) and args[0] in ("-m", "--multirun")
    overrides = [a for a in args if a not in ("-m", "--multirun")]
    # placeholders of the README: a real checkpoint path, a real data root
    overrides = [o.replace("logs/train/runs/<time>/checkpoints/last.ckpt", str(tmp_path / "last.ckpt")) for o in overrides]
    overrides = [o.replace("/path/to/data", str(tmp_path)) for o in overrides]
    name = "eval" if command.split()[2] == "agpose.eval" else "train"
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=CONFIG_DIR):
        cfg = compose(config_name=name, overrides=overrides, return_hydra_config=multirun)
    assert cfg.model.net._target_ == "agpose.models.AGPose"
    if multirun:  # the sweep grid comes from the experiment file
        assert cfg.hydra.sweeper.params


@pytest.mark.parametrize("module", OTHER_MODULES)
def test_readme_module_commands_exist(module: str) -> None:
    proc = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "usage" in proc.stdout.lower()
