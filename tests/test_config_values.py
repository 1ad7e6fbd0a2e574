"""Every top-level value reaches the module it names, under every model preset and every experiment.

The options are read from ``conf/`` (a new preset or experiment is tested without editing this file). Each is
composed with overrides of ``kpt``, ``K``, ``dim``, ``augment.points`` and ``seed``, its LightningModule is
built, and the values are read off the built modules: no override may be composed at the root and dropped on
the way (as ``model=agpose_official K=8`` once was, its GAFA keeping ``K=[16, 32]``).
"""

from __future__ import annotations

import re
from pathlib import Path

import hydra
import pytest
from omegaconf import OmegaConf

from agpose.config import compose, options
from conftest import layout_tree

CONF = Path(__file__).resolve().parents[1] / "conf"
PRESETS = sorted(p.stem for p in (CONF / "model").glob("*.yaml"))
EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))
VALUES = ["kpt=12", "K=[5,7]", "dim=64", "augment.points=false", "seed=7"]
NO_FILES = ["model.results_dir=null", "model.viz_dir=null"]


def build(overrides: list[str]):
    cfg = compose("train", [*overrides, *NO_FILES])
    return cfg, hydra.utils.instantiate(cfg.model)


def gafa_ks(net) -> list[int]:
    return [int(b.K) for b in net.gafa.blocks]


def test_options_are_found() -> None:
    assert {"agpose", "agpose_official"} <= set(PRESETS) and {"official_resnet", "official_dino", "ablate_k"} <= set(
        EXPERIMENTS
    )


def test_official_experiments_are_named_for_their_backbones() -> None:
    """``official_resnet`` / ``official_dino`` build the ResNet-18 / DINOv2 image backbone; the earlier name
    ``official`` composes exactly ``official_resnet`` (earlier commands and ``resume=`` of old run folders)."""
    resnet, dino = (compose("train", [f"experiment={e}"]) for e in ("official_resnet", "official_dino"))
    assert resnet.model.net.rgb_backbone._target_.endswith("PSPResNet18")
    assert dino.model.net.rgb_backbone._target_.endswith("DinoV2Backbone")
    assert OmegaConf.to_yaml(compose("train", ["experiment=official"])) == OmegaConf.to_yaml(resnet)


@pytest.mark.parametrize("option", [f"model={p}" for p in PRESETS] + [f"experiment={e}" for e in EXPERIMENTS])
def test_top_level_values_reach_the_modules(option: str) -> None:
    cfg, module = build([option, *VALUES])
    net = module.net
    assert net.detector.kpt == 12 and net.detector.dim == 64, option
    assert gafa_ks(net) == [5, 7], option
    assert net.augment is False and module.seed == 7, option
    assert cfg.kpt == 12 and OmegaConf.to_container(cfg.K) == [5, 7]


def test_released_network_keeps_its_k_and_takes_the_users() -> None:
    """``K=[16, 32]`` is the released preset's default; ``K`` on the command line reaches its blocks (an int
    gives one block, a list one block per entry)."""
    for option in ("model=agpose_official", "experiment=official_resnet", "experiment=official_dino"):
        assert gafa_ks(build([option])[1].net) == [16, 32], option
    assert gafa_ks(build(["model=agpose_official", "K=8"])[1].net) == [8]
    assert gafa_ks(build(["experiment=official_resnet", "K=[8,16]"])[1].net) == [8, 16]
    assert gafa_ks(build([])[1].net) == [16]  # the paper preset: one block, K=16


def test_table7_grid_on_the_released_network_builds_different_networks() -> None:
    grid = str(OmegaConf.load(CONF / "experiment" / "ablate_k.yaml").hydra.sweeper.params.K).split(",")
    assert len(grid) >= 4
    built = {tuple(gafa_ks(build(["experiment=ablate_k", "model=agpose_official", f"K={k}"])[1].net)) for k in grid}
    assert len(built) == len(grid), built


def test_released_recipes_keep_float32_matmuls_and_validate_cheaply() -> None:
    """TF32 is a named setting (``matmul_precision``): ``high`` by default, ``highest`` (plain float32, as the
    released code trains) under the released experiments; their recipes validate on 100 frames every 5 or 10
    epochs (the released code never validates while training)."""
    from agpose.checks import check_config
    from agpose.errors import ConfigError

    assert compose("train").matmul_precision == "high"
    for experiment, every in (("official_resnet", 5), ("official_dino", 5), ("housecat6d", 10)):
        cfg = compose("train", [f"experiment={experiment}"])
        assert cfg.matmul_precision == "highest", experiment
        assert cfg.trainer.check_val_every_n_epoch == every and cfg.data.val_max_frames == 100, experiment
    with pytest.raises(ConfigError, match="matmul_precision='fast': must be one of highest, high, medium"):
        check_config(compose("train", ["matmul_precision=fast"]))


