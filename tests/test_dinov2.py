"""DINOv2 ViT-S/14 and the AG-Pose DINO image branch, checked against an independent computation.

The reference below is written from the published architecture (facebookresearch/dinov2,
``dinov2/models/vision_transformer.py`` and ``dinov2/layers/``) with plain torch ops, on a state dict with the
release's key names and random values. Tolerance: float32, ``atol=1e-5, rtol=1e-5``.
"""

from __future__ import annotations

import logging
import math

import pytest
import torch
import torch.nn.functional as F

from agpose.errors import InputError
from agpose.models.dinov2 import DinoV2Backbone, DinoV2ViT

D, HEADS, DEPTH, HIDDEN, PATCH, GRID = 384, 6, 12, 1536, 14, 37
ATOL = RTOL = 1e-5


def release_state_dict(seed: int = 0) -> dict[str, torch.Tensor]:
    """Random values under the key names and shapes of ``dinov2_vits14_pretrain.pth``.

    LayerScale gammas, norm affines and the position embedding are far from their initial values, so
    dropping any of them (or resizing the embedding differently) changes the output."""
    g = torch.Generator().manual_seed(seed)

    def r(*shape: int, std: float = 1.0, mean: float = 0.0) -> torch.Tensor:
        return mean + std * torch.randn(*shape, generator=g)

    sd = {
        "cls_token": r(1, 1, D),
        "pos_embed": r(1, 1 + GRID * GRID, D),  # 1370 tokens: the 518 px model
        "mask_token": r(1, D),
        "patch_embed.proj.weight": r(D, 3, PATCH, PATCH, std=0.05),
        "patch_embed.proj.bias": r(D, std=0.1),
    }
    for i in range(DEPTH):
        p = f"blocks.{i}."
        sd |= {
            p + "norm1.weight": r(D, std=0.2, mean=1.0),
            p + "norm1.bias": r(D, std=0.1),
            p + "attn.qkv.weight": r(3 * D, D, std=0.05),
            p + "attn.qkv.bias": r(3 * D, std=0.1),
            p + "attn.proj.weight": r(D, D, std=0.05),
            p + "attn.proj.bias": r(D, std=0.1),
            p + "ls1.gamma": r(D, std=0.3, mean=0.5),
            p + "norm2.weight": r(D, std=0.2, mean=1.0),
            p + "norm2.bias": r(D, std=0.1),
            p + "mlp.fc1.weight": r(HIDDEN, D, std=0.05),
            p + "mlp.fc1.bias": r(HIDDEN, std=0.1),
            p + "mlp.fc2.weight": r(D, HIDDEN, std=0.03),
            p + "mlp.fc2.bias": r(D, std=0.1),
            p + "ls2.gamma": r(D, std=0.3, mean=0.5),
        }
    sd |= {"norm.weight": r(D, std=0.2, mean=1.0), "norm.bias": r(D, std=0.1)}
    return sd


