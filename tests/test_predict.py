"""agpose.predict: the Python API and the CLI on a generated frame."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agpose.data.constants import REAL_INTRINSICS
from agpose.data.nocs import load_color, load_depth, load_mask
from agpose.predict import Predictor, main

FRAME = "real/test/scene_1/0000"


def frame_inputs(root: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int], list[int]]:
    color = load_color(root / f"{FRAME}_color.png")
    depth = load_depth(root / f"{FRAME}_depth.png")
    mask = load_mask(root / f"{FRAME}_mask.png")
    meta = [line.split() for line in (root / f"{FRAME}_meta.txt").read_text().splitlines()]
    inst = [int(m[0]) for m in meta if int(m[1]) > 0]
    cls = [int(m[1]) - 1 for m in meta if int(m[1]) > 0]
    return color, depth, mask, inst, cls


def test_predictor_on_a_frame(checkpoint: Path, synthetic_root: Path) -> None:
    predictor = Predictor.from_checkpoint(checkpoint)
    assert predictor.image_size == 32 and not predictor.net.training
    color, depth, mask, inst, cls = frame_inputs(synthetic_root)
    masks = np.stack([mask == i for i in inst] + [np.zeros_like(mask, dtype=bool)])  # plus an empty mask
    poses = predictor(color, depth, REAL_INTRINSICS, masks, cls + [0])
    assert len(poses) == len(inst) + 1 and poses[-1] is None
    for pose, m in zip(poses[:-1], masks[:-1]):
        assert pose is not None
        R = pose["rotation"]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-5) and np.linalg.det(R) > 0
        # t is a residual on the centroid of the instance's points: it is near the object
        v, u = np.nonzero(m & (depth > 0))
        z = depth[v, u].mean() / 1000.0
        assert abs(pose["translation"][2] - z) < 0.5
    with pytest.raises(ValueError, match="class_ids"):
        predictor(color, depth, REAL_INTRINSICS, masks, [9] * len(masks))
    with pytest.raises(ValueError, match="depth_mm"):
        predictor(color, depth[:10], REAL_INTRINSICS, masks, cls + [0])


def test_predict_cli(checkpoint: Path, synthetic_root: Path, tmp_path: Path, capsys) -> None:
    _, _, _, inst, cls = frame_inputs(synthetic_root)
    out = tmp_path / "poses.json"
    args = [str(checkpoint), "--color", str(synthetic_root / f"{FRAME}_color.png"),
            "--depth", str(synthetic_root / f"{FRAME}_depth.png"), "--mask", str(synthetic_root / f"{FRAME}_mask.png"),
            "--out", str(out)] + [f"--instance={i}={c}" for i, c in zip(inst, cls)]
    assert main(args) == 0
    records = json.loads(out.read_text())
    assert [r["instance"] for r in records] == inst
    assert all(np.asarray(r["rotation"]).shape == (3, 3) for r in records)
    assert main([str(tmp_path / "missing.ckpt"), "--color", "a", "--depth", "b", "--mask", "c", "--instance", "1=mug"]) == 2
    assert f"{tmp_path / 'missing.ckpt'}: no such checkpoint file" in capsys.readouterr().err


def test_predict_cli_reads_a_colour_mask_by_its_red_channel(checkpoint: Path, synthetic_root: Path,
                                                            tmp_path: Path) -> None:
    """NOCS masks saved in colour carry the ids in red (OpenCV's channel 2): the same poses as the grey mask."""
    from PIL import Image

    _, _, mask, inst, cls = frame_inputs(synthetic_root)
    rgb = np.stack([mask, np.full_like(mask, 7), 255 - mask], axis=-1)  # green and blue hold other values
    Image.fromarray(rgb, mode="RGB").save(tmp_path / "mask_rgb.png")
    common = [str(checkpoint), "--color", str(synthetic_root / f"{FRAME}_color.png"),
              "--depth", str(synthetic_root / f"{FRAME}_depth.png")] + [f"--instance={i}={c}" for i, c in zip(inst, cls)]
    assert main([*common, "--mask", str(synthetic_root / f"{FRAME}_mask.png"), "--out", str(tmp_path / "a.json")]) == 0
    assert main([*common, "--mask", str(tmp_path / "mask_rgb.png"), "--out", str(tmp_path / "b.json")]) == 0
    assert json.loads((tmp_path / "a.json").read_text()) == json.loads((tmp_path / "b.json").read_text())
