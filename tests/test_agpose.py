"""The composed AG-Pose network: presets, every ablation variant, input checks, augmentation mapping."""

from __future__ import annotations

import itertools

import pytest
import torch

from agpose.config import compose, options
from agpose.losses import LossSet
from agpose.models import AGPose
from agpose.models.augmentation import sample_point_augmentation

S = 32  # small crop: the RGB branch works at any multiple of 8; the point branch is unchanged.


def make_batch(b: int = 2, n: int = 1024, s: int = S, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "pts": torch.randn(b, n, 3, generator=g) * 0.05 + torch.tensor([0.05, -0.02, 0.7]),
        "rgb": torch.randn(b, 3, s, s, generator=g),
        "choose": torch.randint(0, s * s, (b, n), generator=g),
        "category": torch.tensor([0, 5])[:b],
        "rotation": torch.eye(3).expand(b, 3, 3).clone(),
        "translation": torch.tensor([0.05, -0.02, 0.7]).expand(b, 3).clone(),
        "size": torch.full((b, 3), 0.1),
        "model_points": torch.rand(b, 256, 3, generator=g) - 0.5,
    }


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_official_preset_parameter_counts_match_reference() -> None:
    model = AGPose.from_preset("agpose_official")
    counts = {
        "rgb_backbone": n_params(model.rgb_backbone),
        "point_backbone": n_params(model.point_backbone),
        "detector": n_params(model.detector),
        "gafa": n_params(model.gafa),
        "nocs_head": n_params(model.nocs_head),
        "estimator": n_params(model.estimator),
        "reconstructor": n_params(model.reconstructor),
    }
    # agpose-reference.md sec. 5 (RGB extractor without the unused ResNet fc: 17,913,900 - 513,000).
    assert counts == {
        "rgb_backbone": 17_400_900,
        "point_backbone": 1_307_808,
        "detector": 2_662_400,
        "gafa": 1_945_088,
        "nocs_head": 2_304_896,
        "estimator": 2_043_276,
        "reconstructor": 713_886,
    }
    assert n_params(model) == 28_378_254


def test_paper_preset_switches() -> None:
    model = AGPose.from_preset("agpose")
    assert model.reconstructor is None
    assert type(model.nocs_head).__name__ == "MLPNOCSHead"
    assert len(model.gafa.blocks) == 1
    # the crop size is the recipe's (data config), not the network's
    assert compose("train", ["recipe=paper"]).data.image_size == 192
    assert compose("train", ["recipe=official", "model=agpose_official"]).data.image_size == 224


def small(*overrides: str, name: str = "agpose") -> AGPose:
    """A 16-keypoint, K=8 network of ``conf/model/<name>.yaml`` (the composed config, as training builds it)."""
    return AGPose.from_preset(name, ["kpt=16", "K=8", *overrides])


RECONSTRUCTOR = "model.net.reconstructor={_target_:agpose.models.heads.Reconstructor,dim:256}"
BINNED_HEAD = "model.net.nocs_head._target_=agpose.models.heads.BinnedNOCSHead"


#: NOCS head x reconstructor, in two pairs that differ in both
HEAD_PAIRS = ((("mlp", False), ("binned", True)), (("mlp", True), ("binned", False)))


