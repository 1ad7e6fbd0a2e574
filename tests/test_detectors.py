"""The keypoint detectors: every option of ``conf/model/detector/`` against the contract of
:class:`agpose.models.detectors.KeypointDetector`; IAKD and the FPS baseline against their definitions."""

from functools import partial

import pytest
import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate

from agpose.config import compose, options
from agpose.models.detectors import IAKD, FPSDetector, KeypointDetector
from agpose.models.layers import count_parameters

B, N = 2, 256

PRESETS = {
    "official": {},
    "paper": dict(num_blocks=1, norm_first=False, self_attention=False, ffn=False),
}


DETECTORS = options("model/detector")


def build(detector: str, kpt: int, dim: int, *overrides: str) -> KeypointDetector:
    """The detector of ``model/detector=<detector>`` with the top-level ``kpt`` and ``dim``, as a run builds it."""
    cfg = compose("train", [f"model/detector={detector}", f"kpt={kpt}", f"dim={dim}", *overrides])
    det = instantiate(cfg.model.net.detector)
    assert isinstance(det, KeypointDetector), f"{detector}: {type(det).__name__} is not a KeypointDetector"
    return det


def test_the_table3_detectors_are_options() -> None:
    assert {"iakd", "fps"} <= set(DETECTORS)


def _inputs(dim, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, N, dim, generator=g), torch.randn(B, N, 3, generator=g) * 0.1


def test_iakd_param_count():
    assert count_parameters(IAKD()) == 2_662_400


@pytest.mark.parametrize("kpt,dim", [(96, 256), (16, 64), (4, 32), (1, 16)])
@pytest.mark.parametrize("preset", PRESETS)
def test_fps_matches_iakd_param_count(kpt, dim, preset):
    kw = dict(PRESETS[preset], heads=4 if dim % 4 == 0 else 1)
    iakd = count_parameters(IAKD(kpt, dim, **kw))
    fps = count_parameters(FPSDetector(kpt, dim, kw.get("num_blocks", 4), partial(IAKD, **kw)))
    assert abs(fps - iakd) / iakd < 0.01


@pytest.mark.parametrize("preset", PRESETS)
def test_iakd_and_fps_shapes_in_both_presets(preset):
    kw = PRESETS[preset]
    for det in (IAKD(16, 64, **kw), FPSDetector(16, 64, kw.get("num_blocks", 4), partial(IAKD, **kw))):
        out = det(*_inputs(64))
        assert out["heatmap"].shape == (B, 16, N) and out["queries"].shape == (B, 16, 64), det


@pytest.mark.parametrize("detector", DETECTORS)
def test_shapes_and_gradients(detector):
    kpt, dim = 16, 64
    det = build(detector, kpt, dim)
    feats, pts = _inputs(dim)
    feats.requires_grad_(True)
    out = det(feats, pts)
    assert out["heatmap"].shape == (B, kpt, N)
    assert out["keypoints"].shape == (B, kpt, 3)
    assert out["keypoint_features"].shape == (B, kpt, dim)
    assert out["queries"].shape == (B, kpt, dim)
    loss = sum((v * torch.randn_like(v)).sum() for v in out.values() if v.requires_grad)
    loss.backward()
    for name, param in det.named_parameters():
        assert param.grad is not None, name
        assert torch.isfinite(param.grad).all() and param.grad.abs().sum() > 0, name
    assert torch.isfinite(feats.grad).all()


@pytest.mark.parametrize("detector", DETECTORS)
def test_heatmap_rows_and_convex_keypoints(detector):
    det = build(detector, 32, 64)
    feats, pts = _inputs(64, seed=1)
    out = det(feats, pts)
    torch.testing.assert_close(out["heatmap"].sum(-1), torch.ones(B, 32))
    assert (out["heatmap"] >= 0).all()
    lo, hi = pts.min(1, keepdim=True).values, pts.max(1, keepdim=True).values
    assert ((out["keypoints"] >= lo - 1e-6) & (out["keypoints"] <= hi + 1e-6)).all()
    torch.testing.assert_close(out["keypoints"], torch.bmm(out["heatmap"], pts))


