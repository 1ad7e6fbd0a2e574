"""GAFA and every variant of ``conf/model/gafa/`` (read from the folder: a new variant file is tested here
unasked): parameter matching, shapes and gradients, the official block against a naive restatement."""

import pytest
import torch
import torch.nn.functional as F
from hydra.utils import instantiate

from agpose.config import compose, options
from agpose.models.gafa import GAFA, FullBlock, GlobalOnlyBlock, global_stage_params, local_stage_params
from agpose.models.layers import ResidualMLP, count_parameters, hidden_for_budget
from agpose.ops.points import knn

B, k, N = 2, 24, 256
VARIANTS = options("model/gafa")


def build(variant: str, dim: int, K: int | list[int]) -> GAFA:
    """The aggregator of ``model/gafa=<variant>`` with the top-level ``dim`` and ``K``, as a run builds it."""
    cfg = compose("train", [f"model/gafa={variant}", f"dim={dim}", f"K={K}".replace(" ", "")])
    return instantiate(cfg.model.net.gafa)


def test_the_table6_variants_are_options() -> None:
    assert {"full", "local", "global", "vanilla", "none"} <= set(VARIANTS)


def _inputs(dim=256, seed=0):
    g = torch.Generator().manual_seed(seed)
    pts = torch.randn(B, N, 3, generator=g) * 0.1
    F_obj = torch.randn(B, N, dim, generator=g)
    p = pts[:, :k] + 0.01 * torch.randn(B, k, 3, generator=g)
    f = torch.randn(B, k, dim, generator=g)
    return f, p, F_obj, pts


def test_official_param_counts():
    assert count_parameters(GAFA(FullBlock, 256, 16)) == 972_544
    assert count_parameters(GAFA(FullBlock, 256, [16, 32])) == 1_945_088
    assert local_stage_params(256) + global_stage_params(256) == 972_544
    block = GAFA(FullBlock, 256, 16).blocks[0]
    sizes = {
        n: count_parameters(getattr(block, n))
        for n in ("fc_in", "fc_delta", "fc_delta_l", "fc_delta_abs", "fc_delta_1", "fuse_mlp", "out_mlp")
    }
    assert sizes == {
        "fc_in": 132_096,
        "fc_delta": 82_688,
        "fc_delta_l": 82_688,
        "fc_delta_abs": 82_688,
        "fc_delta_1": 197_120,
        "fuse_mlp": 263_680,
        "out_mlp": 131_584,
    }


@pytest.mark.parametrize("dim,K", [(256, 16), (256, [16, 32]), (64, [16, 32]), (32, 8)])
@pytest.mark.parametrize("variant", VARIANTS)
def test_variants_match_full_param_count(variant, dim, K):
    full = count_parameters(GAFA(FullBlock, dim, K))
    ours = count_parameters(build(variant, dim, K))
    assert abs(ours - full) / full < 0.02


def test_hidden_for_budget():
    for dim, budget, layers in [(256, 560_640, 1), (64, 100_000, 3), (8, 500, 2)]:
        mlp = ResidualMLP.for_budget(dim, budget, layers)
        assert abs(count_parameters(mlp) - budget) <= layers * (dim + 1)
    with pytest.raises(ValueError, match="budget"):
        hidden_for_budget(256, 100)


@pytest.mark.parametrize("variant", VARIANTS)
def test_shapes_and_gradients(variant):
    dim = 64
    gafa = build(variant, dim, [8, 16])
    assert len(gafa.blocks) == 2 and [b.K for b in gafa.blocks] == [8, 16]
    f, p, F_obj, pts = _inputs(dim)
    f.requires_grad_(True)
    F_obj.requires_grad_(True)
    out = gafa(f, p, F_obj, pts)
    assert out.shape == (B, k, dim)
    (out * torch.randn_like(out)).sum().backward()
    for name, param in gafa.named_parameters():
        assert param.grad is not None, name
        assert torch.isfinite(param.grad).all(), name
        assert param.grad.abs().sum() > 0, name
    assert f.grad is not None and torch.isfinite(f.grad).all()
    if gafa.blocks[0].uses_neighbours:
        assert F_obj.grad.abs().sum() > 0
    else:
        assert F_obj.grad is None


def test_full_dim256_official_k():
    f, p, F_obj, pts = _inputs(256)
    out = GAFA(FullBlock, 256, [16, 32])(f, p, F_obj, pts)
    assert out.shape == (B, k, 256) and torch.isfinite(out).all() and (out >= 0).all()


