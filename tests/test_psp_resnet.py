import pytest
import torch
from torch import nn

from agpose.models.psp_resnet import (
    PSPResNet18,
    ResNet18Trunk,
    gather_pixel_features,
    load_resnet18_weights,
)

pytestmark = pytest.mark.numeric  # also run under the second floating-point setting (tests/test_float_environments.py)


def _count(m: nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return PSPResNet18().eval()


def test_parameter_counts(model):
    # reference sec. 5: official extractor 17,913,900 including the unused fc (513,000)
    assert _count(model) == 17_913_900 - 513_000 == 17_400_900
    assert _count(model.feats) == 11_689_512 - 513_000
    assert _count(model.psp) == 3_671_040
    assert _count(model.up_1) == 2_360_065
    assert _count(model.up_2) == 147_649
    assert _count(model.up_3) == 37_057
    assert _count(model.final) == 8_577
    assert not any(k.startswith("feats.fc") for k in model.state_dict())


def test_trunk_output_stride_8(model):
    for m in (model.feats.layer3, model.feats.layer4):
        for conv in (mod for mod in m.modules() if isinstance(mod, nn.Conv2d)):
            assert conv.stride == (1, 1) and conv.dilation == (1, 1)
    with torch.no_grad():
        assert model.feats(torch.zeros(1, 3, 64, 64)).shape == (1, 512, 8, 8)


@pytest.mark.parametrize("size", [192, 224])
def test_output_shape(model, size):
    with torch.no_grad():
        assert model(torch.randn(1, 3, size, size)).shape == (1, 128, size, size)


def test_train_mode_backward_and_out_dim():
    torch.manual_seed(0)
    m = PSPResNet18(out_dim=32)
    y = m(torch.randn(2, 3, 64, 64))
    assert y.shape == (2, 32, 64, 64)
    y.square().mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in m.parameters())


def test_bad_size(model):
    with pytest.raises(ValueError, match="multiple of 8"):
        model(torch.zeros(1, 3, 60, 60))
    with pytest.raises(ValueError, match="rgb"):
        model(torch.zeros(1, 4, 64, 64))


def _torchvision_state(trunk: ResNet18Trunk, with_tracked: bool = True) -> dict:
    sd = {k: v.clone() for k, v in trunk.state_dict().items() if with_tracked or "num_batches_tracked" not in k}
    sd["fc.weight"] = torch.randn(1000, 512)
    sd["fc.bias"] = torch.randn(1000)
    return sd


def test_load_torchvision_format(tmp_path):
    torch.manual_seed(1)
    src = ResNet18Trunk()
    for mod in src.modules():
        if isinstance(mod, nn.BatchNorm2d):
            mod.running_mean.normal_()
            mod.running_var.uniform_(0.5, 2.0)
    path = tmp_path / "resnet18.pth"
    torch.save(_torchvision_state(src), path)
    dst = PSPResNet18()
    load_resnet18_weights(dst, path)
    for k, v in src.state_dict().items():
        assert torch.equal(dst.feats.state_dict()[k], v), k
    # the constructor argument does the same; an old file without num_batches_tracked is accepted
    old = tmp_path / "old.pth"
    torch.save(_torchvision_state(src, with_tracked=False), old)
    dst2 = PSPResNet18(pretrained=str(old))
    assert torch.equal(dst2.feats.layer4[1].bn2.running_var, src.layer4[1].bn2.running_var)
    trunk = ResNet18Trunk()
    load_resnet18_weights(trunk, path)
    assert torch.equal(trunk.conv1.weight, src.conv1.weight)


def test_load_errors(tmp_path):
    src = ResNet18Trunk()
    sd = _torchvision_state(src)
    bad = dict(sd)
    del bad["layer2.0.downsample.0.weight"]
    bad["layer5.0.conv1.weight"] = torch.zeros(1)
    path = tmp_path / "bad.pth"
    torch.save(bad, path)
    with pytest.raises(ValueError) as err:
        load_resnet18_weights(PSPResNet18(), path)
    msg = str(err.value)
    assert "bad.pth" in msg and "layer2.0.downsample.0.weight" in msg and "layer5.0.conv1.weight" in msg
    shape = dict(sd)
    shape["conv1.weight"] = torch.zeros(64, 3, 3, 3)
    torch.save(shape, path)
    with pytest.raises(ValueError, match="conv1.weight"):
        load_resnet18_weights(PSPResNet18(), path)
    with pytest.raises(FileNotFoundError, match="nowhere.pth"):
        load_resnet18_weights(PSPResNet18(), tmp_path / "nowhere.pth")


