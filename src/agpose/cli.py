"""The command line of ``agpose.train`` / ``agpose.eval`` before Hydra sees it.

:func:`prepare_argv` is run on ``sys.argv[1:]`` by both entry points (``resume=`` by ``agpose.train`` only):

- ``-m`` may stand anywhere (Hydra's parser wants it before the overrides);
- ``+experiment=NAME`` (the lightning-hydra-template's ``experiment=NAME`` with a ``+``, as older docs and runs'
  saved overrides write it) is read as ``experiment=NAME``: ``conf/train.yaml`` has an ``experiment: null`` slot;
- ``resume=RUN_DIR`` (or ``ckpt_path=RUN_DIR``, a folder) becomes the run's own saved overrides
  (``RUN_DIR/.hydra/overrides.yaml``) plus ``ckpt_path=RUN_DIR/checkpoints/last.ckpt`` and
  ``hydra.run.dir=RUN_DIR``: the run goes on in its folder, and overrides typed after it still apply;
- a path that Hydra's grammar rejects unquoted (``ckpt_path=.../epoch=3-step=300.ckpt``, Lightning's own
  checkpoint names) is quoted for it, for the path keys in :data:`PATH_KEYS`;
- a mistyped config group option (``model/gafa=lcoal``) or config key (``trainer.max_step=20``) is refused
  with one ``error:`` line naming the keys that exist near it (``trainer.max_steps``) and exit status 2,
  instead of Hydra's multi-line report (exit 1) and its advice to add a ``+``.
"""

from __future__ import annotations

import difflib
import re
import sys
from pathlib import Path

import yaml
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import Override
from hydra.errors import HydraException
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

from agpose.config import CONFIG_DIR, plain_experiment
from agpose.config import options as group_options
from agpose.errors import ConfigError

MULTIRUN_FLAGS = ("-m", "--multirun")
#: The keys whose values are file or folder paths, taken as typed (see :func:`quote_paths`).
PATH_KEYS = ("ckpt_path", "data.root", "paths.log_dir", "paths.data_dir", "hydra.run.dir", "hydra.sweep.dir")


def hoist_multirun_flag(argv: list[str]) -> list[str]:
    """Move ``-m``/``--multirun`` in front of the overrides: Hydra's parser rejects overrides on both
    sides of the flag, and ``python -m agpose.train experiment=ablate_kpt -m kpt=16,32`` should work."""
    flags = [a for a in argv if a in MULTIRUN_FLAGS]
    return flags + [a for a in argv if a not in MULTIRUN_FLAGS]


def resume_argv(argv: list[str]) -> list[str]:
    """Expand ``resume=RUN_DIR`` (or ``ckpt_path=`` a run folder) into the run's saved overrides, its
    ``last.ckpt`` and its folder; other arguments are kept after them (so they win). Raises ConfigError."""
    found = [
        (i, a)
        for i, a in enumerate(argv)
        if a.startswith("resume=") or (a.startswith("ckpt_path=") and Path(a.split("=", 1)[1]).is_dir())
    ]
    if not found:
        return argv
    if len(found) > 1:
        raise ConfigError(f"{found[0][1]} and {found[1][1]}: give one run folder to resume")
    index, arg = found[0]
    key, value = arg.split("=", 1)
    if any(a in MULTIRUN_FLAGS for a in argv):
        raise ConfigError(f"{arg}: resume one run at a time, without -m (each job folder of a sweep resumes alone)")
    run_dir = Path(value).expanduser().resolve()
    saved = run_dir / ".hydra" / "overrides.yaml"
    last = run_dir / "checkpoints" / "last.ckpt"
    if not saved.is_file():
        raise ConfigError(
            f"{key}={value}: not a run folder of agpose.train (no .hydra/overrides.yaml there); give the folder "
            "a run writes, logs/<task_name>/runs/<date>_<time> (or a job folder of a multirun)"
        )
    if not last.is_file():
        raise ConfigError(
            f"{key}={value}: the run folder has no checkpoints/last.ckpt to resume from (a fast_dev_run or "
            "callbacks=none run writes none); start a new run instead"
        )
    try:
        overrides = yaml.safe_load(saved.read_text()) or []
    except yaml.YAMLError as err:
        raise ConfigError(f"{saved}: not readable as YAML ({err}); fix or restore the file") from None
    kept = [o for o in overrides if not str(o).lstrip("+~").startswith(("ckpt_path=", "resume="))]
    rest = argv[:index] + argv[index + 1 :]
    return [*kept, f"ckpt_path={last}", f"hydra.run.dir={run_dir}", *rest]


def quote_paths(argv: list[str]) -> list[str]:
    """Quote the value of a path key (:data:`PATH_KEYS`) that Hydra's override grammar rejects unquoted: an
    ``=``, a space or brackets in a path (``ckpt_path=runs/x/epoch=3-step=300.ckpt``). Values that parse,
    quoted ones and sweeps (``data.root=a,b``) are left as typed."""
    parser = OverridesParser.create()
    quoted = []
    for arg in argv:
        key, sep, value = arg.partition("=")
        if sep and key.lstrip("+~") in PATH_KEYS and value[:1] not in ("'", '"'):
            try:
                parser.parse_override(arg)
            except HydraException:
                quote = "'" if "'" not in value else '"'
                arg = f"{key}={quote}{value}{quote}" if quote not in value else arg
        quoted.append(arg)
    return quoted


