"""agpose.ops.points against literal, loop-by-loop transcriptions of the PointNet++ CUDA kernels."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from agpose.ops import ball_query, farthest_point_sample, gather_points, knn, three_interpolate, three_nn

pytestmark = pytest.mark.numeric  # also run under the second floating-point setting (tests/test_float_environments.py)

F32 = np.float32


# ------------------------------------------------------------------------------ brute-force references
def _d2(p, q) -> np.float32:
    """Squared distance in float32, in the kernels' order ((dx*dx + dy*dy) + dz*dz)."""
    dx, dy, dz = F32(p[0]) - F32(q[0]), F32(p[1]) - F32(q[1]), F32(p[2]) - F32(q[2])
    return F32(F32(F32(dx * dx) + F32(dy * dy)) + F32(dz * dz))


def ref_fps(xyz: np.ndarray, m: int) -> list[int]:
    """furthest_point_sampling_kernel for one batch item: per-thread scan, then the shared-memory tree."""
    n = len(xyz)
    threads = max(min(1 << int(math.log(float(n)) / math.log(2.0)), 512), 1)
    temp = [F32(1e10)] * n
    old, out = 0, [0]
    for _ in range(1, m):
        dists, dists_i = [], []
        for tid in range(threads):
            best, besti = F32(-1), 0
            for k in range(tid, n, threads):
                x, y, z = (F32(v) for v in xyz[k])
                mag = F32(F32(x * x + y * y) + z * z)
                if float(mag) <= 1e-3:  # float promoted to double, as in C
                    continue
                d2 = min(_d2(xyz[k], xyz[old]), temp[k])
                temp[k] = d2
                besti = k if d2 > best else besti
                best = d2 if d2 > best else best
            dists.append(best)
            dists_i.append(besti)
        half = threads // 2
        while half >= 1:
            for tid in range(half):
                v1, v2 = dists[tid], dists[tid + half]
                i1, i2 = dists_i[tid], dists_i[tid + half]
                dists[tid] = max(v1, v2)
                dists_i[tid] = i2 if v2 > v1 else i1
            half //= 2
        old = dists_i[0]
        out.append(old)
    return out


def ref_plain_fps(xyz: np.ndarray, m: int) -> list[int]:
    """Plain float64 FPS from index 0, no skip rule, first maximum (the synthetic generator's sampling)."""
    pts = xyz.astype(np.float64)
    dist, out = np.full(len(pts), np.inf), [0]
    for _ in range(1, m):
        d = pts - pts[out[-1]]
        np.minimum(dist, (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2], out=dist)
        out.append(int(dist.argmax()))
    return out


def ref_ball_query(xyz: np.ndarray, new_xyz: np.ndarray, radius: float, nsample: int) -> np.ndarray:
    idx = np.zeros((len(new_xyz), nsample), dtype=np.int64)  # the wrapper zero-initialises
    r2 = F32(F32(radius) * F32(radius))
    for j, c in enumerate(new_xyz):
        cnt = 0
        for k in range(len(xyz)):
            if cnt >= nsample:
                break
            if _d2(c, xyz[k]) < r2:
                if cnt == 0:
                    idx[j, :] = k
                idx[j, cnt] = k
                cnt += 1
    return idx


def ref_three_nn(unknown: np.ndarray, known: np.ndarray):
    dist = np.zeros((len(unknown), 3), dtype=np.float32)
    idx = np.zeros((len(unknown), 3), dtype=np.int64)
    for j, u in enumerate(unknown):
        b1 = b2 = b3 = 1e40
        i1 = i2 = i3 = 0
        for k in range(len(known)):
            d = float(_d2(u, known[k]))
            if d < b1:
                b3, i3, b2, i2, b1, i1 = b2, i2, b1, i1, d, k
            elif d < b2:
                b3, i3, b2, i2 = b2, i2, d, k
            elif d < b3:
                b3, i3 = d, k
        dist[j] = [np.inf if b >= 1e39 else b for b in (b1, b2, b3)]  # float(1e40) overflows to inf
        idx[j] = [i1, i2, i3]
    # pointnet2_utils.three_nn returns sqrt(dist2); CUDA's sqrtf is correctly rounded.
    return np.sqrt(dist.astype(np.float64)).astype(np.float32), idx


