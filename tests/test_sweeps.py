"""The sweeps of sweeps/: one entry per paper table. Every cell of every grid composes with each launcher
(basic, joblib, SLURM), the wandb sweep files' grids equal the experiment files' grids, and one sweep runs
end to end through the submitit launcher (its local executor) into a table."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf, open_dict

from agpose.checks import check_config
from agpose.cli import CONFIG_DIR
from agpose.paper_results import paper_table
from agpose.wandb_sweep import sweep_grid, wandb_sweep

REPO = Path(__file__).resolve().parents[1]
SWEEPS = REPO / "sweeps"
FAST = [
    "data.batch_size=2",
    "data.num_workers=0",
    "data.image_size=32",
    "data.val_max_frames=2",
    "trainer.accelerator=cpu",
]

#: sweep entry -> (experiment, paper table)
TABLES = {
    "table1_real275": ("real275", "table1"),
    "table2_camera25": ("camera25", "table2"),
    "table3_detector": ("ablate_detector", "table3"),
    "table4_kpt": ("ablate_kpt", "table4"),
    "table5_loss": ("ablate_loss", "table5"),
    "table6_gafa": ("ablate_gafa", "table6"),
    "table7_k": ("ablate_k", "table7"),
}
#: launcher option -> the plugin module it needs (None: built in)
LAUNCHERS = {
    "basic": None,
    "joblib": "hydra_plugins.hydra_joblib_launcher",
    "slurm": "hydra_plugins.hydra_submitit_launcher",
}


def compose_cfg(overrides: list[str], tmp_path: Path | None = None) -> DictConfig:
    """Compose conf/train.yaml as `python -m agpose.train OVERRIDES` would, with the Hydra node."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=CONFIG_DIR):
        cfg = compose(config_name="train", return_hydra_config=True, overrides=overrides)
    if tmp_path is not None:
        with open_dict(cfg):
            cfg.paths.root_dir = str(tmp_path)
            cfg.paths.output_dir = str(tmp_path / "run")
            cfg.hydra.runtime.output_dir = str(tmp_path / "run")
            cfg.hydra.job.num = 0
    HydraConfig().set_config(cfg)
    return cfg


def experiment_grid(experiment: str) -> dict[str, list[Any]]:
    return sweep_grid(compose_cfg([f"experiment={experiment}"]).hydra.sweeper.params)


def wandb_grid(doc: dict[str, Any]) -> dict[str, list[Any]]:
    return {k: list(v["values"]) if "values" in v else [v["value"]] for k, v in doc["parameters"].items()}


def cells() -> list[tuple[str, str, list[str]]]:
    """(sweep, experiment, grid overrides) for every cell of every table."""
    out = []
    for name, (experiment, _) in TABLES.items():
        grid = experiment_grid(experiment)
        if not grid:
            out.append((name, experiment, []))
        for key, values in grid.items():
            out += [(name, experiment, [f"{key}={v}"]) for v in values]
    return out


CELLS = cells()


def need(launcher: str) -> None:
    if LAUNCHERS[launcher] is not None:
        pytest.importorskip(LAUNCHERS[launcher], reason='the launcher plugins: pip install -e ".[launchers]"')


# ------------------------------------------------------------------------------------------ the entries
def test_one_entry_per_table() -> None:
    pages = {p.stem for p in SWEEPS.glob("table*.md")}
    assert pages == set(TABLES)
    index = (SWEEPS / "README.md").read_text()
    for name, (experiment, table) in TABLES.items():
        page = (SWEEPS / f"{name}.md").read_text()
        assert f"Table {table.removeprefix('table')}" in page.splitlines()[0]
        for needle in (
            f"python -m agpose.train experiment={experiment}",
            "hydra/launcher=joblib hydra.launcher.n_jobs=",
            "hydra/launcher=slurm",
            f"python -m agpose.wandb_sweep {experiment}",
            f"--out sweeps/wandb/{name}.yaml",
            f"wandb sweep sweeps/wandb/{name}.yaml",
            "wandb agent",
            f"python -m agpose.tables logs/{experiment}/",
        ):
            assert needle in page, (name, needle)
        assert f"({name}.md)" in index and f"`python -m agpose.wandb_sweep {experiment}`" in index
        # the grids the prose names (the paper's rows) are in the experiment file's grid, which may hold more
        grid = {k: {str(v) for v in values} for k, values in experiment_grid(experiment).items()}
        for text in (page, next(line for line in index.splitlines() if f"({name}.md)" in line)):
            for key, values in re.findall(r"`([\w/]+): ([\w,]+)`", text):
                assert set(values.split(",")) <= grid[key], (name, key, values)


