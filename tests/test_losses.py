"""Hand-built cases for agpose.losses."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from agpose import losses as L
from agpose.config import options
from agpose.geometry import canonicalize_symmetric
from agpose.models.rotation import rotation_about_y, rotation_about_z

torch.manual_seed(0)


def _random_rotation(b: int, generator: torch.Generator | None = None) -> torch.Tensor:
    q, r = torch.linalg.qr(torch.randn(b, 3, 3, generator=generator, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r, dim1=-2, dim2=-1)).unsqueeze(-2)
    q[torch.det(q) < 0, :, 0] *= -1
    return q.float()


# ------------------------------------------------------------------------------------------ diversity
@pytest.mark.parametrize("form", ["official", "paper"])
def test_diversity_zero_when_far_apart(form):
    kpts = torch.tensor([[[0.0, 0, 0], [0.02, 0, 0], [0, 0.011, 0], [0, 0, 0.5]]])
    assert L.diversity_loss(kpts, th=0.01, form=form).item() == 0.0


def test_diversity_two_coincident_keypoints():
    kpts = torch.zeros(1, 2, 3)
    # official: both ordered pairs give 1, divided by k(k-1) = 2
    assert L.diversity_loss(kpts, 0.01, "official").item() == pytest.approx(1.0)
    # paper: sum over i != j of th1 = 2 * 0.01
    assert L.diversity_loss(kpts, 0.01, "paper").item() == pytest.approx(0.02)


def test_diversity_values_partial_and_batch_mean():
    # k=3: one pair at 4 mm, the third point far away; second sample all far
    a = torch.tensor([[0.0, 0, 0], [0.004, 0, 0], [1.0, 0, 0]])
    b = torch.tensor([[0.0, 0, 0], [0.5, 0, 0], [1.0, 0, 0]])
    kpts = torch.stack([a, b])
    per = L.diversity_loss(kpts, 0.01, "official", reduction="none")
    assert per.tolist() == pytest.approx([2 * 0.6 / 6, 0.0])
    assert L.diversity_loss(kpts, 0.01, "official").item() == pytest.approx(0.1)
    assert L.diversity_loss(kpts, 0.01, "paper", reduction="none").tolist() == pytest.approx([0.012, 0.0])
    # paper = official * th * k (k - 1)
    x = torch.randn(3, 96, 3) * 0.02
    assert L.diversity_loss(x, 0.01, "paper").item() == pytest.approx(
        L.diversity_loss(x, 0.01, "official").item() * 0.01 * 96 * 95, rel=1e-5
    )


@pytest.mark.parametrize("form", ["official", "paper"])
def test_diversity_gradients_finite_with_coincident_keypoints(form):
    kpts = torch.tensor([[[0.0, 0, 0], [0.0, 0, 0], [0.003, 0, 0]]], requires_grad=True)
    L.diversity_loss(kpts, 0.01, form).backward()
    assert torch.isfinite(kpts.grad).all()
    # the 3 mm pair is pushed apart along x
    assert kpts.grad[0, 2, 0] < 0


# ------------------------------------------------------------------------------------------ chamfer
def test_chamfer_hand_case():
    kpts = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0]]])
    pts = torch.tensor([[[0.0, 0, 1], [3.0, 0, 0]]])
    expected = 0.5 * (1.0 + math.sqrt(2.0))
    assert L.chamfer_keypoints_to_points(kpts, pts).item() == pytest.approx(expected)
    assert L.chamfer_keypoints_to_points(kpts, pts, None).item() == pytest.approx(expected)


def test_ocd_ignores_outliers_that_ucd_counts():
    kpts = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0]]])
    # two object points 0.5 away from each keypoint, one outlier exactly on keypoint 0
    pts = torch.tensor([[[0.0, 0.5, 0], [1.0, 0.5, 0], [0.0, 0, 0]]])
    mask = torch.tensor([[True, True, False]])
    assert L.chamfer_keypoints_to_points(kpts, pts, None).item() == pytest.approx(0.25)
    assert L.chamfer_keypoints_to_points(kpts, pts, mask).item() == pytest.approx(0.5)


def test_chamfer_empty_mask_row_is_excluded():
    kpts = torch.zeros(2, 1, 3)
    pts = torch.tensor([[[0.3, 0, 0], [0.0, 0.4, 0]]]).repeat(2, 1, 1)
    mask = torch.tensor([[True, True], [False, False]])
    per = L.chamfer_keypoints_to_points(kpts, pts, mask, reduction="none")
    assert per.tolist() == pytest.approx([0.3, 0.0])
    assert L.chamfer_keypoints_to_points(kpts, pts, mask).item() == pytest.approx(0.3)
    none = L.chamfer_keypoints_to_points(kpts, pts, torch.zeros(2, 2, dtype=torch.bool))
    assert none.item() == 0.0


def test_chamfer_gradients_finite_when_keypoint_on_point():
    kpts = torch.zeros(1, 2, 3, requires_grad=True)
    pts = torch.zeros(1, 4, 3)
    L.chamfer_keypoints_to_points(kpts, pts, torch.ones(1, 4, dtype=torch.bool)).backward()
    assert torch.isfinite(kpts.grad).all()


def test_object_aware_mask_matches_nocs_frame_distance():
    g = torch.Generator().manual_seed(1)
    R = _random_rotation(2, g)
    t = torch.tensor([[0.1, -0.05, 0.6], [0.0, 0.0, 0.8]])
    size = torch.tensor([[0.1, 0.2, 0.1], [0.15, 0.1, 0.15]])
    model = torch.rand(2, 64, 3, generator=g) - 0.5
    scale = size.norm(dim=1)[:, None, None]
    inliers = model[:, :10] + 0.01  # within 0.1 NOCS of the model
    outliers = torch.tensor([[1.0, 1.0, 1.0], [-2.0, 0.0, 0.0]]).expand(2, 2, 3)
    q = torch.cat([inliers, outliers], 1)
    pts = scale * q @ R.transpose(1, 2) + t[:, None]
    mask = L.object_aware_mask(pts, R, t, size, model, th2=0.1)
    assert mask.dtype == torch.bool and mask.shape == (2, 12)
    assert mask[:, :10].all() and not mask[:, 10:].any()
    # with R instead of R^T (the paper's formula taken literally) the inliers would be misjudged
    wrong = L.object_aware_mask(pts, R.transpose(1, 2), t, size, model, th2=0.1)
    assert not torch.equal(wrong, mask)


# ------------------------------------------------------------------------------------------ NOCS
def test_smooth_l1_values():
    d = torch.tensor([0.0, 0.05, 0.1, 0.3, -0.3])
    expected = [0.0, 0.05**2 / 0.2, 0.1**2 / 0.2, 0.3 - 0.05, 0.3 - 0.05]
    assert L.smooth_l1(d, torch.zeros(5), 0.1).tolist() == pytest.approx(expected)


def test_nocs_loss_values_and_transpose_convention():
    # GT: rotation 90 deg about z, t, |s| = 2
    R = rotation_about_z(torch.tensor([math.pi / 2]))
    t = torch.tensor([[0.1, 0.2, 0.6]])
    s = torch.tensor([[2.0, 0.0, 0.0]])
    x_nocs = torch.tensor([[[0.1, 0.0, 0.0], [0.0, 0.2, -0.1]]])
    kpts_cam = 2.0 * x_nocs @ R.transpose(1, 2) + t  # x_cam = |s| R x + t
    torch.testing.assert_close(L.nocs_targets(kpts_cam, R, t, s), x_nocs, atol=1e-6, rtol=0)
    pred = x_nocs + torch.tensor([[[0.05, 0.0, 0.0], [0.0, 0.3, 0.0]]])
    # keypoint 0: 0.05^2 / 0.2; keypoint 1: 0.3 - 0.05; mean over keypoints
    expected = 0.5 * (0.0125 + 0.25)
    assert L.nocs_loss(kpts_cam, pred, R, t, s).item() == pytest.approx(expected, rel=1e-5)


def test_nocs_loss_gradient_reaches_keypoints():
    R = _random_rotation(2)
    t, s = torch.randn(2, 3), torch.rand(2, 3) + 0.1
    kpts = torch.randn(2, 5, 3, requires_grad=True)
    pred = torch.randn(2, 5, 3, requires_grad=True)
    L.nocs_loss(kpts, pred, R, t, s).backward()
    assert kpts.grad.abs().sum() > 0 and torch.isfinite(kpts.grad).all()
    assert pred.grad.abs().sum() > 0


# ------------------------------------------------------------------------------------------ pose
def test_pose_loss_is_per_column():
    R_gt = torch.eye(3)[None]
    R = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))[None]  # 180 deg about z
    t_gt, t = torch.zeros(1, 3), torch.tensor([[3.0, 4.0, 0.0]])
    s_gt, s = torch.zeros(1, 3), torch.tensor([[0.0, 0.0, 1.0]])
    # columns: |(-2,0,0)| = 2, |(0,-2,0)| = 2, 0 -> mean 4/3 (Frobenius would be 2 sqrt 2)
    assert L.pose_loss(R, t, s, R_gt, t_gt, s_gt).item() == pytest.approx(4 / 3 + 5 + 1)
    both = L.pose_loss(
        torch.cat([R, R_gt]),
        torch.cat([t, t_gt]),
        torch.cat([s, s_gt]),
        torch.cat([R_gt, R_gt]),
        torch.cat([t_gt, t_gt]),
        torch.cat([s_gt, s_gt]),
        reduction="none",
    )
    assert both.tolist() == pytest.approx([4 / 3 + 6, 0.0])


def test_pose_loss_gradient_finite_at_exact_match():
    R = torch.eye(3)[None].requires_grad_()
    t = torch.zeros(1, 3, requires_grad=True)
    s = torch.ones(1, 3, requires_grad=True)
    L.pose_loss(R, t, s, torch.eye(3)[None], torch.zeros(1, 3), torch.ones(1, 3)).backward()
    for x in (R, t, s):
        assert torch.isfinite(x.grad).all()


# ------------------------------------------------------------------------------------------ symmetry
def test_symmetric_canonicalisation_makes_losses_invariant_to_y_rotation():
    g = torch.Generator().manual_seed(2)
    B = 4
    R0 = _random_rotation(B, g)
    t = torch.tensor([[0.0, 0.0, 0.6]]).repeat(B, 1)
    s = torch.tensor([[0.08, 0.2, 0.08]]).repeat(B, 1)
    kpts = t[:, None] + 0.05 * torch.randn(B, 8, 3, generator=g)
    kpts_nocs = 0.3 * torch.randn(B, 8, 3, generator=g)
    R_pred, t_pred, s_pred = _random_rotation(B, g), t + 0.01, s * 1.1
    symmetric = torch.zeros(B, dtype=torch.long)  # bottle
    ref = canonicalize_symmetric(R0, symmetric)
    ref_pose = L.pose_loss(R_pred, t_pred, s_pred, ref, t, s, reduction="none")
    ref_nocs = L.nocs_loss(kpts, kpts_nocs, ref, t, s, reduction="none")
    for theta in (0.3, 1.7, -2.5, math.pi):
        R_theta = R0 @ rotation_about_y(torch.full((B,), theta))
        canon = canonicalize_symmetric(R_theta, symmetric)
        torch.testing.assert_close(canon[:, :, 1], R0[:, :, 1], atol=1e-5, rtol=0)  # y axis unchanged
        torch.testing.assert_close(canon, ref, atol=1e-5, rtol=0)
        pose = L.pose_loss(R_pred, t_pred, s_pred, canon, t, s, reduction="none")
        nocs = L.nocs_loss(kpts, kpts_nocs, canon, t, s, reduction="none")
        torch.testing.assert_close(pose, ref_pose, atol=1e-5, rtol=0)
        torch.testing.assert_close(nocs, ref_nocs, atol=1e-5, rtol=0)
        # a non-symmetric category (camera) keeps its yaw, so the loss does change
        camera = torch.full((B,), 2, dtype=torch.long)
        moved = L.pose_loss(R_pred, t_pred, s_pred, canonicalize_symmetric(R_theta, camera), t, s, reduction="none")
        plain = L.pose_loss(R_pred, t_pred, s_pred, R0, t, s, reduction="none")
        assert (moved - plain).abs().max() > 1e-3


# ------------------------------------------------------------------------------------------ recon
def test_reconstruction_loss_hand_case_and_empty_mask():
    pts = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [5.0, 5, 5]]]).repeat(2, 1, 1)
    recon = torch.tensor([[[0.0, 0.5, 0], [1.0, 0, 0]]]).repeat(2, 1, 1)
    mask = torch.tensor([[True, True, False], [False, False, False]])
    # obs->rec: 0.5, 0 -> 0.25; rec->obs: 0.5, 0 -> 0.25; 0.5*0.25 + 0.5*0.25 = 0.25
    per = L.reconstruction_loss(recon, pts, mask, reduction="none")
    assert per.tolist() == pytest.approx([0.25, 0.0])
    # summed over non-empty samples, divided by B (official)
    assert L.reconstruction_loss(recon, pts, mask).item() == pytest.approx(0.125)
    # unmasked: the far point counts
    far = min(math.dist((5, 5, 5), (0, 0.5, 0)), math.dist((5, 5, 5), (1, 0, 0)))
    assert L.reconstruction_loss(recon[:1], pts[:1]).item() == pytest.approx(0.5 * (0.5 + far) / 3 + 0.5 * 0.25)


def test_offset_loss():
    off = torch.tensor([[[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]]])
    assert L.offset_loss(off).item() == pytest.approx(2.5)


# ------------------------------------------------------------------------------------------ weighting
def test_weighted_mean_per_domain():
    v = torch.tensor([1.0, 2.0, 3.0, 10.0])
    dom = torch.tensor([0, 0, 0, 1])
    assert L.weighted_mean(v).item() == pytest.approx(4.0)
    # per-domain means 2 and 10, combined 30:10
    assert L.weighted_mean(v, domain=dom, domain_weights=(30, 10)).item() == pytest.approx((30 * 2 + 10 * 10) / 40)
    # without domain_weights the domains weigh by their sample count: the plain mean
    assert L.weighted_mean(v, domain=dom).item() == pytest.approx(4.0)
    # a domain absent from the batch is left out and the rest renormalised
    assert L.weighted_mean(v[:3], domain=dom[:3], domain_weights=(30, 10)).item() == pytest.approx(2.0)
    # per-sample weights, and invalid samples excluded
    w = torch.tensor([1.0, 0.0, 1.0, 2.0])
    assert L.weighted_mean(v, sample_weight=w).item() == pytest.approx((1 + 3 + 20) / 4)
    valid = torch.tensor([True, True, True, False])
    assert L.weighted_mean(v, valid=valid, domain=dom, domain_weights=(30, 10)).item() == pytest.approx(2.0)
    # no weight at all -> 0, not NaN, even when the excluded values are inf
    assert L.weighted_mean(torch.tensor([float("inf")]), valid=torch.tensor([False])).item() == 0.0


def test_official_mixed_batch_semantics():
    # (30 L_syn + 10 L_real) / 40 on a 30 + 10 batch equals the plain batch mean of per-sample losses
    v = torch.rand(40)
    dom = torch.cat([torch.zeros(30), torch.ones(10)]).long()
    syn, real = v[:30].mean(), v[30:].mean()
    got = L.weighted_mean(v, domain=dom, domain_weights=(30, 10))
    assert got.item() == pytest.approx(((30 * syn + 10 * real) / 40).item(), rel=1e-6)
    assert got.item() == pytest.approx(v.mean().item(), rel=1e-6)


# ------------------------------------------------------------------------------------------ LossSet
def _fake(B=3, k=6, N=50, M=30, g=None, recon=True):
    g = g or torch.Generator().manual_seed(3)
    R = _random_rotation(B, g)
    t = torch.tensor([0.0, 0.0, 0.6]) + 0.01 * torch.randn(B, 3, generator=g)
    size = 0.1 + 0.1 * torch.rand(B, 3, generator=g)
    model = torch.rand(B, M, 3, generator=g) - 0.5
    scale = size.norm(dim=1)[:, None, None]
    q = model[:, torch.randint(M, (N,), generator=g)] + 0.01 * torch.randn(B, N, 3, generator=g)
    q[:, :5] += 1.0  # outliers
    pts = scale * q @ R.transpose(1, 2) + t[:, None]
    batch = dict(
        pts=pts, rotation=R, translation=t, size=size, model_points=model, category=torch.tensor([2, 4, 5])[:B]
    )
    outputs = dict(
        rotation=_random_rotation(B, g).requires_grad_(),
        translation=(t + 0.01).requires_grad_(),
        size=(size * 1.1).requires_grad_(),
        keypoints=(pts[:, :k] + 0.001 * torch.randn(B, k, 3, generator=g)).requires_grad_(),
        keypoints_nocs=(0.2 * torch.randn(B, k, 3, generator=g)).requires_grad_(),
    )
    if recon:
        outputs["reconstruction"] = (pts[:, :20] + 0.01).requires_grad_()
        outputs["reconstruction_offsets"] = (0.01 * torch.randn(B, 20, 3, generator=g)).requires_grad_()
    return outputs, batch


#: The active terms of the paper's and the released loss sets (Table 5; a set not listed here: its terms of
#: non-zero weight in conf/loss/).
ACTIVE_TERMS = {
    "div_ocd": {"cd", "div", "nocs", "pose"},
    "div_ucd": {"cd", "div", "nocs", "pose"},
    "div": {"div", "nocs", "pose"},
    "ocd": {"cd", "nocs", "pose"},
    "none": {"nocs", "pose"},
    "official": {"cd", "div", "nocs", "pose", "recon", "delta"},
}


@pytest.mark.parametrize("name", [n for n in options("loss") if n != "base"])
def test_presets_total_and_terms(name):
    """Every loss set of conf/loss/ (a new one is tested unasked): the total is the weighted sum of its terms,
    whose gradients are finite; the paper's sets have their Table 5 terms."""
    outputs, batch = _fake()
    ls = L.LossSet.from_preset(name)
    active = ACTIVE_TERMS.get(name, set(ls.weights))
    assert set(ls.weights) == active
    out = ls(outputs, batch)
    assert set(out) == {"loss"} | {f"loss_{a}" for a in active}
    total = sum(ls.weights[a] * out[f"loss_{a}"] for a in active)
    assert out["loss"].item() == pytest.approx(total.item(), rel=1e-6)
    out["loss"].backward()
    for v in outputs.values():
        if v.grad is not None:
            assert torch.isfinite(v.grad).all()
    assert outputs["keypoints"].grad.abs().sum() > 0