def check_overrides(argv: list[str], config_name: str, config_dir: str = CONFIG_DIR) -> None:
    """Refuse unknown config group options and keys with one line (every value of a sweep is checked
    for a group; keys are checked by composing the config with the first value of each sweep)."""
    overrides = [a for a in argv if a not in MULTIRUN_FLAGS and not a.startswith("-")]
    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except HydraException as err:
        raise ConfigError(f"could not parse the overrides: {_one_line(err)}") from None
    first_values: list[str] = []
    for override in parsed:
        group = override.key_or_group
        is_group = (Path(config_dir) / group).is_dir() and not group.startswith("hydra")
        if is_group and not override.is_delete() and override.value() is not None:
            _check_group_choices(override, Path(config_dir))
        first_values.append(first_value(override))
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(version_base="1.3", config_dir=config_dir):
            try:
                compose(config_name=config_name, overrides=first_values)
            except (HydraException, OmegaConfBaseException) as err:
                unknown = _UNKNOWN_KEY.search(str(err))
                key = unknown and (unknown.group(1) or unknown.group(2))
                line = next((o.input_line for o in parsed if key and o.key_or_group == key), None)
                rest = [v for v, o in zip(first_values, parsed, strict=True) if o.key_or_group != key]
                hint = key and line and _near_keys(key, compose(config_name=config_name, overrides=rest))
                raise ConfigError(f"{line}: {hint}" if hint else _one_line(err)) from None
    except (HydraException, OmegaConfBaseException) as err:  # the config without the unknown key fails too
        raise ConfigError(_one_line(err)) from None
    finally:
        GlobalHydra.instance().clear()


#: Hydra's messages for a key that is not in the config (an override, a deletion); not for a config group
#: missing from the defaults list, where Hydra's advice (``+group=...``) is right.
_UNKNOWN_KEY = re.compile(
    r"Could not override '([^']+)'\.?\s*To append to your config|Could not delete from config\. '([^']+)' does not"
)


def _near_keys(key: str, cfg: DictConfig) -> str | None:
    """What the config has where ``key`` is not: the close matches among the keys of the deepest node of
    ``key`` that exists (``trainer.max_step`` -> ``trainer.max_steps``), else that node's keys."""
    parts = key.split(".")
    node: object = cfg
    depth = 0
    while depth < len(parts) and isinstance(node, DictConfig) and parts[depth] in node:
        node = node._get_node(parts[depth])  # the node itself: its value may be an unresolved interpolation
        depth += 1
    if not isinstance(node, DictConfig) or depth == len(parts):
        return None
    parent = ".".join(parts[:depth])
    keys = [str(k) for k in node.keys()]
    where = f"{parent}." if parent else ""
    near = difflib.get_close_matches(parts[depth], keys, n=3, cutoff=0.6)
    if near:
        return f"the config has no key {key}; did you mean {' or '.join(where + k for k in near)}?"
    listed = ", ".join(sorted(keys)[:16]) + (", ..." if len(keys) > 16 else "")
    return f"the config has no key {key}; the keys of {parent or 'the top level'} are {listed}"


def _check_group_choices(override: Override, config_dir: Path) -> None:
    group = override.key_or_group
    values = list(override.sweep_string_iterator()) if override.is_sweep_override() else [override.value()]
    options = group_options(group, str(config_dir))
    for value in values:
        if not isinstance(value, str) or value not in options:
            raise ConfigError(
                f"{override.input_line}: {group} has no option {value!r}; choose one of {', '.join(options)} "
                f"(the files of conf/{group}/)"
            )


def first_value(override: Override) -> str:
    """The override with a sweep replaced by its first value (``kpt=16,32`` -> ``kpt=16``)."""
    line = override.input_line
    assert line is not None, "an override parsed from the command line keeps its input line"
    if not override.is_sweep_override():
        return line
    prefix = line.split("=", 1)[0]
    return f"{prefix}={next(iter(override.sweep_string_iterator()))}"


def _one_line(err: BaseException) -> str:
    """Hydra's message and its cause's, as one line, less the lines about its internals."""
    lines: list[str] = []
    cause: BaseException | None = err
    while cause is not None and len(lines) < 6:
        lines += [line.strip().rstrip(".") for line in str(cause).splitlines() if line.strip()]
        cause = cause.__cause__
    skip = ("full_key:", "object_type=", "reference_type=", "Config search path", "Set the environment")
    return "; ".join(dict.fromkeys(line for line in lines if not line.startswith(skip)))


def prepare_argv(argv: list[str], config_name: str) -> list[str]:
    """The argument list Hydra gets for ``conf/<config_name>.yaml`` (``resume=`` for ``train`` only); on bad
    input print one ``error:`` line and exit with status 2."""
    if any(a in ("-h", "--help", "--hydra-help", "--info", "-c", "--cfg", "--shell-completion", "-sc") for a in argv):
        return plain_experiment(hoist_multirun_flag(argv)) if config_name == "train" else hoist_multirun_flag(argv)
    try:
        argv = hoist_multirun_flag(argv)
        if config_name == "train":
            argv = plain_experiment(resume_argv(argv))
        argv = quote_paths(argv)
        check_overrides(argv, config_name)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    return argv
