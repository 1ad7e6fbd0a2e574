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
    count = lambda prefix="": sum(math.prod(s) for s in _params(prefix).values())  # noqa: E731
    assert count() == 28_891_254
    assert count("rgb_extractor.") == 17_913_900
    assert count("rgb_extractor.model.feats.fc.") == 513_000
    assert count("pts_extractor.") == 1_307_808
    assert count("IAKD.") == 2_662_400
    assert count("GAFA.") == 1_945_088
    assert count("nocs_predictor.") == 2_304_896
    assert count("estimator.") == 2_043_276
    assert count("reconstructor.") == 713_886