# --------------------------------------------------------------------------------------------- clouds
def _cloud(b: int, n: int, seed: int, ties: bool = True) -> torch.Tensor:
    """Random clouds with exact ties (grid values), duplicates and points near the origin."""
    g = torch.Generator().manual_seed(seed)
    x = (torch.rand(b, n, 3, generator=g) - 0.5) * 0.2
    if ties:
        grid = torch.randint(-4, 5, (b, n // 3, 3), generator=g).float() * 0.02
        x[:, : n // 3] = grid  # many exactly equal distances
        x[:, n // 3 : n // 3 + 5] = x[:, 3:8]  # duplicates
        x[:, -6:] = torch.rand(b, 6, 3, generator=g) * 0.02  # |x|^2 <= 1e-3: skipped by FPS
    return x


# ------------------------------------------------------------------------------------------------ FPS
@pytest.mark.parametrize("n,m,seed", [(70, 20, 0), (100, 100, 1), (37, 12, 2), (600, 40, 3)])
def test_fps_matches_kernel(n, m, seed):
    xyz = _cloud(2, n, seed)
    got = farthest_point_sample(xyz, m)
    assert got.shape == (2, m) and got.dtype == torch.int64
    for bi in range(2):
        assert got[bi].tolist() == ref_fps(xyz[bi].numpy(), m)


def test_fps_skip_rule_and_start():
    xyz = _cloud(1, 50, 7)
    xyz[0, 0] = 0.0  # index 0 is still the first pick
    threads = torch.get_num_threads()
    got = farthest_point_sample(xyz, 30)[0].tolist()
    assert torch.get_num_threads() == threads  # the single-threaded CPU loop restores the setting
    assert got[0] == 0
    mag = (xyz[0] ** 2).sum(-1)
    assert all(mag[i] > 1e-3 for i in got[1:])
    assert got == ref_fps(xyz[0].numpy(), 30)


def test_fps_threshold_compared_in_double():
    # |p|^2 rounds to float32(1e-3), which is slightly above the double 1e-3: the kernel keeps p.
    # (A float32 comparison with 1e-3 would skip it.)
    xyz = torch.zeros(1, 8, 3)
    xyz[0, 1, 0], xyz[0, 1, 1] = 0.03, float(np.float32(0.010000001))
    x, y = xyz[0, 1, 0], xyz[0, 1, 1]
    assert float(x * x + y * y) == float(np.float32(1e-3)) > 1e-3
    assert farthest_point_sample(xyz, 2)[0].tolist() == [0, 1] == ref_fps(xyz[0].numpy(), 2)
    xyz[0, 1, 1] = 0.0099  # now below the threshold: never picked, every step falls back to 0
    assert farthest_point_sample(xyz, 2)[0].tolist() == [0, 0] == ref_fps(xyz[0].numpy(), 2)


def test_fps_all_points_skipped_and_repeats():
    xyz = torch.full((1, 10, 3), 0.001)
    assert farthest_point_sample(xyz, 4).tolist() == [[0, 0, 0, 0]]
    # More picks than distinct valid points: repeats follow the kernel's reduction order.
    xyz = torch.tensor([[[0.5, 0, 0], [0.5, 0, 0], [-0.5, 0, 0], [0, 0.5, 0], [0, 0.5, 0]]])
    assert farthest_point_sample(xyz, 5)[0].tolist() == ref_fps(xyz[0].numpy(), 5)


def test_fps_float64_without_skip_rule():
    # the synthetic generator's mode: float64 distances, points near the origin are candidates too
    xyz = _cloud(2, 300, 5, ties=False).double()
    xyz[:, 7] = 1e-3  # |p|^2 <= 1e-3: skipped by the kernel, a candidate here
    xyz[:, 8] = xyz[:, 9] + 1e-12  # distinct in float64, equal in float32
    got = farthest_point_sample(xyz, 150, dtype=torch.float64, min_sq_norm=None)
    for bi in range(2):
        assert got[bi].tolist() == ref_plain_fps(xyz[bi].numpy(), 150)
    assert farthest_point_sample(xyz, 150).tolist() == farthest_point_sample(xyz.float(), 150).tolist()


def test_fps_errors():
    xyz = torch.rand(2, 10, 3)
    with pytest.raises(ValueError, match="npoint"):
        farthest_point_sample(xyz, 11)
    with pytest.raises(ValueError, match="npoint"):
        farthest_point_sample(xyz, 0)
    with pytest.raises(ValueError, match="xyz"):
        farthest_point_sample(torch.rand(10, 3), 2)
    with pytest.raises(ValueError, match="xyz"):
        farthest_point_sample(torch.rand(2, 10, 4), 2)
    with pytest.raises(ValueError, match="dtype"):
        farthest_point_sample(xyz, 2, dtype=torch.float16)


# ----------------------------------------------------------------------------------------- ball query
@pytest.mark.parametrize("radius,nsample", [(0.05, 8), (0.03, 16), (0.5, 4), (0.05, 200), (1e-4, 5)])
def test_ball_query_matches_kernel(radius, nsample):
    xyz = _cloud(2, 90, 11)
    g = torch.Generator().manual_seed(5)
    centres = torch.cat([xyz[:, :20], (torch.rand(2, 10, 3, generator=g) - 0.5) * 0.3], dim=1)
    got = ball_query(xyz, centres, radius, nsample)
    assert got.shape == (2, 30, nsample) and got.dtype == torch.int64
    for bi in range(2):
        np.testing.assert_array_equal(
            got[bi].numpy(), ref_ball_query(xyz[bi].numpy(), centres[bi].numpy(), radius, nsample)
        )


def test_ball_query_boundary_and_empty():
    xyz = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0], [0.05, 0, 0], [3.0, 0, 0]]])
    centres = torch.tensor([[[0.0, 0, 0], [10.0, 0, 0]]])
    got = ball_query(xyz, centres, 0.1, 5)
    # d2 == r*r (point 1) is outside (strict <); padding repeats the first found; empty ball -> zeros.
    ref = ref_ball_query(xyz[0].numpy(), centres[0].numpy(), 0.1, 5)
    np.testing.assert_array_equal(got[0].numpy(), ref)
    assert got[0, 1].tolist() == [0] * 5