@pytest.mark.parametrize("memory_format", [torch.contiguous_format, torch.channels_last])
def test_gather_pixel_features(memory_format):
    feat = torch.randn(2, 5, 4, 4).contiguous(memory_format=memory_format)
    choose = torch.tensor([[0, 15, 5, 5], [3, 4, 12, 0]])
    out = gather_pixel_features(feat, choose)
    assert out.shape == (2, 4, 5)
    for b in range(2):
        for n in range(4):
            i = int(choose[b, n])
            assert torch.equal(out[b, n], feat[b, :, i // 4, i % 4])
    with pytest.raises(ValueError, match="choose.*max 16"):
        gather_pixel_features(feat, torch.tensor([[0, 16], [1, 2]]))
    with pytest.raises(ValueError, match="choose"):
        gather_pixel_features(feat, torch.tensor([[0, -1], [1, 2]]))
    with pytest.raises(ValueError, match="choose"):
        gather_pixel_features(feat, torch.zeros(3, 2, dtype=torch.long))


def test_channels_last_equals_contiguous_layout():
    """The NHWC default computes what the NCHW module does (same weights), forward and backward.

    In float64: the layouts run other conv algorithms, which sum in other orders, and train-mode BatchNorm over a
    batch of 2 amplifies that rounding in the gradients (float32: 1e-3 relative between two x86 machines'
    kernels). In float64 the same amplification leaves ~1e-12; a layout bug (a view of the wrong memory order, a
    lost permute) moves the outputs by O(1)."""
    torch.manual_seed(0)
    nhwc = PSPResNet18(out_dim=16).train().double()
    nchw = PSPResNet18(out_dim=16, channels_last=False).train().double()
    nchw.load_state_dict(nhwc.state_dict())
    assert nhwc.feats.conv1.weight.is_contiguous(memory_format=torch.channels_last)
    assert nchw.feats.conv1.weight.is_contiguous()
    rgb = torch.randn(2, 3, 32, 32, dtype=torch.float64)
    torch.manual_seed(1)  # the same dropout masks
    a = nhwc(rgb)
    torch.manual_seed(1)
    b = nchw(rgb)
    assert a.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-9)
    a.square().sum().backward()
    b.square().sum().backward()
    for name in ("feats.conv1.weight", "up_1.conv.1.weight", "final.0.weight"):
        ga, gb = (dict(m.named_parameters())[name].grad for m in (nhwc, nchw))
        assert (ga - gb).norm() / gb.norm() < 1e-8, name


def test_imagenet_start_from_the_cache_or_random(tmp_path, monkeypatch, caplog):
    """``pretrained="imagenet"``: the cached torchvision file, else an error naming it, or (``if_missing=random``,
    the CPU demo) random weights with a warning in the log."""
    import logging

    from agpose.errors import InputError

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.setenv("AGPOSE_OFFLINE", "1")
    with pytest.raises(InputError, match=r"resnet18-5c106cde\.pth.*download"):
        PSPResNet18(pretrained="imagenet")
    with caplog.at_level(logging.WARNING, logger="agpose.models.psp_resnet"):
        PSPResNet18(pretrained="imagenet", if_missing="random")
    assert "random weights: resnet18-5c106cde.pth is not in" in caplog.text
    assert "set pretrained_if_missing=error" in caplog.text  # the top-level switch, not the node's key
    src = ResNet18Trunk()
    cached = tmp_path / "torch" / "hub" / "checkpoints" / "resnet18-5c106cde.pth"
    cached.parent.mkdir(parents=True)
    torch.save(_torchvision_state(src), cached)
    for if_missing in ("error", "random"):
        net = PSPResNet18(pretrained="imagenet", if_missing=if_missing)
        assert torch.equal(net.feats.layer3[0].conv1.weight, src.layer3[0].conv1.weight)
