"""The image backbones in training: ``model/rgb_backbone=resnet|dino``, pretrained files through torch.hub's
cache (the session's, made in conftest), the frozen ViT, and the one-line error when a file is missing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from agpose.build import build
from agpose.models.dinov2 import DinoV2Backbone
from agpose.models.psp_resnet import PSPResNet18
from test_train import make_cfg

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_dino_trains_a_step_with_the_vit_frozen(tmp_path: Path, synthetic_root: Path, pretrained_cache: Path) -> None:
    cfg = make_cfg(tmp_path, synthetic_root, ["model/rgb_backbone=dino", "trainer.fast_dev_run=true", "kpt=16"])
    datamodule, module, trainer = build(cfg, with_callbacks=False)
    backbone = module.net.rgb_backbone
    assert isinstance(backbone, DinoV2Backbone)
    released = torch.load(pretrained_cache / "dinov2_vits14_pretrain.pth", weights_only=True)
    assert all(torch.equal(backbone.vit.state_dict()[k], v) for k, v in released.items())  # the cached file
    vit_before = {k: v.clone() for k, v in backbone.vit.state_dict().items()}
    proj_before = backbone.feature_mlp[0].weight.detach().clone()
    trainer.fit(module, datamodule=datamodule)
    assert trainer.global_step == 1
    assert all(p.grad is None and not p.requires_grad for p in backbone.vit.parameters())
    assert all(torch.equal(backbone.vit.state_dict()[k], v) for k, v in vit_before.items())
    assert not torch.equal(backbone.feature_mlp[0].weight, proj_before)  # the projection trains
    assert not backbone.vit.training


def test_resnet_starts_from_the_cached_imagenet_file(
    tmp_path: Path, synthetic_root: Path, pretrained_cache: Path
) -> None:
    for recipe in ("demo", "paper"):  # the demo takes the file when it is cached; the paper recipe requires it
        cfg = make_cfg(tmp_path, synthetic_root, [f"recipe={recipe}"])
        _, module, _ = build(cfg, with_callbacks=False)
        backbone = module.net.rgb_backbone
        assert isinstance(backbone, PSPResNet18)
        imagenet = torch.load(pretrained_cache / "resnet18-5c106cde.pth", weights_only=True)
        assert torch.equal(backbone.feats.layer4[1].conv2.weight, imagenet["layer4.1.conv2.weight"]), recipe


@pytest.mark.parametrize(
    "overrides,filename,key",
    [
        (["model/rgb_backbone=dino"], "dinov2_vits14_pretrain.pth", "model.net.rgb_backbone.weights=FILE"),
        (["recipe=paper"], "resnet18-5c106cde.pth", "model.net.rgb_backbone.pretrained=FILE"),
    ],
    ids=["dino", "resnet"],
)
def test_missing_weights_stop_a_real_run_at_start_and_not_a_smoke_run(
    tmp_path: Path, synthetic_root: Path, overrides: list[str], filename: str, key: str
) -> None:
    """No file in the cache and no network: a real run stops at start with one ``error:`` line naming the file,
    the cache folder, the URL, the config key and the escapes; the same command as a smoke run
    (``trainer.fast_dev_run=true``) runs from random weights and says so."""
    empty = tmp_path / "empty_torch_home"
    env = {**__import__("os").environ, "TORCH_HOME": str(empty), "AGPOSE_OFFLINE": "1"}
    argv = [sys.executable, "-m", "agpose.train", *overrides, f"data.root={synthetic_root}"]
    proc = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert len(errors) == 1 and "Traceback" not in proc.stderr
    assert filename in errors[0] and str(empty / "hub" / "checkpoints") in errors[0] and "https://" in errors[0]
    assert key in errors[0] and "trainer.fast_dev_run=true" in errors[0]
    if "recipe=paper" in overrides:  # the ResNet smoke runs: test_commands.py runs the grids with no cache
        return
    smoke = [*argv, "trainer.fast_dev_run=true", "logger=csv", "data.batch_size=2"]
    proc = subprocess.run(smoke, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "random ViT weights: dinov2_vits14_pretrain.pth is not in the cache" in proc.stdout + proc.stderr


def test_a_checkpoint_rebuilds_without_pretrained_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """eval and predict rebuild the stored network without reading the ImageNet or DINOv2 file: the
    checkpoint holds every weight (a machine without the cached files evaluates it), and the log says so."""
    import logging

    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from agpose.checkpoint import net_config_for_restore
    from agpose.config import compose

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty"))
    for backbone in ("resnet", "dino"):
        cfg = compose("train", [f"model/rgb_backbone={backbone}", "recipe=paper", "kpt=16"])
        stored = OmegaConf.to_container(cfg.model.net, resolve=True)
        with pytest.raises(Exception, match="not in"):
            instantiate(stored)  # as trained: needs its pretrained file
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="agpose.models"):
            net = instantiate(net_config_for_restore(stored))
        assert type(net.rgb_backbone).__name__ == ("DinoV2Backbone" if backbone == "dino" else "PSPResNet18")
        assert "from the checkpoint" in caplog.text and "random" not in caplog.text, caplog.text