def test_lossset_terms_match_functions():
    outputs, batch = _fake()
    mask = L.object_aware_mask(
        batch["pts"], batch["rotation"], batch["translation"], batch["size"], batch["model_points"]
    )
    assert not mask[:, :5].any() and mask[:, 5:].float().mean() > 0.9
    ocd = L.LossSet.from_preset("div_ocd")(outputs, batch)
    ucd = L.LossSet.from_preset("div_ucd")(outputs, batch)
    kp, pts = outputs["keypoints"], batch["pts"]
    assert ocd["loss_cd"].item() == pytest.approx(L.chamfer_keypoints_to_points(kp, pts, mask).item())
    assert ucd["loss_cd"].item() == pytest.approx(L.chamfer_keypoints_to_points(kp, pts, None).item())
    assert ocd["loss_cd"].item() > ucd["loss_cd"].item()  # keypoints 0-4 sit on the outliers
    # Table 5 sets: the released diversity term with weight 10; the paper's literal sum is a switch
    assert ocd["loss_div"].item() == pytest.approx(L.diversity_loss(kp, 0.01, "official").item())
    assert L.LossSet.from_preset("div_ocd").weights["div"] == 10.0
    literal = L.LossSet.from_preset("div_ocd", ["loss.terms.div.form=paper", "loss.terms.div.weight=5"])
    assert literal.weights["div"] == 5.0
    assert literal(outputs, batch)["loss_div"].item() == pytest.approx(L.diversity_loss(kp, 0.01, "paper").item())
    # a given pc_mask is used instead of the computed one
    keep_all = dict(batch, pc_mask=torch.ones_like(mask))
    assert L.LossSet.from_preset("div_ocd")(outputs, keep_all)["loss_cd"].item() == pytest.approx(ucd["loss_cd"].item())
    off = L.LossSet.from_preset("official")(outputs, batch)
    assert off["loss_recon"].item() == pytest.approx(L.reconstruction_loss(outputs["reconstruction"], pts, mask).item())


