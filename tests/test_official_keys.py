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
    with pytest.raises(ValueError, match="DINOv2"):
        load_official({**state, "feature_mlp.0.weight": torch.zeros(128, 384, 1)})
    with pytest.raises(FileNotFoundError, match="nowhere.pth"):
        load_official(tmp_path / "nowhere.pth")
    (tmp_path / "broken.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="broken.pth"):
        load_official(tmp_path / "broken.pth")