def test_ball_query_errors():
    xyz, c = torch.rand(2, 10, 3), torch.rand(2, 4, 3)
    with pytest.raises(ValueError, match="nsample"):
        ball_query(xyz, c, 0.1, 0)
    with pytest.raises(ValueError, match="radius"):
        ball_query(xyz, c, 0.0, 4)
    with pytest.raises(ValueError, match="centres"):
        ball_query(xyz, torch.rand(3, 4, 3), 0.1, 4)
    with pytest.raises(ValueError, match="centres"):
        ball_query(xyz, torch.rand(2, 4, 2), 0.1, 4)


# ------------------------------------------------------------------------------------------ gathering
def test_gather_points():
    x = torch.randn(2, 7, 5, requires_grad=True)
    idx2 = torch.tensor([[0, 6, 6], [1, 2, 3]])
    idx3 = torch.randint(0, 7, (2, 3, 4))
    g2, g3 = gather_points(x, idx2), gather_points(x, idx3)
    assert g2.shape == (2, 3, 5) and g3.shape == (2, 3, 4, 5)
    for bi in range(2):
        assert torch.equal(g2[bi], x[bi, idx2[bi]])
        assert torch.equal(g3[bi], x[bi, idx3[bi]])
    g2.sum().backward()
    assert x.grad[0, 6].tolist() == [2.0] * 5  # repeated indices accumulate
    with pytest.raises(ValueError, match="idx"):
        gather_points(x, torch.zeros(2, 3, 4, 5, dtype=torch.long))
    with pytest.raises(ValueError, match="idx"):
        gather_points(x, torch.zeros(2, 3))
    with pytest.raises(ValueError, match="x"):
        gather_points(torch.zeros(7, 5), idx2)


