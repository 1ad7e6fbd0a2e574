"""``load_official`` reproduces the released network's outputs, not only its keys.

``tests/data/official_outputs/official_outputs.npz`` holds what the released ``model/Net.py`` (run on CPU by
``make_official_outputs.py`` beside it, with pure-PyTorch stand-ins for its CUDA ops) computes with the
deterministic weights of ``official_weights.py`` (BatchNorm statistics calibrated on the batch, stored with the
outputs) on one fixed batch, for both released image backbones. Here
the same weights are saved as a released checkpoint (a bare ``Net.state_dict()``), read by ``load_official``
and run in eval mode on the same batch; every stored output must agree.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import official_weights as W
from agpose.models.official import load_official

pytestmark = pytest.mark.numeric  # also run under the second floating-point setting (tests/test_float_environments.py)

#: our output -> the released name (``heat_map``: the first keypoints only, ``recon_*``: forward hooks)
OUTPUTS = {
    "rotation": "pred_rotation",
    "translation": "pred_translation",
    "size": "pred_size",
    "keypoints": "pred_kpt_3d",
    "keypoints_nocs": "kpt_nocs",
    "heatmap": "heat_map",
    "reconstruction": "recon_model",
    "reconstruction_offsets": "recon_delta",
}
ATOL, RTOL = 1e-4, 1e-4


@pytest.fixture(scope="module")
def record() -> dict[str, np.ndarray]:
    with np.load(W.OUTPUTS) as data:
        return {k: data[k] for k in data.files}


def released_outputs(tmp_path: Path, record: dict[str, np.ndarray], backbone: str) -> dict[str, torch.Tensor]:
    """Our network's outputs for the recorded batch, from the deterministic weights saved as a released .pt."""
    state = W.with_bn_stats(W.deterministic_state(W.official_keys(backbone)), record[f"{backbone}.bn_stats"])
    np.testing.assert_allclose(
        W.state_summary(state), record[f"{backbone}.state_summary"], rtol=1e-5, atol=0,
        err_msg="the deterministic weights differ from those the outputs were recorded with (a changed torch "
        "generator?): rerun tests/data/official_outputs/make_official_outputs.py",
    )  # fmt: skip
    path = tmp_path / f"released_{backbone}.pt"
    torch.save(state, path)
    model = load_official(path)
    batch = {
        "pts": torch.from_numpy(record["pts"]),
        "rgb": W.normalise_rgb(record["rgb_uint8"]),
        "choose": torch.from_numpy(record["choose"]).long(),
        "category": torch.from_numpy(record["category_label"]),
    }
    with torch.no_grad():
        out = model(batch)
    k = record[f"{backbone}.heat_map"].shape[1]
    return {**out, "heatmap": out["heatmap"][:, :k]}


@pytest.mark.parametrize("backbone", ["resnet", "dino"])
def test_load_official_reproduces_released_outputs(tmp_path: Path, record: dict[str, np.ndarray], backbone: str):
    ours = released_outputs(tmp_path, record, backbone)
    for name, released in OUTPUTS.items():
        expected = torch.from_numpy(record[f"{backbone}.{released}"])
        try:
            torch.testing.assert_close(ours[name], expected, atol=ATOL, rtol=RTOL)
        except AssertionError as err:
            raise AssertionError(f"{backbone} {name} (released {released}): {err}") from None


def test_record_inputs() -> None:
    """The recorded batch is the released config's (2 objects, 1024 points, 224 px crop), ``choose`` valid."""
    with np.load(W.OUTPUTS) as data:
        pts, rgb, choose, category = (data[k] for k in ("pts", "rgb_uint8", "choose", "category_label"))
    assert pts.shape == (2, 1024, 3) and pts.dtype == np.float32
    assert rgb.shape == (2, 224, 224, 3) and rgb.dtype == np.uint8
    assert choose.shape == (2, 1024) and 0 <= choose.min() and choose.max() < 224 * 224
    assert all(len(np.unique(row)) == 1024 for row in choose)
    assert category.tolist() == [1, 4]