def reference_prenorm_patch_tokens(sd: dict[str, torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    """DINOv2 ``forward_features(x)["x_prenorm"][:, 1:]`` in plain torch ops."""
    b, _, h, w = x.shape
    gh, gw = h // PATCH, w // PATCH
    t = F.conv2d(x, sd["patch_embed.proj.weight"], sd["patch_embed.proj.bias"], stride=PATCH)
    t = torch.cat([sd["cls_token"].expand(b, 1, D), t.flatten(2).transpose(1, 2)], dim=1)
    pos = sd["pos_embed"]
    if (gh, gw) != (GRID, GRID):  # DINOv2: bicubic, scale factor (n + 0.1) / 37, no antialias
        patch = pos[:, 1:].reshape(1, GRID, GRID, D).permute(0, 3, 1, 2)
        patch = F.interpolate(patch, scale_factor=((gh + 0.1) / GRID, (gw + 0.1) / GRID), mode="bicubic")
        pos = torch.cat([pos[:, :1], patch.permute(0, 2, 3, 1).reshape(1, gh * gw, D)], dim=1)
    t = t + pos
    n = t.shape[1]
    for i in range(DEPTH):
        p = f"blocks.{i}."
        y = F.layer_norm(t, (D,), sd[p + "norm1.weight"], sd[p + "norm1.bias"], eps=1e-6)
        qkv = (y @ sd[p + "attn.qkv.weight"].T + sd[p + "attn.qkv.bias"]).reshape(b, n, 3, HEADS, D // HEADS)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)  # each (b, heads, n, 64)
        attn = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(D // HEADS), dim=-1)
        y = (attn @ v).transpose(1, 2).reshape(b, n, D)
        y = y @ sd[p + "attn.proj.weight"].T + sd[p + "attn.proj.bias"]
        t = t + sd[p + "ls1.gamma"] * y
        y = F.layer_norm(t, (D,), sd[p + "norm2.weight"], sd[p + "norm2.bias"], eps=1e-6)
        y = F.gelu(y @ sd[p + "mlp.fc1.weight"].T + sd[p + "mlp.fc1.bias"])
        y = y @ sd[p + "mlp.fc2.weight"].T + sd[p + "mlp.fc2.bias"]
        t = t + sd[p + "ls2.gamma"] * y
    return t[:, 1:]


@pytest.fixture(scope="module")
def state() -> dict[str, torch.Tensor]:
    return release_state_dict()


@pytest.fixture(scope="module")
def vit(state: dict[str, torch.Tensor]) -> DinoV2ViT:
    model = DinoV2ViT().eval()
    model.load_state_dict(state, strict=True)  # the release's key names, unchanged
    return model


@pytest.fixture(scope="module")
def weights_file(tmp_path_factory: pytest.TempPathFactory, state: dict[str, torch.Tensor]):
    path = tmp_path_factory.mktemp("dino") / "dinov2_vits14_pretrain.pth"
    torch.save(state, path)
    return path


def test_parameter_count_and_keys(vit: DinoV2ViT, state: dict[str, torch.Tensor]) -> None:
    assert sum(p.numel() for p in vit.parameters()) == 22_056_576
    assert set(vit.state_dict()) == set(state)


@pytest.mark.parametrize("size", [224, 98])
def test_prenorm_tokens_match_reference(vit: DinoV2ViT, state: dict[str, torch.Tensor], size: int) -> None:
    x = torch.randn(1, 3, size, size, generator=torch.Generator().manual_seed(size))
    with torch.no_grad():
        ours = vit.prenorm_patch_tokens(x)
        ref = reference_prenorm_patch_tokens(state, x)
        full = vit.forward_features(x)
    assert ours.shape == (1, (size // 14) ** 2, D)
    torch.testing.assert_close(ours, ref, atol=ATOL, rtol=RTOL)
    torch.testing.assert_close(full["x_prenorm"][:, 1:], ours, atol=0, rtol=0)
    normed = F.layer_norm(full["x_prenorm"], (D,), state["norm.weight"], state["norm.bias"], eps=1e-6)
    torch.testing.assert_close(full["x_norm_patchtokens"], normed[:, 1:], atol=ATOL, rtol=RTOL)


def test_position_embedding_kept_at_518(vit: DinoV2ViT) -> None:
    """A 37x37 grid uses the stored embedding as it is (DINOv2 resizes only for another grid)."""
    assert vit.interpolate_pos_encoding(GRID, GRID) is vit.pos_embed
    assert vit.interpolate_pos_encoding(16, 16).shape == (1, 1 + 256, D)


def test_mask_token_replaces_masked_patches(vit: DinoV2ViT) -> None:
    x = torch.randn(1, 3, 28, 28)
    masks = torch.tensor([[True, False, False, True]])
    with torch.no_grad():
        tokens = vit.prepare_tokens(x, masks) - vit.interpolate_pos_encoding(2, 2)
    torch.testing.assert_close(tokens[0, 1], vit.mask_token[0])
    torch.testing.assert_close(tokens[0, 4], vit.mask_token[0])


@pytest.fixture(scope="module")
def backbone(weights_file) -> DinoV2Backbone:
    torch.manual_seed(0)
    return DinoV2Backbone(weights=weights_file)


def test_backbone_parameters(backbone: DinoV2Backbone, state: dict[str, torch.Tensor]) -> None:
    vit_state = backbone.vit.state_dict()
    assert set(vit_state) == set(state) and all(torch.equal(vit_state[k], v) for k, v in state.items())
    assert not any(p.is_meta for p in backbone.parameters())
    trainable = [(n, p.numel()) for n, p in backbone.named_parameters() if p.requires_grad]
    assert trainable == [("feature_mlp.0.weight", 384 * 128), ("feature_mlp.0.bias", 128)]
    assert sum(n for _, n in trainable) == 49_280
    assert isinstance(backbone.feature_mlp[0], torch.nn.Conv1d)
    assert sum(p.numel() for p in backbone.vit.parameters()) == 22_056_576


def _released_order(backbone: DinoV2Backbone, rgb: torch.Tensor) -> torch.Tensor:
    """``model/Net.py`` of AG-Pose: tokens -> (b, 384, g, g) -> bilinear to (14g)^2 -> Conv1d 384->128."""
    b = rgb.shape[0]
    tokens = backbone.vit.forward_features(rgb)["x_prenorm"][:, 1:]
    g = int(tokens.shape[1] ** 0.5)
    grid = tokens.reshape(b, g, g, D).permute(0, 3, 1, 2)
    full = F.interpolate(grid, size=(g * 14, g * 14), mode="bilinear", align_corners=False).reshape(b, D, -1)
    conv = backbone.feature_mlp[0]
    return F.conv1d(full, conv.weight, conv.bias).reshape(b, 128, g * 14, g * 14)


@pytest.mark.parametrize("size", [28, 42])
def test_backbone_output_as_released(backbone: DinoV2Backbone, size: int) -> None:
    rgb = torch.randn(2, 3, size, size, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        out = backbone(rgb)
        ref = _released_order(backbone, rgb)
        backbone.project_before_upsample = True
        try:
            swapped = backbone(rgb)
        finally:
            backbone.project_before_upsample = False
    assert out.shape == (2, 128, size, size)
    torch.testing.assert_close(out, ref, atol=ATOL, rtol=RTOL)
    torch.testing.assert_close(swapped, ref, atol=ATOL, rtol=RTOL)  # the two orders agree to rounding


def test_backbone_frozen(backbone: DinoV2Backbone) -> None:
    backbone.train()
    try:
        assert backbone.training and backbone.feature_mlp.training
        assert not backbone.vit.training and not any(m.training for m in backbone.vit.modules())
        assert not any(p.requires_grad for p in backbone.vit.parameters())
        backbone.zero_grad(set_to_none=True)
        backbone(torch.randn(1, 3, 28, 28)).square().sum().backward()
        assert all(p.grad is None for p in backbone.vit.parameters())
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in backbone.feature_mlp.parameters())
    finally:
        backbone.eval()
        backbone.zero_grad(set_to_none=True)


@pytest.mark.parametrize("shape", [(1, 3, 32, 32), (1, 3, 28, 36)])
def test_backbone_other_sizes_resized_for_the_vit(backbone: DinoV2Backbone, shape: tuple[int, ...]) -> None:
    """A crop that is no multiple of 14 goes to the ViT at the nearest multiple; its features come back at S."""
    rgb = torch.randn(shape, generator=torch.Generator().manual_seed(2))
    b, _, h, w = shape
    gh, gw = round(h / 14), round(w / 14)
    with torch.no_grad():
        out = backbone(rgb)
        resized = F.interpolate(rgb, size=(gh * 14, gw * 14), mode="bilinear", align_corners=False)
        tokens = backbone.vit.forward_features(resized)["x_prenorm"][:, 1:]
        grid = tokens.reshape(b, gh, gw, D).permute(0, 3, 1, 2)
        full = F.interpolate(grid, size=(h, w), mode="bilinear", align_corners=False).reshape(b, D, -1)
        conv = backbone.feature_mlp[0]
        ref = F.conv1d(full, conv.weight, conv.bias).reshape(b, 128, h, w)
    assert out.shape == (b, 128, h, w)
    torch.testing.assert_close(out, ref, atol=ATOL, rtol=RTOL)


def test_backbone_weights_by_name_and_from_a_checkpoint(
    weights_file, tmp_path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """``weights="dinov2"`` takes the cached release file; ``weights="checkpoint"`` builds without one."""
    import shutil

    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    monkeypatch.setenv("AGPOSE_OFFLINE", "1")
    with pytest.raises(InputError, match="dinov2_vits14_pretrain.pth"):
        DinoV2Backbone(weights="dinov2")
    cached = tmp_path / "hub" / "checkpoints" / "dinov2_vits14_pretrain.pth"
    cached.parent.mkdir(parents=True)
    shutil.copy(weights_file, cached)
    by_name = DinoV2Backbone(weights="dinov2")
    assert torch.equal(by_name.vit.pos_embed, DinoV2Backbone(weights=weights_file).vit.pos_embed)
    with caplog.at_level(logging.INFO, logger="agpose.models.dinov2"):
        DinoV2Backbone(weights="checkpoint")
    assert "from the checkpoint" in caplog.text and "smoke test" not in caplog.text


def test_backbone_without_weights(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    with pytest.raises(InputError) as info:
        DinoV2Backbone()
    message = str(info.value)
    assert "\n" not in message
    assert "dinov2_vits14_pretrain.pth" in message
    assert str(tmp_path / "hub" / "checkpoints" / "dinov2_vits14_pretrain.pth") in message
    assert "https://dl.fbaipublicfiles.com/dinov2/dinov2_vits14/dinov2_vits14_pretrain.pth" in message
    assert "allow_random" in message


def test_backbone_random_weights_warn(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="agpose.models.dinov2"):
        DinoV2Backbone(allow_random=True)
    assert "smoke test" in caplog.text


def test_backbone_rejects_other_state_dict(tmp_path) -> None:
    path = tmp_path / "other.pth"
    torch.save({"cls_token": torch.zeros(1, 1, D), "head.weight": torch.zeros(2, 2)}, path)
    with pytest.raises(InputError, match="other.pth is not a DINOv2 ViT-S/14 state dict"):
        DinoV2Backbone(weights=path)
    with pytest.raises(InputError, match="not found"):
        DinoV2Backbone(weights=tmp_path / "missing.pth")
