import pytest
import torch
from torch import nn

from agpose.models.heads import BinnedNOCSHead, MLPNOCSHead, PoseSizeEstimator, Reconstructor

B, K, D = 2, 12, 256


def _count(m: nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


@pytest.fixture(scope="module")
def feats():
    g = torch.Generator().manual_seed(0)
    return torch.randn(B, K, D, generator=g), torch.randn(B, K, 3, generator=g) * 0.1


def test_parameter_counts():
    assert _count(BinnedNOCSHead()) == 2_304_896
    h = BinnedNOCSHead()
    assert (_count(h.nocs_mlp), _count(h.self_attn_layer), _count(h.atten_mlp)) == (528_128, 791_552, 985_216)
    assert _count(PoseSizeEstimator()) == 2_043_276
    assert _count(Reconstructor()) == 713_886
    assert _count(MLPNOCSHead()) == 256 * 256 + 256 + 256 * 128 + 128 + 128 * 18 + 18
    assert _count(MLPNOCSHead(per_category=False)) == 256 * 256 + 256 + 256 * 128 + 128 + 128 * 3 + 3


def test_binned_head_output_and_buffer(feats):
    torch.manual_seed(0)
    h = BinnedNOCSHead()
    assert "bin_centres" not in h.state_dict()
    assert h.bin_centres[0].item() == -0.4921875 and h.bin_centres[-1].item() == 0.4921875
    f, _ = feats
    out = h(f * 50, torch.tensor([0, 5]))
    assert out.shape == (B, K, 3)
    assert (out > -0.5).all() and (out < 0.5).all()
    out.sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in h.parameters() if p.grad is not None)
    h.eval()
    assert h(f, torch.tensor([1, 2])).shape == (B, K, 3)


def test_binned_head_selects_own_category(feats):
    torch.manual_seed(0)
    h = BinnedNOCSHead(num_categories=6, bins=8).eval()
    f, _ = feats
    cat = torch.tensor([2, 4])
    last = h.atten_mlp[-1]
    bins = 8
    with torch.no_grad():  # (grad mode may pick another conv kernel: compare like with like)
        base = h(f, cat)
        # rows of categories nobody in the batch uses: no effect
        for c in (0, 1, 3, 5):
            last.bias[c * 3 * bins : (c + 1) * 3 * bins] += 10.0 * torch.randn(3 * bins)
        assert torch.equal(h(f, cat), base)
        # row (category 4, coordinate 1, bin 7): only sample 1's y coordinate moves, upwards
        last.bias[(4 * 3 + 1) * bins + 7] += 5.0
        out = h(f, cat)
        # changing a sample's category changes only that sample
        out2 = h(f, torch.tensor([2, 0]))
    assert torch.equal(out[0], base[0])
    assert torch.equal(out[1, :, [0, 2]], base[1, :, [0, 2]])
    assert (out[1, :, 1] > base[1, :, 1]).all()
    assert torch.equal(out2[0], out[0]) and not torch.allclose(out2[1], out[1])


def test_mlp_head(feats):
    torch.manual_seed(0)
    f, _ = feats
    h = MLPNOCSHead()
    cat = torch.tensor([3, 0])
    with torch.no_grad():
        out = h(f, cat)
        h.mlp[-1].bias[3 * 3 + 2] += 1.0  # category 3, z
        out2 = h(f, cat)
    assert torch.allclose(out2[0, :, 2], out[0, :, 2] + 1.0)
    assert torch.equal(out2[0, :, :2], out[0, :, :2]) and torch.equal(out2[1], out[1])
    shared = MLPNOCSHead(per_category=False)
    a, b = shared(f, torch.tensor([0, 0])), shared(f, torch.tensor([5, 1]))
    assert torch.equal(a, b)
    out = h(f, cat)
    assert out.shape == (B, K, 3)
    out.sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in h.parameters())


def test_pose_size_estimator(feats):
    torch.manual_seed(0)
    f, kpts = feats
    nocs = (torch.rand(B, K, 3) - 0.5).requires_grad_()
    est = PoseSizeEstimator()
    kpts = kpts.clone().requires_grad_()
    R, t, s = est(kpts, nocs, f)
    assert R.shape == (B, 3, 3) and t.shape == (B, 3) and s.shape == (B, 3)
    eye = torch.eye(3).expand(B, 3, 3)
    assert torch.allclose(R.transpose(1, 2) @ R, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(B), atol=1e-5)
    (R.sum() + t.sum() + s.sum()).backward()
    assert torch.isfinite(kpts.grad).all() and torch.isfinite(nocs.grad).all()
    assert all(torch.isfinite(p.grad).all() for p in est.parameters())
    # keypoint order does not matter (shared MLPs + mean pooling)
    perm = torch.randperm(K)
    with torch.no_grad():
        R2, t2, s2 = est(kpts[:, perm], nocs[:, perm], f[:, perm])
    assert torch.allclose(R2, R, atol=1e-5) and torch.allclose(t2, t, atol=1e-5)


def test_reconstructor(feats):
    torch.manual_seed(0)
    f, kpts = feats
    kpts = kpts.clone().requires_grad_()
    rec = Reconstructor()
    points, offsets = rec(kpts, f)
    assert points.shape == (B, K * 10, 3) and offsets.shape == (B, K * 10, 3)
    with torch.no_grad():
        _, offsets0 = rec(kpts, f)
    # keypoint-major: rows 10i..10i+9 belong to keypoint i
    assert torch.allclose(points - offsets, kpts.repeat_interleave(10, dim=1))
    assert torch.allclose((points - offsets)[:, 10 * 3 + 7], kpts[:, 3])
    with torch.no_grad():
        rec.shape_decoder[-1].bias[3 * 2 + 1] += 1.0  # offset 2, y
        _, off2 = rec(kpts, f)
    diff = (off2 - offsets0).abs() > 1e-6
    assert diff[:, 2::10, 1].all() and diff.sum() == B * K
    points.sum().backward()
    assert torch.isfinite(kpts.grad).all() and kpts.grad.abs().sum() > 0
    assert Reconstructor(points_per_keypoint=4)(kpts, f)[0].shape == (B, K * 4, 3)


def test_bad_inputs(feats):
    f, kpts = feats
    nocs = torch.zeros(B, K, 3)
    for head in (BinnedNOCSHead(), MLPNOCSHead()):
        with pytest.raises(ValueError, match="category id 6"):
            head(f, torch.tensor([0, 6]))
        with pytest.raises(ValueError, match="category id -1"):
            head(f, torch.tensor([-1, 0]))
        with pytest.raises(ValueError, match=r"category must have shape \(2,\)"):
            head(f, torch.tensor([0, 1, 2]))
        with pytest.raises(ValueError, match="category"):
            head(f, torch.tensor([0.0, 1.0]))
        with pytest.raises(ValueError, match=r"f must have shape.*\(2, 12, 128\)"):
            head(f[..., :128], torch.tensor([0, 1]))
    est = PoseSizeEstimator()
    with pytest.raises(ValueError, match="kpts"):
        est(kpts[..., :2], nocs, f)
    with pytest.raises(ValueError, match="nocs"):
        est(kpts, nocs[:, :5], f)
    with pytest.raises(ValueError, match="f must"):
        est(kpts, nocs, f[:1])
    rec = Reconstructor()
    with pytest.raises(ValueError, match="kpts"):
        rec(kpts.transpose(1, 2), f)
    with pytest.raises(ValueError, match="f must"):
        rec(kpts, f[:, :3])