def test_lossset_domain_weights_and_errors():
    outputs, batch = _fake()
    ls = L.LossSet.from_preset("div_ucd", ["loss.domain_weights=[30,10]"])
    per = L.pose_loss(
        outputs["rotation"],
        outputs["translation"],
        outputs["size"],
        batch["rotation"],
        batch["translation"],
        batch["size"],
        reduction="none",
    )
    out = ls(outputs, dict(batch, domain=torch.tensor([0, 0, 1])))
    expected = (30 * per[:2].mean() + 10 * per[2]) / 40
    assert out["loss_pose"].item() == pytest.approx(expected.item(), rel=1e-6)
    out_w = L.LossSet.from_preset("none")(outputs, dict(batch, sample_weight=torch.tensor([1.0, 0.0, 0.0])))
    assert out_w["loss_pose"].item() == pytest.approx(per[0].item(), rel=1e-6)
    outputs_nr, _ = _fake(recon=False)
    with pytest.raises(KeyError, match="reconstruction"):
        L.LossSet.from_preset("official")(outputs_nr, batch)
    with pytest.raises(KeyError, match="model_points"):
        L.LossSet.from_preset("ocd")(outputs, {k: v for k, v in batch.items() if k != "model_points"})
    with pytest.raises(ValueError, match="form must be 'official' or 'paper'"):
        L.LossSet.from_preset("div_ocd", ["loss.terms.div.form=bad"])
    with pytest.raises(ValueError, match="loss.terms.cd: expected"):
        L.LossSet({"cd": {"weight": 1.0}})
    with pytest.raises(ValueError, match=r"loss='div_xcd'.*div_ocd"):
        L.LossSet.from_preset("div_xcd")


