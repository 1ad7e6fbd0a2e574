"""The recorded official state-dict layout (tests/data/official_state_keys.json) is self-consistent.

The file lists every key of the official ``Net`` (config/REAL/camera_real.yaml, rgb_backbone=resnet)
with its shape, as built on CPU; a loader for official checkpoints can be checked against it.
"""

import json
import math
from pathlib import Path

KEYS = Path(__file__).parent / "data" / "official_state_keys.json"
BUFFERS = ("running_mean", "running_var", "num_batches_tracked")


def _params(prefix=""):
    keys = json.loads(KEYS.read_text())
    return {k: v for k, v in keys.items() if k.startswith(prefix) and not k.endswith(BUFFERS)}


def test_official_parameter_counts():
    count = lambda prefix="": sum(math.prod(s) for s in _params(prefix).values())
    assert count() == 28_891_254
    assert count("rgb_extractor.") == 17_913_900
    assert count("rgb_extractor.model.feats.fc.") == 513_000
    assert count("pts_extractor.") == 1_307_808
    assert count("IAKD.") == 2_662_400
    assert count("GAFA.") == 1_945_088
    assert count("nocs_predictor.") == 2_304_896
    assert count("estimator.") == 2_043_276
    assert count("reconstructor.") == 713_886


# --- load_official: every official key mapped, none left over, shapes checked -------------------------

import pytest  # noqa: E402
import torch  # noqa: E402

from agpose.models.official import load_official, official_to_ours  # noqa: E402


def _official_state() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    keys = json.loads(KEYS.read_text())
    return {
        k: (torch.tensor(3) if k.endswith("num_batches_tracked") else torch.randn(s, generator=g))
        for k, s in keys.items()
    }


def test_load_official_maps_every_key(tmp_path: Path) -> None:
    state = _official_state()
    path = tmp_path / "official.pth"
    torch.save(state, path)
    model = load_official(path)
    ours = model.state_dict()
    assert not model.training
    mapped = {official_to_ours(k): k for k in state if official_to_ours(k) is not None}
    assert set(mapped) == set(ours)  # a bijection onto the model's keys, fc dropped
    assert len(state) - len(mapped) == 2  # rgb_extractor.model.feats.fc.{weight,bias}
    for target, key in mapped.items():
        assert torch.equal(ours[target], state[key]), key
    # DataParallel-style prefixes and wrapped dicts load too
    wrapped = {"state_dict": {"module." + k: v for k, v in state.items()}}
    assert torch.equal(load_official(wrapped).detector.queries, state["IAKD.kpt_query"])