# ------------------------------------------------------------------------------------------------ kNN
@pytest.mark.parametrize("k", [1, 5, 60])
def test_knn_matches_gafa_argsort(k):
    ref = _cloud(2, 60, 21)
    query = torch.cat([ref[:, :4], ref[:, :4] + 0.01, torch.rand(2, 4, 3) * 0.1], dim=1)
    dist, idx = knn(query, ref, k)
    assert dist.shape == idx.shape == (2, 12, k) and idx.dtype == torch.int64
    full = torch.norm(query.unsqueeze(2) - ref.unsqueeze(1), dim=3)  # as GAFA computes it
    for bi in range(2):
        for i in range(12):
            row = full[bi, i].tolist()
            order = sorted(range(60), key=lambda j: (row[j], j))[:k]  # ascending, ties by index
            assert idx[bi, i].tolist() == order
            assert dist[bi, i].tolist() == [row[j] for j in order]


def test_knn_errors():
    with pytest.raises(ValueError, match="k"):
        knn(torch.rand(1, 3, 3), torch.rand(1, 5, 3), 6)
    with pytest.raises(ValueError, match="k"):
        knn(torch.rand(1, 3, 3), torch.rand(1, 5, 3), 0)
    with pytest.raises(ValueError, match="ref"):
        knn(torch.rand(1, 3, 3), torch.rand(2, 5, 3), 2)


# ------------------------------------------------------------------------------------ 3-NN interpolation
@pytest.mark.parametrize("m", [1, 2, 3, 25])
def test_three_nn_matches_kernel(m):
    unknown = _cloud(2, 40, 31)
    known = unknown[:, : max(m - 2, 0)]
    known = torch.cat([known, _cloud(2, 40, 32)[:, :2]], dim=1)[:, :m]
    dist, idx = three_nn(unknown, known)
    assert dist.shape == idx.shape == (2, 40, 3) and idx.dtype == torch.int64
    for bi in range(2):
        rd, ri = ref_three_nn(unknown[bi].numpy(), known[bi].numpy())
        np.testing.assert_array_equal(idx[bi].numpy(), ri)
        np.testing.assert_array_equal(dist[bi].numpy(), rd)


def test_three_interpolate_and_fp_weights():
    g = torch.Generator().manual_seed(3)
    unknown, known = _cloud(2, 30, 41), _cloud(2, 12, 42)
    feats = torch.randn(2, 12, 6, generator=g, requires_grad=True)
    dist, idx = three_nn(unknown, known)
    recip = 1.0 / (dist + 1e-8)
    weight = recip / recip.sum(dim=2, keepdim=True)
    out = three_interpolate(feats, idx, weight)
    assert out.shape == (2, 30, 6)
    f = feats.detach()
    for bi in range(2):
        for j in range(30):
            i0, i1, i2 = idx[bi, j].tolist()
            w0, w1, w2 = weight[bi, j]
            expect = f[bi, i0] * w0 + f[bi, i1] * w1 + f[bi, i2] * w2
            assert torch.equal(out[bi, j], expect)
    out.sum().backward()
    assert torch.allclose(feats.grad.sum(), torch.tensor(360.0), atol=1e-4)  # weights sum to 1
    with pytest.raises(ValueError, match="weight"):
        three_interpolate(feats, idx, weight[..., :2])
    with pytest.raises(ValueError, match="known"):
        three_nn(unknown, torch.zeros(2, 0, 3))
