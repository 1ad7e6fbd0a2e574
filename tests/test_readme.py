"""The README's commands stay true: every `python -m agpose.train/eval ...` line composes with the configs
(tests/test_commands.py runs them), and every other `python -m agpose.*` command exists."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser

from agpose.cli import CONFIG_DIR, first_value, hoist_multirun_flag, resume_argv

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
    assert any("experiment=ablate_kpt" in c for c in HYDRA_COMMANDS)
    assert {"agpose.tables", "agpose.metrics", "agpose.data.prepare", "agpose.data.synthetic"} <= set(OTHER_MODULES)


@pytest.mark.parametrize("command", HYDRA_COMMANDS)
def test_readme_hydra_command_composes(command: str, tmp_path: Path) -> None:
    """Each command composes as the CLI would compose it (``resume=`` expanded, a sweep by its first value);
    tests/test_commands.py runs the short ones."""
    # placeholders of the README: a run folder with its overrides and last.ckpt, a real data root
    run = tmp_path / "run"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "overrides.yaml").write_text("- kpt=32\n")
    (run / "checkpoints").mkdir()
    (run / "checkpoints" / "last.ckpt").write_bytes(b"")
    command = command.replace("logs/train/runs/<time>/checkpoints/last.ckpt", str(run / "checkpoints" / "last.ckpt"))
    command = command.replace("logs/train/runs/<time>", str(run)).replace("<run dir>", str(run))
    command = command.replace("/path/to/data", str(tmp_path))
    args = resume_argv(hoist_multirun_flag(shlex.split(command)[3:]))
    multirun = bool(args) and args[0] in ("-m", "--multirun")
    parsed = OverridesParser.create().parse_overrides([a for a in args if a not in ("-m", "--multirun")])
    name = "eval" if command.split()[2] == "agpose.eval" else "train"
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=CONFIG_DIR):
        cfg = compose(config_name=name, overrides=[first_value(o) for o in parsed], return_hydra_config=True)
    assert cfg.model.net._target_ == "agpose.models.AGPose"
    if "resume=" in command:
        assert cfg.kpt == 32 and cfg.ckpt_path == str(run / "checkpoints" / "last.ckpt")
        assert cfg.hydra.run.dir == str(run)
    if multirun:  # the sweep grid comes from the experiment file, or the command
        assert cfg.hydra.sweeper.params or any(o.is_sweep_override() for o in parsed)


@pytest.mark.parametrize("module", OTHER_MODULES)
def test_readme_module_commands_exist(module: str) -> None:
    proc = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "usage" in proc.stdout.lower()


def test_ci_runs_the_readme_test_command() -> None:
    """`.ci/run` runs exactly the Quick start's test command (with the pinned versions of constraints.txt)."""
    quick = README.read_text().split("## Quick start", 1)[1].split("\n## ", 1)[0]
    commands = [line for line in quick.splitlines() if line.startswith("pip install ")]
    assert len(commands) == 2, commands
    ci = (README.parent / ".ci" / "run").read_text().splitlines()
    assert commands[1] in ci, (commands[1], ci)
    assert "-c constraints.txt" in commands[1] and (README.parent / "constraints.txt").is_file()


def test_readme_stays_a_users_page() -> None:
    """What a user does, not the measurement history: those live in sweeps/results/ and benchmarks/, which
    the README links. (It was 30 KB with dated measurements inline.)"""
    text = README.read_text()
    assert len(text.encode()) < 20_000
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", text), (
        "a dated measurement: move it to sweeps/results/ or benchmarks/"
    )
    assert "sweeps/results/" in text and "benchmarks/README.md" in text
    assert "**`experiment=NAME`** picks a file of `conf/experiment/`" in text


def test_readme_options_exist() -> None:
    """Every option the README's config table names is a file of its group: the listing can fall behind a new
    option (the files of ``conf/<group>/`` are the full list), never name one that is not there."""
    from agpose.config import options

    text = README.read_text()
    section = text[text.index("## How the configs compose") : text.index("**`experiment=NAME`**")]
    rows = re.findall(r"^\| `([\w/]+)` \| (.*) \|$", section, flags=re.M)
    assert len(rows) >= 10, rows
    for group, listed in rows:
        names = re.findall(r"`([\w/]+)`", listed)
        assert names and set(names) <= set(options(group)), (group, set(names) - set(options(group)))