def test_iakd_heatmap_is_cosine_softmax():
    det = IAKD(8, 32, num_blocks=1).eval()
    feats, pts = _inputs(32)
    out = det(feats, pts)
    q = out["queries"]
    cos = torch.nn.functional.cosine_similarity(q[:, :, None], feats[:, None], dim=-1, eps=0)
    torch.testing.assert_close(out["heatmap"], torch.softmax(cos / 0.1, -1), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(out["keypoint_features"], torch.bmm(out["heatmap"], feats))


def test_fps_keypoints_are_cloud_points():
    det = FPSDetector(32, 64)
    feats, pts = _inputs(64, seed=2)
    pts[:, 5] = 0.001  # |p|^2 <= 1e-3: never picked (PointNet++ semantics), except index 0
    out = det(feats, pts)
    idx = out["heatmap"].argmax(-1)
    assert (idx[:, 0] == 0).all()
    assert (idx != 5).all()
    for b in range(B):
        assert len(set(idx[b].tolist())) == 32
    torch.testing.assert_close(out["keypoints"], torch.gather(pts, 1, idx[..., None].expand(-1, -1, 3)))
    assert ((out["heatmap"] == 0) | (out["heatmap"] == 1)).all()
    selected = torch.gather(feats, 1, idx[..., None].expand(-1, -1, 64))
    torch.testing.assert_close(out["keypoint_features"], det.mlp(selected))


def test_fps_is_farthest_first():
    # brute force: each new index maximises the distance to the already chosen set
    det = FPSDetector(10, 8, matches=partial(IAKD, heads=1))
    feats, pts = _inputs(8, seed=4)
    idx = det(feats, pts)["heatmap"].argmax(-1)
    for b in range(B):
        chosen = [0]
        for _ in range(9):
            d = ((pts[b][:, None] - pts[b][chosen][None]) ** 2).sum(-1).min(1).values
            d[(pts[b] ** 2).sum(-1) <= 1e-3] = -1
            chosen.append(int(d.argmax()))
        assert idx[b].tolist() == chosen


@pytest.mark.parametrize("detector", DETECTORS)
def test_bad_inputs(detector):
    with pytest.raises(InstantiationException, match="kpt=0"):
        build(detector, 0, 64)
    with pytest.raises(InstantiationException, match="dim=0"):
        build(detector, 4, 0)
    det = build(detector, 16, 64)
    feats, pts = _inputs(64)
    with pytest.raises(ValueError, match="N=8.*kpt=16"):
        det(feats[:, :8], pts[:, :8])
    with pytest.raises(ValueError, match="^features:"):
        det(feats[..., :32], pts)
    with pytest.raises(ValueError, match="^features:"):
        det(feats[0], pts)
    with pytest.raises(ValueError, match="^pts:"):
        det(feats, pts[:, :100])
    with pytest.raises(ValueError, match="^pts:"):
        det(feats, pts[..., :2])


def test_fps_configs_of_earlier_checkpoints_are_upgraded() -> None:
    """A checkpoint written while FPS took IAKD's options itself stored ``detector: {heads, ffn_dim, ...}``; reading
    it gives the config that ``model/detector=fps`` composes today, which builds an FPS of the same size."""
    from omegaconf import OmegaConf

    from agpose.checkpoint import upgrade_net_config

    today = OmegaConf.to_container(compose("train", ["model/detector=fps", "kpt=16", "dim=64"]).model.net, resolve=True)
    old_detector = {"_target_": "agpose.models.detectors.FPSDetector", "kpt": 16, "dim": 64, "num_blocks": 4,
                    "heads": 4, "ffn_dim": 256}  # fmt: skip
    upgraded = upgrade_net_config({**today, "detector": old_detector})["detector"]
    assert upgraded == {
        "_target_": "agpose.models.detectors.FPSDetector", "kpt": 16, "dim": 64, "num_blocks": 4,
        "matches": {"_target_": "agpose.models.detectors.IAKD", "_partial_": True, "num_blocks": 4, "heads": 4,
                    "ffn_dim": 256},
    }  # fmt: skip
    assert count_parameters(instantiate(upgraded)) == count_parameters(instantiate(today["detector"]))
