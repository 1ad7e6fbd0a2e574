"""PointNet2MSG: official layout (parameter counts, key mapping), forward semantics, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agpose.models.pointnet2 import PointNet2MSG, official_key_map, official_to_ours
from test_ops_points import ref_ball_query, ref_fps, ref_three_nn


def _nparams(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.fixture(scope="module")
def model() -> PointNet2MSG:
    torch.manual_seed(0)
    return PointNet2MSG()


def test_parameter_counts(model):
    assert _nparams(model) == 1_307_808
    assert _nparams(model.sa) == 221_856
    assert _nparams(model.fp) == 1_085_952
    assert [_nparams(m) for m in model.sa] == [1_888, 10_944, 42_368, 166_656]
    assert [_nparams(m) for m in model.fp] == [49_664, 148_480, 230_400, 657_408]
    assert all(m.bias is None for m in model.modules() if isinstance(m, torch.nn.Conv2d))
    bns = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert len(bns) == 32 and all(bool((b.weight == 1).all() and (b.bias == 0).all()) for b in bns)
    assert model.out_channels == 128


def test_official_key_map(model):
    km = official_key_map()
    ours = model.state_dict()
    assert len(km) == len(ours) == 192
    assert sorted(km.values()) == sorted(ours)
    # Official names and shapes (SharedMLP -> layer{l} -> conv / normlayer.bn), as built in Net.
    expected = {
        "pts_extractor.SA_modules.0.mlps.0.layer0.conv.weight": (16, 3, 1, 1),
        "pts_extractor.SA_modules.1.mlps.1.layer0.conv.weight": (32, 67, 1, 1),
        "pts_extractor.SA_modules.3.mlps.1.layer0.conv.weight": (128, 259, 1, 1),
        "pts_extractor.SA_modules.3.mlps.0.layer2.normlayer.bn.running_var": (256,),
        "pts_extractor.FP_modules.0.mlp.layer0.conv.weight": (128, 256, 1, 1),
        "pts_extractor.FP_modules.1.mlp.layer0.conv.weight": (256, 320, 1, 1),
        "pts_extractor.FP_modules.2.mlp.layer0.conv.weight": (256, 640, 1, 1),
        "pts_extractor.FP_modules.3.mlp.layer0.conv.weight": (512, 768, 1, 1),
        "pts_extractor.FP_modules.3.mlp.layer1.normlayer.bn.num_batches_tracked": (),
    }
    for key, shape in expected.items():
        assert tuple(ours[km[key]].shape) == shape
        assert official_to_ours(key) == km[key]
    assert official_to_ours("pts_extractor.FP_modules.3.mlp.layer1.normlayer.bn.bias") == "fp.3.mlp.1.bn.bias"
    assert official_key_map("", "pts.")["SA_modules.0.mlps.1.layer2.conv.weight"] == "pts.sa.0.mlps.1.2.conv.weight"
    with pytest.raises(KeyError):
        official_to_ours("rgb_extractor.final.0.weight")


def test_forward_shape_grad_and_determinism(model):
    g = torch.Generator().manual_seed(1)
    pts = (torch.rand(2, 520, 3, generator=g) - 0.5) * 0.2
    model.train()
    out = model(pts)
    assert out.shape == (2, 520, 128)
    out.square().mean().backward()
    grads = [p.grad for p in model.parameters()]
    assert all(gr is not None and torch.isfinite(gr).all() for gr in grads)
    assert any(gr.abs().sum() > 0 for gr in grads)
    model.zero_grad(set_to_none=True)
    model.eval()
    with torch.no_grad():
        a, b = model(pts), model(pts)
        single = model(pts[1:])
    assert torch.equal(a, b)
    assert torch.allclose(a[1:], single, atol=1e-5)  # batch items are independent in eval mode
    assert torch.isfinite(a).all()


def test_bad_inputs(model):
    with pytest.raises(ValueError, match="N=511"):
        model(torch.rand(1, 511, 3))
    with pytest.raises(ValueError, match="pts"):
        model(torch.rand(1, 600, 6))
    with pytest.raises(ValueError, match="pts"):
        model(torch.rand(600, 3))
    with pytest.raises(ValueError, match="use_xyz"):
        PointNet2MSG(use_xyz=False)
    with pytest.raises(ValueError, match="npoints"):
        PointNet2MSG(npoints=(512, 256, 128))


# ------------------------------------------------------------------ forward vs a per-point reference
def _ref_mlp(seq: torch.nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """(C_in, K) -> (C_out, K) through ConvBNReLU layers in eval mode, written out by hand."""
    for layer in seq:
        w = layer.conv.weight[:, :, 0, 0]
        bn = layer.bn
        x = w @ x
        x = (x - bn.running_mean[:, None]) / torch.sqrt(bn.running_var[:, None] + bn.eps)
        x = torch.relu(x * bn.weight[:, None] + bn.bias[:, None])
    return x


def _ref_forward(net: PointNet2MSG, pts: torch.Tensor) -> torch.Tensor:
    """One cloud (N, 3) -> (N, C): official SA / FP semantics, centre by centre."""
    xyz, feats = [pts], [None]
    for sa in net.sa:
        x, f = xyz[-1], feats[-1]
        centres = x[ref_fps(x.numpy(), sa.npoint)]
        outs = []
        for radius, nsample, mlp in zip(sa.radii, sa.nsamples, sa.mlps):
            idx = ref_ball_query(x.numpy(), centres.numpy(), radius, nsample)
            cols = []
            for j in range(len(centres)):
                nb = torch.from_numpy(idx[j])
                g = (x[nb] - centres[j]).T  # relative xyz first, then features
                if f is not None:
                    g = torch.cat([g, f[:, nb]], dim=0)
                cols.append(_ref_mlp(mlp, g).max(dim=1).values)
            outs.append(torch.stack(cols, dim=1))
        xyz.append(centres)
        feats.append(torch.cat(outs, dim=0))
    for i in reversed(range(len(net.fp))):
        dist, idx = ref_three_nn(xyz[i].numpy(), xyz[i + 1].numpy())
        recip = 1.0 / (torch.from_numpy(dist) + 1e-8)
        w = recip / recip.sum(dim=1, keepdim=True)
        known = feats[i + 1]
        interp = torch.stack(
            [sum(known[:, int(idx[j, t])] * w[j, t] for t in range(3)) for j in range(len(xyz[i]))], dim=1
        )
        h = interp if feats[i] is None else torch.cat([interp, feats[i]], dim=0)
        feats[i] = _ref_mlp(net.fp[i].mlp, h)
    return feats[0].T


def test_forward_matches_per_point_reference():
    torch.manual_seed(3)
    net = PointNet2MSG(
        npoints=(24, 10),
        radii=((0.04, 0.08), (0.08, 0.16)),
        nsamples=((4, 8), (4, 6)),
        sa_mlps=(((8, 8), (8, 12)), ((16,), (8, 16))),
        fp_mlps=((8, 8), (16,)),
    ).eval()
    for m in net.modules():  # non-trivial BN statistics
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.1, 0.1)
    g = torch.Generator().manual_seed(4)
    pts = (torch.rand(2, 40, 3, generator=g) - 0.5) * 0.2
    pts[:, 5:8] = pts[:, 0:3]  # duplicates
    with torch.no_grad():
        out = net(pts)
        for bi in range(2):
            np.testing.assert_allclose(out[bi].numpy(), _ref_forward(net, pts[bi]).numpy(), rtol=1e-4, atol=1e-6)


# ------------------------------------------- training mode vs the official (B, C, npoint, nsample) layout
def _conv_forward(net: PointNet2MSG, pts: torch.Tensor) -> torch.Tensor:
    """The official computation, layer by layer on ``(B, C, npoint, nsample)``: Conv2d 1x1 + BN2d + ReLU
    modules called as they are, ``[relative xyz | features]`` grouped before the first layer,
    ``F.max_pool2d`` over the neighbourhood, interpolation before the first FP layer."""
    from agpose.ops.points import ball_query, farthest_point_sample, three_interpolate, three_nn

    def group(x, idx):  # (B, C, N), (B, M, K) -> (B, C, M, K)
        b, c, _ = x.shape
        _, m, k = idx.shape
        return torch.gather(x, 2, idx.reshape(b, 1, m * k).expand(b, c, m * k)).reshape(b, c, m, k)

    xyz, feats = [pts], [None]
    for sa in net.sa:
        x, f = xyz[-1], feats[-1]
        fps_idx = farthest_point_sample(x, sa.npoint)
        new_xyz = torch.gather(x, 1, fps_idx[..., None].expand(-1, -1, 3))
        outs = []
        for radius, nsample, mlp in zip(sa.radii, sa.nsamples, sa.mlps):
            idx = ball_query(x, new_xyz, radius, nsample)
            g = group(x.transpose(1, 2), idx) - new_xyz.transpose(1, 2).unsqueeze(-1)
            if f is not None:
                g = torch.cat([g, group(f, idx)], dim=1)
            h = mlp(g)
            outs.append(torch.nn.functional.max_pool2d(h, kernel_size=[1, h.shape[3]]).squeeze(-1))
        xyz.append(new_xyz)
        feats.append(torch.cat(outs, dim=1))
    for i in reversed(range(len(net.fp))):
        dist, idx = three_nn(xyz[i], xyz[i + 1])
        recip = 1.0 / (dist + 1e-8)
        w = recip / recip.sum(dim=2, keepdim=True)
        h = three_interpolate(feats[i + 1].transpose(1, 2), idx, w).transpose(1, 2)
        if feats[i] is not None:
            h = torch.cat([h, feats[i]], dim=1)
        feats[i] = net.fp[i].mlp(h.unsqueeze(-1)).squeeze(-1)
    return feats[0].transpose(1, 2)


def test_training_step_matches_official_layout():
    """Channels-last linear layers = the official Conv2d layout in training mode: outputs, every parameter
    gradient (max-pool ties of padded balls included) and the BatchNorm running statistics."""
    import copy

    torch.manual_seed(5)
    net = PointNet2MSG(
        npoints=(64, 32, 16),
        radii=((0.02, 0.05), (0.05, 0.1), (0.1, 0.2)),
        nsamples=((8, 16), (8, 16), (8, 16)),
        sa_mlps=(((8, 8, 16), (8, 16)), ((16, 32), (16, 32)), ((32,), (32, 32))),
        fp_mlps=((16, 16), (32,), (32, 32)),
    ).train()
    ref = copy.deepcopy(net)
    g = torch.Generator().manual_seed(6)
    pts = (torch.rand(3, 128, 3, generator=g) - 0.5) * 0.2
    pts[:, 100:110] = pts[:, 0:10]  # duplicates
    target = torch.randn(3, 128, 16, generator=g)
    out = net(pts)
    expected = _conv_forward(ref, pts)
    torch.testing.assert_close(out, expected, rtol=1e-4, atol=1e-5)
    (out * target).sum().backward()
    (expected * target).sum().backward()
    for (name, p), q in zip(net.named_parameters(), ref.parameters()):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-3, atol=1e-4, msg=lambda m, name=name: f"{name}: {m}")
    for (name, b), c in zip(net.named_buffers(), ref.buffers()):
        torch.testing.assert_close(b, c, rtol=1e-4, atol=1e-6, msg=lambda m, name=name: f"{name}: {m}")