def test_cells_cover_every_grid() -> None:
    """One cell per value of every grid (read from the experiment files), and every row of the paper's ablation
    tables is a value of its grid (a value added to a grid is a cell more, tested unasked)."""
    grids = {name: experiment_grid(experiment) for name, (experiment, _) in TABLES.items()}
    assert len(CELLS) == sum(max(1, sum(len(v) for v in grid.values())) for grid in grids.values())
    for name, (_, table) in TABLES.items():
        if not grids[name]:  # tables 1 and 2: one run, no grid
            continue
        (values,) = grids[name].values()
        paper_rows = [row.get("key") for row in paper_table(table)["rows"] if row.get("key") is not None]
        assert {str(v) for v in paper_rows} <= {str(v) for v in values}, (name, paper_rows, values)


# ------------------------------------------------------------------------------------------ composing
@pytest.mark.parametrize("launcher", list(LAUNCHERS))
@pytest.mark.parametrize("name,experiment,grid", CELLS, ids=[f"{n}[{','.join(g) or '-'}]" for n, _, g in CELLS])
def test_every_cell_composes(
    tmp_path: Path, synthetic_root: Path, monkeypatch, name: str, experiment: str, grid: list[str], launcher: str
) -> None:
    need(launcher)
    monkeypatch.delenv("SLURM_PARTITION", raising=False)
    extra = [] if launcher == "basic" else [f"hydra/launcher={launcher}"]
    cfg = compose_cfg([f"experiment={experiment}", *grid, *extra, f"data.root={synthetic_root}"], tmp_path)
    assert cfg.task_name == experiment and cfg.experiment_table == TABLES[name][1]
    assert cfg.hydra.runtime.choices["hydra/launcher"] == launcher
    for item in grid:  # the cell's value reached the config
        key, value = item.split("=")
        if "/" in key or key == "loss":
            assert cfg.hydra.runtime.choices[key] == value
        else:
            assert str(cfg[key]) == value
    resolved = OmegaConf.to_container(cfg, resolve=True)
    if any(g.startswith("kpt=") for g in grid):
        assert str(resolved["model"]["net"]["detector"]["kpt"]) == grid[0].split("=")[1]
    if any(g.startswith("K=") for g in grid):
        assert str(resolved["model"]["net"]["gafa"]["K"]) == grid[0].split("=")[1]
    check_config(cfg)  # the values pass the start-up checks (kpt, K vs the point count)
    launcher_cfg = resolved["hydra"]["launcher"]
    if launcher == "joblib":
        assert launcher_cfg["_target_"].endswith("JoblibLauncher")
    if launcher == "slurm":
        assert launcher_cfg["_target_"].endswith("SlurmLauncher")
        assert (launcher_cfg["gpus_per_node"], launcher_cfg["tasks_per_node"], launcher_cfg["nodes"]) == (1, 1, 1)
        assert launcher_cfg["partition"] == "gpu" and launcher_cfg["timeout_min"] > 0
        assert launcher_cfg["name"] == experiment
        assert launcher_cfg["submitit_folder"].startswith(str(tmp_path / "logs" / experiment / "multiruns"))


def test_slurm_partition_from_the_environment(tmp_path: Path, monkeypatch) -> None:
    need("slurm")
    monkeypatch.setenv("SLURM_PARTITION", "a100")
    cfg = compose_cfg(["experiment=ablate_kpt", "hydra/launcher=slurm", "hydra.launcher.timeout_min=10"], tmp_path)
    assert cfg.hydra.launcher.partition == "a100" and cfg.hydra.launcher.timeout_min == 10


