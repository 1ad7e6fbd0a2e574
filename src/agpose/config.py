"""The Hydra configuration under ``conf/``: where it is, and how Python code composes it without a command line.

``conf/`` is the one definition of every network preset (``conf/model/``), loss set (``conf/loss/``), dataset
and recipe. :func:`compose` gives the same config that ``python -m agpose.train OVERRIDES`` would run, and
:func:`instantiate_preset` builds one of its nodes, so ``AGPose.from_preset`` and ``LossSet.from_preset``
build exactly what training builds.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import hydra
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.errors import HydraException, InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "conf")


#: ``experiment=NAME`` also typed ``+experiment=NAME`` (the form of the docs before ``conf/train.yaml`` had an
#: ``experiment: null`` slot, which Hydra refuses to add to)
EXPERIMENT_ADDED = "+experiment="


def plain_experiment(overrides: Sequence[str]) -> list[str]:
    """``overrides`` with ``+experiment=NAME`` written ``experiment=NAME`` (``conf/train.yaml`` has the slot)."""
    return [o[1:] if o.startswith(EXPERIMENT_ADDED) else o for o in overrides]


def compose(config_name: str = "train", overrides: Sequence[str] = (), hydra_node: bool = False) -> DictConfig:
    """The composed config ``config_name`` (``train`` or ``eval``) with command-line style ``overrides``;
    ``hydra_node``: with its ``hydra`` node (e.g. an experiment's ``hydra.sweeper.params``).

    Inside a running Hydra app (``agpose.train``) its own initialised search path is used, so this never
    clears the app's state.
    """
    kwargs: dict[str, Any] = {
        "config_name": config_name,
        "overrides": plain_experiment(overrides) if config_name == "train" else list(overrides),
        "return_hydra_config": hydra_node,
    }
    if GlobalHydra.instance().is_initialized():
        return hydra.compose(**kwargs)
    with initialize_config_dir(version_base="1.3", config_dir=CONFIG_DIR):
        return hydra.compose(**kwargs)


def options(group: str, config_dir: str = CONFIG_DIR) -> list[str]:
    """The options of a config group (``model``, ``loss``, ...): the YAML files of ``conf/<group>/``; the one
    list of them that the CLI's errors, the presets and the tests read."""
    return sorted(p.stem for p in (Path(config_dir) / group).glob("*.yaml"))


def instantiate_preset(group: str, name: str, node: str, overrides: Sequence[str] = ()) -> Any:
    """Instantiate ``node`` (a dotted key such as ``model.net``) of the train config with ``group=name``.

    ``overrides`` are command-line overrides (``kpt=16``, ``model/detector=fps``, ``loss.w_div=5``).
    Raises ValueError for a name that ``conf/<group>/`` does not hold.
    """
    if name not in options(group):
        raise ValueError(f"{group}={name!r}: expected one of {options(group)} (the files of conf/{group}/)")
    try:
        cfg = compose("train", [f"{group}={name}", *overrides])
    except (HydraException, OmegaConfBaseException) as err:
        raise ValueError(f"{group}={name} with overrides {list(overrides)}: {err}") from None
    section = OmegaConf.select(cfg, node, throw_on_missing=True)
    try:
        return instantiate(section, _convert_="all")
    except InstantiationException as err:
        cause: BaseException = err
        while isinstance(cause, InstantiationException) and cause.__cause__ is not None:
            cause = cause.__cause__
        if cause is err:
            raise
        raise cause from None  # the module's own error (e.g. ValueError for kpt=0), not Hydra's wrapper