def variant_cases() -> list[tuple[str, str, str, bool]]:
    """A pairwise cover of detector x GAFA x NOCS head x reconstructor instead of their full product: every
    detector x GAFA option of ``conf/`` once, each GAFA option with both heads and both reconstructor settings
    (the two of a pair in ``HEAD_PAIRS``, the pairs alternating over the GAFA options and their order turning
    every second option, so that each detector also meets all four combinations)."""
    cases = []
    for i, gafa in enumerate(options("model/gafa")):
        for j, detector in enumerate(options("model/detector")):
            head, reconstructor = HEAD_PAIRS[i % 2][(j + i // 2) % 2]
            cases.append((detector, gafa, head, reconstructor))
    return cases


def test_test_rotation_keypoint_fit_reads_the_rotation_off_the_keypoint_nocs() -> None:
    """``test_rotation=keypoint_fit`` changes the eval-mode rotation alone, to the fit of the outputs' keypoint
    NOCS onto their keypoints; training mode and every other output are the regressed network's."""
    from agpose.models.rotation import fit_rotation, geodesic_angle_deg

    torch.manual_seed(0)
    regressed = small()
    fitted = small("model.net.test_rotation=keypoint_fit")
    fitted.load_state_dict(regressed.state_dict())
    batch = make_batch(2, 512, 32)
    for model in (regressed, fitted):
        model.eval()
    with torch.no_grad():
        a, b = regressed(batch), fitted(batch)
    assert set(a) == set(b) and all(torch.equal(a[k], b[k]) for k in a if k != "rotation")
    # the outputs' keypoints are the network's plus the centroid (0.7 m) in float32: the untrained keypoints lie
    # within about 1e-4 m of each other, so that rounding (4e-8 m) turns the fit by up to about 0.03 degrees
    refit = fit_rotation(b["keypoints"], b["keypoints_nocs"])
    assert geodesic_angle_deg(b["rotation"], refit).max() < 0.1
    assert not torch.allclose(a["rotation"], b["rotation"], atol=1e-2)
    regressed.train()
    fitted.train()
    torch.manual_seed(1)
    a = regressed(batch)
    torch.manual_seed(1)
    b = fitted(batch)
    assert torch.equal(a["rotation"], b["rotation"])
    with pytest.raises(ValueError, match="test_rotation='fit'"):
        small("model.net.test_rotation=fit")


def test_the_variant_cases_cover_every_pair() -> None:
    cases = variant_cases()
    detectors, gafas = options("model/detector"), options("model/gafa")
    assert sorted((d, g) for d, g, _, _ in cases) == sorted(itertools.product(detectors, gafas))
    for gafa in gafas:
        assert {(h, r) for _, g, h, r in cases if g == gafa} in ({h for h in pair} for pair in HEAD_PAIRS), gafa
    assert {(h, r) for *_, h, r in cases} == set(itertools.product(["mlp", "binned"], [False, True]))


@pytest.mark.slow
@pytest.mark.parametrize("detector,gafa,nocs_head,reconstructor", variant_cases())
def test_every_variant_forward_backward(detector: str, gafa: str, nocs_head: str, reconstructor: bool) -> None:
    torch.manual_seed(0)
    overrides = [f"model/detector={detector}", f"model/gafa={gafa}"]
    overrides += [BINNED_HEAD] if nocs_head == "binned" else []
    overrides += [RECONSTRUCTOR] if reconstructor else []
    model = small(*overrides)
    assert type(model.nocs_head).__name__ == ("BinnedNOCSHead" if nocs_head == "binned" else "MLPNOCSHead")
    block = compose("train", [f"model/gafa={gafa}"]).model.net.gafa.block._target_
    assert f"{type(model.gafa.blocks[0]).__module__}.{type(model.gafa.blocks[0]).__name__}" == block
    assert (model.reconstructor is not None) == reconstructor
    batch = make_batch()
    model.train()
    out = model(batch)
    b, n = batch["pts"].shape[:2]
    assert out["rotation"].shape == (b, 3, 3) and out["translation"].shape == (b, 3)
    assert out["size"].shape == (b, 3) and out["keypoints"].shape == (b, 16, 3)
    assert out["keypoints_nocs"].shape == (b, 16, 3) and out["heatmap"].shape == (b, 16, n)
    assert ("reconstruction" in out) == reconstructor
    R = out["rotation"].detach()
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3).expand(b, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(b), atol=1e-5)

    losses = LossSet.from_preset("official" if reconstructor else "div_ocd")(out, batch)
    losses["loss"].backward()
    missing = [name for name, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert not missing, f"parameters without gradient: {missing[:5]}"
    bad = [name for name, p in model.named_parameters() if p.grad is not None and not torch.isfinite(p.grad).all()]
    assert not bad, f"non-finite gradients: {bad[:5]}"


def test_eval_is_deterministic_and_centred() -> None:
    torch.manual_seed(0)
    model = small().eval()
    batch = make_batch()
    with torch.no_grad():
        a, b = model(batch), model(batch)
    assert torch.equal(a["rotation"], b["rotation"]) and torch.equal(a["translation"], b["translation"])
    # keypoints are convex combinations of the observed points, in the camera frame
    lo, hi = batch["pts"].amin(1), batch["pts"].amax(1)
    assert ((a["keypoints"] >= lo[:, None] - 1e-6) & (a["keypoints"] <= hi[:, None] + 1e-6)).all()


def test_translation_follows_the_cloud_in_eval() -> None:
    """t is a residual on the point-cloud mean: shifting the cloud shifts t by the same amount."""
    torch.manual_seed(0)
    model = small().eval()
    batch = make_batch()
    shifted = {**batch, "pts": batch["pts"] + torch.tensor([0.1, 0.0, 0.2])}
    with torch.no_grad():
        a, b = model(batch), model(shifted)
    assert torch.allclose(b["translation"] - a["translation"], torch.tensor([0.1, 0.0, 0.2]).expand(2, 3), atol=1e-5)
    assert torch.allclose(a["rotation"], b["rotation"], atol=1e-6)


def test_augmentation_maps_back_consistently() -> None:
    g = torch.Generator().manual_seed(3)
    aug = sample_point_augmentation(4, generator=g)
    assert aug.rotation.shape == (4, 3, 3) and aug.translation.abs().max() <= 0.02
    assert ((aug.scale >= 0.8) & (aug.scale <= 1.2)).all()
    centre = torch.randn(4, 1, 3, generator=g)
    pts = torch.randn(4, 50, 3, generator=g) * 0.1
    assert torch.allclose(aug.points_to_camera(aug.apply(pts), torch.zeros(4, 1, 3)), pts, atol=1e-6)
    # a pose in the augmented frame, mapped back, explains the mapped-back points
    x = torch.rand(4, 50, 3, generator=g) - 0.5
    R = torch.linalg.qr(torch.randn(4, 3, 3, generator=g))[0]
    R = R * torch.linalg.det(R)[:, None, None]
    t, s = torch.randn(4, 3, generator=g) * 0.01, torch.rand(4, 3, generator=g) + 0.1
    q = (x * s[:, None]) @ R.transpose(1, 2) + t[:, None]
    R2, t2, s2 = aug.pose_to_camera(R, t, s, centre)
    expected = (x * s2[:, None]) @ R2.transpose(1, 2) + t2[:, None]
    assert torch.allclose(aug.points_to_camera(q, centre), expected, atol=1e-5)
    angles = sample_point_augmentation(2000, angle_range_deg=(0.0, 20.0), generator=g).rotation
    assert (angles.diagonal(dim1=1, dim2=2) >= torch.cos(torch.deg2rad(torch.tensor(40.0)))).all()


@pytest.mark.parametrize(
    "change,pattern",
    [
        (lambda b: b.update(pts=b["pts"][..., :2]), "pts"),
        (lambda b: b.update(rgb=b["rgb"][:, :, :, :16]), "rgb"),
        (lambda b: b.update(choose=b["choose"][:, :10]), "choose"),
        (lambda b: b.update(category=torch.tensor([0, 6])), "category id 6"),
        (lambda b: b.update(category=torch.tensor([-1, 0])), "category id -1"),
        (lambda b: b.pop("rgb"), "rgb"),
    ],
)
def test_bad_inputs_raise(change, pattern: str) -> None:
    model = small().eval()
    batch = make_batch()
    change(batch)
    with pytest.raises(ValueError, match=pattern):
        model(batch)


def test_bad_sizes_raise() -> None:
    with pytest.raises(ValueError, match="kpt"):
        AGPose.from_preset("agpose", ["kpt=0"])
    model = small().eval()
    with pytest.raises(ValueError, match="N"):
        model(make_batch(n=256))  # fewer points than PointNet++'s first npoint (512)
    model = AGPose.from_preset("agpose", ["kpt=16", "K=2000"]).eval()
    with pytest.raises(ValueError, match="K"):
        model(make_batch())
    with pytest.raises(ValueError, match=r"model='cvpr'.*agpose_official"):
        AGPose.from_preset("cvpr")
    with pytest.raises(ValueError, match="kpts"):
        AGPose.from_preset("agpose", ["kpts=8"])


def test_a_bf16_mixed_step_matches_the_float32_step() -> None:
    """``trainer.precision=bf16-mixed``: Lightning's bf16 autocast around the same weights and batch gives the
    float32 loss to bfloat16's precision, and the outputs and every loss term stay float32 (what the metric,
    the written results and the logs read).

    bfloat16 keeps 8 significant bits (a relative rounding of 2^-9 = 0.2% per product); through the network's
    ~20 matmul layers the total loss moved 0.19% (measured here: kpt 16, B 2); the terms moved 0.07% (div) to
    14% (nocs: a smooth-L1 of the difference of two matmul outputs, both rounded). Tolerances: 2% on the total,
    and a term may not move by more than 2% of the total."""
    from lightning.pytorch.plugins.precision import MixedPrecision

    net = small()
    net.train()
    batch = make_batch(b=2, n=512)
    losses = LossSet.from_preset("div_ocd")
    torch.manual_seed(1)  # the training augmentation draws from the global generator: the same draws in both
    ref = losses(net(batch), batch)
    torch.manual_seed(1)
    with MixedPrecision("bf16-mixed", "cpu").forward_context():
        out = net(batch)
        mixed = losses(out, batch)
    assert all(v.dtype == torch.float32 for v in out.values()), {k: v.dtype for k, v in out.items()}
    assert all(v.dtype == torch.float32 for v in mixed.values()), {k: v.dtype for k, v in mixed.items()}
    rel = {k: abs(float(mixed[k]) - float(ref[k])) / abs(float(ref["loss"])) for k in ref}  # of the total
    assert rel["loss"] < 0.02, rel
    assert all(r < 0.02 for r in rel.values()), rel
    assert any(r > 0 for r in rel.values()), "autocast changed nothing: the step did not run in bfloat16"