# ------------------------------------------------------------------------------------------ wandb files
@pytest.mark.parametrize("name", list(TABLES))
def test_wandb_sweep_matches_the_experiment(tmp_path: Path, monkeypatch, name: str) -> None:
    """The page's command makes the sweep file from the experiment's grid, as typed; one agent's run composes."""
    experiment, table = TABLES[name]
    page = (SWEEPS / f"{name}.md").read_text()
    typed = next(c for c in page.split("`") if c.startswith(f"python -m agpose.wandb_sweep {experiment}"))
    out = tmp_path / "sweeps" / "wandb" / f"{name}.yaml"
    proc = subprocess.run([sys.executable, *typed.split()[1:]], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    doc = yaml.safe_load(out.read_text())
    overrides = typed.split()[4:-2]
    assert doc == wandb_sweep(experiment, overrides)
    assert doc["method"] == "grid" and doc["project"] == "agpose" and doc["name"] == f"{table}_{experiment}"
    grid = wandb_grid(doc)
    expected = experiment_grid(experiment)
    if expected:
        assert grid == expected
    else:  # a single run: wandb needs one parameter, the seed, at train.yaml's default
        assert grid == {"seed": [compose_cfg([]).seed]}
    command = doc["command"]
    assert command[:4] == ["${env}", "python", "-m", "agpose.train"] and command[-1] == "${args_no_hyphens}"
    assert f"experiment={experiment}" in command
    # what one agent runs: the fixed arguments plus one cell of args_no_hyphens
    fixed = [c for c in command[4:-1]]
    cell = [f"{k}={v[0]}" for k, v in grid.items()]
    monkeypatch.setenv("WANDB_SWEEP_ID", "sweep123")
    monkeypatch.setenv("WANDB_RUN_ID", "run456")
    cfg = compose_cfg([*fixed, *cell], tmp_path)
    assert cfg.task_name == experiment and cfg.logger.wandb.offline is False
    assert Path(cfg.hydra.run.dir) == Path("logs") / experiment / "wandb" / "sweep123" / "run456"
    assert doc["metric"]["name"] == "test/mean/5deg2cm"


# ------------------------------------------------------------------------------------------ one sweep, end to end
@pytest.mark.slow
def test_ablate_detector_through_submitit_local(tmp_path: Path, synthetic_root: Path) -> None:
    """`python -m agpose.train experiment=ablate_detector -m hydra/launcher=submitit_local` with fast_dev_run,
    then `python -m agpose.tables SWEEP_DIR` prints Table 3."""
    need("slurm")
    sweep = tmp_path / "sweep"
    env = {**os.environ, "HYDRA_FULL_ERROR": "1", "WANDB_MODE": "offline"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "agpose.train",
            "experiment=ablate_detector",
            "-m",
            "hydra/launcher=submitit_local",
            "trainer.fast_dev_run=true",
            "kpt=16",
            f"data.root={synthetic_root}",
            *FAST,
            f"hydra.sweep.dir={sweep}",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    assert (sweep / ".submitit").is_dir()  # it went through submitit
    detectors = {}
    for job in ("0", "1"):
        record = json.loads((sweep / job / "metrics.json").read_text())
        assert record["status"] == "completed" and record["table"] == "table3", record.get("error")
        overrides = yaml.safe_load((sweep / job / ".hydra" / "overrides.yaml").read_text())
        detectors[job] = [o for o in overrides if o.startswith("model/detector=")][0].split("=")[1]
    assert sorted(detectors.values()) == ["fps", "iakd"]
    table = subprocess.run(
        [sys.executable, "-m", "agpose.tables", str(sweep)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert table.returncode == 0, table.stderr
    assert table.stdout.startswith("### Table 3")
    rows = [line for line in table.stdout.splitlines() if line.startswith(("| IAKD |", "| FPS |"))]
    assert len(rows) == 2 and all(row.split("|")[2].strip() == "1" for row in rows)  # one completed run each
    assert (sweep / "table3.md").is_file() and (sweep / "table3.csv").is_file()


def test_wandb_sweep_refuses_an_unknown_experiment(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "agpose.wandb_sweep", "ablate_nope"], cwd=tmp_path, capture_output=True, text=True
    )
    assert proc.returncode == 2 and proc.stderr.startswith("error: no experiment 'ablate_nope'; choose one of")
    assert len(proc.stderr.splitlines()) == 1 and not proc.stdout