def _reference_block(blk, f, p, F_obj, pts, K):
    """Naive restatement of one official block, with every intermediate materialised."""
    d = ((p[:, :, None] - pts[:, None]) ** 2).sum(-1).sqrt()
    idx = d.argsort(-1)[..., :K]
    xyz = torch.stack([pts[b][idx[b]] for b in range(B)])
    feat = torch.stack([F_obj[b][idx[b]] for b in range(B)])
    q = blk.fc_in(f.transpose(1, 2)).transpose(1, 2)
    g = blk.fc_delta_1(torch.cat([feat, blk.fc_delta(p[:, :, None] - xyz)], -1))
    sim = F.cosine_similarity(q[:, :, None].repeat(1, 1, K, 1), g, dim=-1)
    w = torch.softmax(sim / 5.0, dim=2)
    f = torch.relu((w[..., None] * g).sum(2) + f)
    e = blk.fc_delta_abs(p) + blk.fc_delta_l(p[:, :, None] - p[:, None]).mean(2)
    fbar = f.mean(1, keepdim=True).repeat(1, f.shape[1], 1)
    f = torch.relu(blk.fuse_mlp(torch.cat([f, fbar, e], -1).transpose(1, 2)).transpose(1, 2) + f)
    return torch.relu(f + blk.out_mlp(f))


@pytest.mark.parametrize("train", [True, False])
def test_full_matches_reference(train):
    torch.manual_seed(1)
    gafa = GAFA(FullBlock, 64, [8, 16]).train(train)
    if not train:  # non-trivial running statistics
        for m in gafa.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    f, p, F_obj, pts = _inputs(64)
    with torch.no_grad():
        ours = gafa(f, p, F_obj, pts)
        ref = f
        for blk, K in zip(gafa.blocks, [8, 16]):
            ref = _reference_block(blk, ref, p, F_obj, pts, K)
    torch.testing.assert_close(ours, ref, atol=1e-5, rtol=1e-5)


def test_official_key_names():
    keys = set(GAFA(FullBlock, 256, [16, 32]).state_dict())
    assert "blocks.1.fc_in.1.running_mean" in keys
    assert "blocks.0.fuse_mlp.4.weight" in keys
    assert "blocks.0.fc_delta_l.4.bias" in keys
    assert {key.split(".")[2] for key in keys} == {
        "fc_in",
        "fc_delta",
        "fc_delta_1",
        "fc_delta_l",
        "fc_delta_abs",
        "fuse_mlp",
        "out_mlp",
    }


def test_knn_ordering():
    g = torch.Generator().manual_seed(3)
    pts = torch.randn(2, 50, 3, generator=g)
    q = torch.randn(2, 7, 3, generator=g)
    idx = knn(q, pts, 10).idx
    assert idx.shape == (2, 7, 10)
    for b in range(2):
        for i in range(7):
            d = [float(((q[b, i] - pts[b, j]) ** 2).sum()) for j in range(50)]
            assert idx[b, i].tolist() == sorted(range(50), key=d.__getitem__)[:10]


def test_bad_inputs():
    f, p, F_obj, pts = _inputs(64)
    with pytest.raises(ValueError, match="dim=0"):
        GAFA(GlobalOnlyBlock, 0, 16)
    for bad in (0, -1, [16, 0], [], "16", [16, 2.5], True):
        with pytest.raises(ValueError, match="K="):
            GAFA(FullBlock, 64, bad)
    gafa = GAFA(FullBlock, 64, [16, N + 1])
    with pytest.raises(ValueError, match="K=.*N=256"):
        gafa(f, p, F_obj, pts)
    gafa = GAFA(FullBlock, 64, 8)
    with pytest.raises(ValueError, match="^f:"):
        gafa(f[..., :32], p, F_obj, pts)
    with pytest.raises(ValueError, match="^p:"):
        gafa(f, p[:, :5], F_obj, pts)
    with pytest.raises(ValueError, match="^F_obj:"):
        gafa(f, p, F_obj[..., :32], pts)
    with pytest.raises(ValueError, match="^pts:"):
        gafa(f, p, F_obj, pts[:, :100])


@pytest.mark.parametrize("variant", ["full", "local", "global", "vanilla", "none"])
def test_network_configs_of_earlier_checkpoints_are_upgraded(variant: str) -> None:
    """A checkpoint written before the variants became classes stored ``gafa: {variant: ...}``; reading it
    gives the config that ``model/gafa=<variant>`` composes today (so eval, predict and resume take it)."""
    from omegaconf import OmegaConf

    from agpose.checkpoint import upgrade_net_config

    today = compose("train", [f"model/gafa={variant}", "dim=64", "K=[8,16]"]).model.net
    old = {**OmegaConf.to_container(today, resolve=True), "gafa": {"_target_": "agpose.models.gafa.GAFA",
           "variant": variant, "dim": 64, "K": [8, 16]}}  # fmt: skip
    assert upgrade_net_config(old) == OmegaConf.to_container(today, resolve=True)