def test_only_the_cpu_recipes_read_the_rotation_off_the_keypoint_nocs() -> None:
    """The CPU recipes (demo, converge) test with ``model.net.test_rotation=keypoint_fit``; the paper's and the
    released recipes, and every experiment of ``conf/experiment/``, keep the regressed rotation."""
    for recipe in options("recipe"):
        expected = "keypoint_fit" if recipe in ("demo", "converge") else "regressed"
        assert compose("train", [f"recipe={recipe}"]).model.net.test_rotation == expected, recipe
    for experiment in options("experiment"):
        assert compose("train", [f"experiment={experiment}"]).model.net.test_rotation == "regressed", experiment


def test_eval_logs_where_training_does() -> None:
    """agpose.eval takes the train config's logger (wandb offline by default), not a logger of its own."""
    for logger in ("wandb", "csv"):
        train, evaluate = (compose(name, [f"logger={logger}"]) for name in ("train", "eval"))
        assert OmegaConf.to_container(evaluate.logger) == OmegaConf.to_container(train.logger), logger
    assert "wandb" in compose("eval").logger


@pytest.mark.parametrize("name", [n for n in options("data") if n != "base"])
def test_every_data_file_reaches_the_data_module_and_its_readers_as_written(
    name: str, request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    """Each file of conf/data/ (a new one is tested unasked) is the whole definition of its dataset: every key of
    the composed node is a field of the data module's config with the value the YAML gives, no field comes from
    elsewhere, each reader the layout builds holds the YAML's reader settings, and DATASETS reads the same."""
    from dataclasses import asdict, fields

    from hydra.utils import instantiate

    from agpose.data.datasets import DATASETS, DataConfig
    from agpose.data.reader import ReaderOptions

    data = compose("train", [f"data={name}"]).data
    root = layout_tree(str(data.layout), request, tmp_path)
    written = OmegaConf.to_container(data, resolve=True)
    assert isinstance(written, dict)
    written = {**{k: v for k, v in written.items() if k != "_target_"}, "root": root}
    module = instantiate(data, root=str(root))
    assert set(written) == {f.name for f in fields(DataConfig)}  # no key unread, no setting from Python alone
    plain = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(module.config).items()}
    assert plain == {k: Path(v) if k == "root" else v for k, v in written.items()}
    module.setup()
    assert module.train_set is not None and module.val_set is not None and module.test_set is not None
    reader_keys = [f.name for f in fields(ReaderOptions)]
    for reader, policy in [(r, "on_bad_frame") for r in module.train_set.datasets] + [
        (module.val_set, "on_bad_test_frame"), (module.test_set, "on_bad_test_frame"),
    ]:  # fmt: skip
        want = {k: written[policy if k == "on_bad_frame" else k] for k in reader_keys}
        assert {k: getattr(reader.options, k) for k in reader_keys} == want, type(reader).__name__
        assert (reader.image_size, reader.num_points, reader.seed) == (data.image_size, data.num_points, data.seed)
    assert len(module.train_set.datasets) == max(1, len(data.sources))
    spec = DATASETS[data.dataset]
    assert (spec.layout, spec.benchmark, list(spec.sources), spec.test_split) == (
        data.layout, data.benchmark, list(data.sources), data.test_split,
    )  # fmt: skip


@pytest.mark.parametrize("name", options("experiment"))
def test_an_experiment_is_picked_in_either_form(name: str) -> None:
    """conf/train.yaml's `experiment: null` slot takes experiment=NAME (the README's one form); +experiment=NAME,
    the older form in saved runs and scripts, gives the same config on the command line and in compose()."""
    from agpose.cli import prepare_argv

    plain = OmegaConf.to_container(compose("train", [f"experiment={name}"]))
    assert plain == OmegaConf.to_container(compose("train", [f"+experiment={name}"]))
    assert plain != OmegaConf.to_container(compose("train"))
    assert prepare_argv([f"+experiment={name}", "kpt=16"], "train") == [f"experiment={name}", "kpt=16"]
    commands = re.findall(r"python -m agpose\.\w+[^`\n]*", (Path(__file__).parents[1] / "README.md").read_text())
    assert [c for c in commands if "experiment=" in c] and not [c for c in commands if "+experiment=" in c]