def test_load_official_reports_bad_keys(tmp_path: Path) -> None:
    state = _official_state()
    extra = {**state, "IAKD.extra_head.weight": torch.zeros(3)}
    with pytest.raises(ValueError, match="IAKD.extra_head.weight"):
        load_official(extra)
    missing = dict(state)
    del missing["GAFA.GAFA_blocks.1.fc_in.0.weight"]
    with pytest.raises(ValueError, match=r"gafa\.blocks\.1\.fc_in\.0\.weight"):
        load_official(missing)
    wrong = {**state, "estimator.size_estimator.4.weight": torch.zeros(4, 256)}
    with pytest.raises(ValueError, match="shape mismatch.*size_estimator"):
        load_official(wrong)
    # a ResNet checkpoint with a stray DINO projection: read as DINO, whose model has no ResNet keys
    with pytest.raises(ValueError, match=r"unmatched checkpoint key.*rgb_extractor\.model\."):
        load_official({**state, "feature_mlp.0.weight": torch.zeros(128, 384, 1)})
    with pytest.raises(FileNotFoundError, match="nowhere.pth"):
        load_official(tmp_path / "nowhere.pth")
    (tmp_path / "broken.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="broken.pth"):
        load_official(tmp_path / "broken.pth")


def _official_dino_state() -> dict[str, torch.Tensor]:
    """The released ``Net`` with ``rgb_backbone: dino``: the ResNet keys replaced by the DINOv2 ViT's
    (``rgb_extractor.<DINOv2 name>``) and the 384 -> 128 projection ``feature_mlp.0``; random values."""
    from agpose.models.dinov2 import DinoV2ViT

    g = torch.Generator().manual_seed(1)
    state = {k: v for k, v in _official_state().items() if not k.startswith("rgb_extractor.")}
    for k, v in DinoV2ViT().state_dict().items():
        state["rgb_extractor." + k] = torch.randn(v.shape, generator=g)
    state["feature_mlp.0.weight"] = torch.randn(128, 384, 1, generator=g)
    state["feature_mlp.0.bias"] = torch.randn(128, generator=g)
    return state


def test_load_official_dino_checkpoint(tmp_path: Path) -> None:
    """A DINOv2-backbone checkpoint of the released code loads (the backbone read off its keys, the ViT's
    weights from the checkpoint, no DINOv2 file needed), with the released model's parameter counts."""
    from agpose.models.dinov2 import DinoV2Backbone

    state = _official_dino_state()
    torch.save(state, tmp_path / "dino.pth")
    model = load_official(tmp_path / "dino.pth")
    assert isinstance(model.rgb_backbone, DinoV2Backbone)
    ours = model.state_dict()
    for key, value in state.items():
        assert torch.equal(ours[official_to_ours(key)], value), key
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    total = sum(p.numel() for p in model.parameters())
    assert (trainable, total) == (11_026_634, 33_083_210)  # agpose-reference.md sec. 5: the ViT is 22,056,576
    assert not model.rgb_backbone.vit.training and not any(p.requires_grad for p in model.rgb_backbone.vit.parameters())


@pytest.mark.parametrize("backbone", ["resnet", "dino"])
def test_eval_and_predict_read_released_checkpoints(tmp_path: Path, backbone: str) -> None:
    """``read_checkpoint`` (behind agpose.eval and agpose.predict) takes a .pth of the released code: the
    released network's config and crop, the weights under ``net.``, the same network as ``load_official``."""
    from agpose.checkpoint import read_checkpoint
    from agpose.predict import Predictor

    state = _official_state() if backbone == "resnet" else _official_dino_state()
    path = tmp_path / f"released_{backbone}.pth"
    torch.save({"model": state} if backbone == "resnet" else state, path)  # bare or wrapped, as released
    ckpt = read_checkpoint(path)
    assert ckpt["agpose_official"] and ckpt["agpose_data_shape"] == {"image_size": 224, "num_points": 1024}
    assert ckpt["agpose_model_config"]["rgb_backbone"]["_target_"].endswith(
        "DinoV2Backbone" if backbone == "dino" else "PSPResNet18"
    )
    reference = load_official(path)
    predictor = Predictor.from_checkpoint(path)
    assert predictor.image_size == 224
    ours = predictor.net.state_dict()
    assert set(ours) == set(reference.state_dict())
    assert all(torch.equal(ours[k], v) for k, v in reference.state_dict().items())


def test_housecat6d_checkpoint_has_ten_categories(tmp_path: Path) -> None:
    """The released HouseCat6D checkpoints (``cat_num: 10``) differ only in the NOCS head's last layer
    (10 x 3 x 64 channels): load_official and read_checkpoint read the category count off it."""
    from agpose.checkpoint import read_checkpoint

    state = _official_state()
    g = torch.Generator().manual_seed(2)
    state["nocs_predictor.atten_mlp.4.weight"] = torch.randn(10 * 3 * 64, 512, 1, generator=g)
    state["nocs_predictor.atten_mlp.4.bias"] = torch.randn(10 * 3 * 64, generator=g)
    torch.save(state, tmp_path / "housecat6d.pth")
    model = load_official(tmp_path / "housecat6d.pth")
    assert model.num_categories == model.nocs_head.num_categories == 10
    assert torch.equal(model.nocs_head.atten_mlp[-1].bias, state["nocs_predictor.atten_mlp.4.bias"])
    assert read_checkpoint(tmp_path / "housecat6d.pth")["agpose_model_config"]["num_categories"] == 10
    assert load_official(_official_state()).num_categories == 6
    state["nocs_predictor.atten_mlp.4.bias"] = torch.zeros(100)
    with pytest.raises(ValueError, match="atten_mlp.4.bias has 100 channels"):
        load_official(state)