def test_loss_configs_are_deltas_on_one_base():
    """conf/loss/base.yaml holds every term with its weight and options; each loss set changes a few of them."""
    import yaml

    from agpose.config import CONFIG_DIR

    base = yaml.safe_load((Path(CONFIG_DIR) / "loss" / "base.yaml").read_text())
    assert set(base["terms"]) >= {"cd", "div", "nocs", "pose", "recon", "delta"}  # the paper's and the released
    for name in options("loss"):
        if name != "base":
            delta = yaml.safe_load((Path(CONFIG_DIR) / "loss" / f"{name}.yaml").read_text())
            assert delta["defaults"] == ["base", "_self_"] and set(delta) <= {"defaults", "terms"}, name
            assert set(delta.get("terms", {})) <= set(base["terms"]), name
    table5 = dict(cd=1.0, div=10.0, nocs=1.0, pose=0.3)
    assert L.LossSet.from_preset("div_ocd").weights == table5
    assert L.LossSet.from_preset("none").weights == dict(nocs=1.0, pose=0.3)
    official = L.LossSet.from_preset("official")
    assert official.weights == dict(cd=2.0, div=10.0, nocs=2.0, pose=0.3, recon=15.0, delta=1.0)
    assert official.terms["div"].form == "official" and not official.terms["cd"].masked
    assert official.terms["recon"].masked
    assert (
        L.LossSet.from_preset("div_ocd").terms["cd"].masked and not L.LossSet.from_preset("div_ucd").terms["cd"].masked
    )
