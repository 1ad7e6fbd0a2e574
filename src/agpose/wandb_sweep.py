"""A wandb grid sweep of an experiment file, made from its grid: ``python -m agpose.wandb_sweep EXPERIMENT``.

    python -m agpose.wandb_sweep ablate_gafa data=camera_real --out sweeps/wandb/table6_gafa.yaml
    wandb sweep sweeps/wandb/table6_gafa.yaml     # creates the sweep, prints <entity>/agpose/<sweep id>
    wandb agent <entity>/agpose/<sweep id>         # one agent per GPU, from the repo root
    python -m agpose.tables logs/ablate_gafa/wandb/<sweep id>

The grid is ``hydra.sweeper.params`` of ``conf/experiment/EXPERIMENT.yaml``, read when the file is made, so a
value added to the experiment's grid is in the next sweep file with nothing else to edit; an experiment with no
grid is one run, whose one parameter (wandb needs one) is the seed at ``conf/train.yaml``'s value. The overrides
after the name (e.g. ``data=camera_real``) go into every run's command. Each run is ``python -m agpose.train
experiment=EXPERIMENT OVERRIDES <its cell>`` streaming to wandb (``logger.wandb.offline=false``), with its
Hydra run folder at ``logs/<task_name>/wandb/<sweep id>/<run id>``: the whole sweep is one folder for
``agpose.tables``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import yaml
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException
from omegaconf.errors import OmegaConfBaseException

from agpose.config import compose, options

__all__ = ["sweep_grid", "wandb_sweep", "main"]

#: What every sweep reports and maximises (what ``agpose.train`` returns to a Hydra sweeper).
METRIC = {"name": "test/mean/5deg2cm", "goal": "maximize"}
RUN_DIR = "hydra.run.dir=logs/${task_name}/wandb/${oc.env:WANDB_SWEEP_ID}/${oc.env:WANDB_RUN_ID}"


def sweep_grid(params: Any) -> dict[str, list[Any]]:
    """``hydra.sweeper.params`` (``{key: "a,b,c"}``) as ``{key: [a, b, c]}``, each value typed as Hydra types it."""
    parser = OverridesParser.create()
    grid: dict[str, list[Any]] = {}
    for key, value in (params or {}).items():
        override = parser.parse_override(f"{key}={value}")
        grid[str(key)] = list(override.sweep_iterator()) if override.is_sweep_override() else [override.value()]
    return grid


def wandb_sweep(experiment: str, overrides: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """The wandb sweep config (a grid) of ``conf/experiment/<experiment>.yaml``, its runs given ``overrides``."""
    if experiment not in options("experiment"):
        raise ValueError(f"no experiment {experiment!r}; choose one of {', '.join(options('experiment'))}")
    cfg = compose("train", [f"experiment={experiment}", *overrides], hydra_node=True)
    grid = sweep_grid(cfg.hydra.sweeper.get("params")) or {"seed": [int(cfg.seed)]}
    return {
        "program": "src/agpose/train.py",  # informational: the command runs the module
        "project": "agpose",
        "name": f"{cfg.get('experiment_table') or 'run'}_{experiment}",
        "method": "grid",
        "metric": dict(METRIC),
        "parameters": {key: {"values": values} for key, values in grid.items()},
        "command": [
            "${env}", "python", "-m", "agpose.train", f"experiment={experiment}", *overrides,
            "logger.wandb.offline=false", RUN_DIR, "${args_no_hyphens}",
        ],
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("experiment", help="a file of conf/experiment/ (without .yaml), e.g. ablate_gafa")
    p.add_argument("overrides", nargs="*", help="overrides every run gets, e.g. data=camera_real")
    p.add_argument("--out", type=Path, default=None, help="write the sweep file here (default: print it)")
    a = p.parse_args(argv)
    try:
        doc = wandb_sweep(a.experiment, a.overrides)
    except (ValueError, HydraException, OmegaConfBaseException) as err:  # a bad name or override: one line
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    head = (
        f"# wandb grid sweep of conf/experiment/{a.experiment}.yaml, made by: python -m agpose.wandb_sweep "
        f"{' '.join([a.experiment, *a.overrides])}\n# wandb sweep FILE; wandb agent <entity>/agpose/<sweep id>; "
        f"python -m agpose.tables logs/{a.experiment}/wandb/<sweep id>\n"
    )
    text = head + yaml.safe_dump(doc, sort_keys=False)
    if a.out is None:
        print(text, end="")
        return 0
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(f"wrote {a.out}: {doc['name']}, {len(doc['parameters'])} swept key(s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
