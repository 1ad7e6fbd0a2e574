"""agpose.predict: the Python API and the CLI on a generated frame."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from agpose.data.constants import REAL_INTRINSICS
from agpose.data.reader import load_color, load_depth, load_mask
from agpose.predict import Predictor, main

FRAME = "real/test/scene_1/0000"
#: The size the negative-size checkpoint outputs on y and z, before the absolute value.
NEG_SIZE = (-0.02, -0.03)


@pytest.fixture(scope="module")
def negative_size_checkpoint(checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The test checkpoint with its last size layer set to give the sizes (s_x, -0.02, -0.03)."""
    ckpt = torch.load(checkpoint, weights_only=False)
    state = ckpt["state_dict"]
    state["net.estimator.size_estimator.4.weight"][1:] = 0.0
    state["net.estimator.size_estimator.4.bias"][1:] = torch.tensor(NEG_SIZE)
    path = tmp_path_factory.mktemp("negative_size") / "last.ckpt"
    torch.save(ckpt, path)
    return path


def cli_args(ckpt: Path, root: Path, mask: Path | None = None) -> list[str]:
    return [
        str(ckpt),
        "--color",
        str(root / f"{FRAME}_color.png"),
        "--depth",
        str(root / f"{FRAME}_depth.png"),
        "--mask",
        str(mask or root / f"{FRAME}_mask.png"),
    ]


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


def test_predictor_sizes_are_positive(negative_size_checkpoint: Path, synthetic_root: Path) -> None:
    """The network's raw sizes may be negative: the API gives their absolute values (metres)."""
    predictor = Predictor.from_checkpoint(negative_size_checkpoint)
    color, depth, mask, inst, cls = frame_inputs(synthetic_root)
    poses = predictor(color, depth, REAL_INTRINSICS, np.stack([mask == i for i in inst]), cls)
    for pose in poses:
        assert pose is not None and (pose["size"] > 0).all()
        np.testing.assert_allclose(pose["size"][1:], np.abs(NEG_SIZE), rtol=1e-6)


def test_predict_cli(negative_size_checkpoint: Path, synthetic_root: Path, tmp_path: Path, capsys) -> None:
    """The JSON: units, intrinsics, checkpoint; per instance 1-based class id, score, status, positive sizes."""
    _, _, mask, inst, cls = frame_inputs(synthetic_root)
    tiny = np.flatnonzero(mask.reshape(-1) == 255)[:5]  # 5 background pixels: too few for a pose
    mask = mask.copy()
    mask.reshape(-1)[tiny] = 200
    Image.fromarray(mask, mode="L").save(tmp_path / "mask.png")
    out = tmp_path / "poses.json"
    args = cli_args(negative_size_checkpoint, synthetic_root, tmp_path / "mask.png") + ["--out", str(out)]
    assert main(args + [f"--instance={i}={c + 1}" for i, c in zip(inst, cls)] + ["--instance=200=mug"]) == 0
    payload = json.loads(out.read_text())
    assert set(payload["units"]) >= {"rotation", "translation", "size", "score"}
    assert payload["units"]["translation"].startswith("m") and payload["units"]["size"].startswith("m")
    assert "no detector" in payload["units"]["score"]
    assert payload["intrinsics"] == dict(zip(("fx", "fy", "cx", "cy"), REAL_INTRINSICS))
    assert payload["checkpoint"] == str(negative_size_checkpoint)
    # a file without a record of how its weights were chosen (not written by agpose.train) says so
    assert payload["weights"] == {
        "checkpoint": str(negative_size_checkpoint), "selection": "unrecorded", "step": None, "epoch": None,
    }  # fmt: skip
    records = payload["instances"]
    assert [r["instance"] for r in records] == inst + [200]
    assert [r["class_id"] for r in records] == [c + 1 for c in cls] + [6]
    assert all(r["score"] == 1.0 for r in records)
    for r in records[:-1]:
        assert r["status"] == "ok" and np.asarray(r["rotation"]).shape == (3, 3)
        assert all(v > 0 for v in r["size"]) and r["size"][1:] == pytest.approx(np.abs(NEG_SIZE))
    assert records[-1]["status"].startswith("no valid depth")
    assert records[-1]["rotation"] is None and records[-1]["size"] is None
    assert (
        capsys.readouterr().err.strip().splitlines()[-1]
        == f"wrote {out}: {len(records)} instances, {len(records) - 1} with a pose"
    )
    missing = [str(tmp_path / "missing.ckpt"), "--color", "a", "--depth", "b", "--mask", "c", "--instance", "1=mug"]
    assert main(missing) == 2
    assert f"{tmp_path / 'missing.ckpt'}: no such checkpoint file" in capsys.readouterr().err


def test_predict_cli_class_by_name_or_1_based_nocs_id(checkpoint: Path, synthetic_root: Path, tmp_path: Path) -> None:
    """``1=4`` and ``1=can`` are the same: NOCS id 4 is can, given to the network as the 0-based tensor id 3."""
    color, depth, mask, inst, _ = frame_inputs(synthetic_root)
    by_id, by_name = tmp_path / "id.json", tmp_path / "name.json"
    assert main(cli_args(checkpoint, synthetic_root) + ["--instance", f"{inst[0]}=4", "--out", str(by_id)]) == 0
    assert main(cli_args(checkpoint, synthetic_root) + ["--instance", f"{inst[0]}=can", "--out", str(by_name)]) == 0
    record = json.loads(by_id.read_text())["instances"][0]
    assert json.loads(by_name.read_text())["instances"][0] == record
    assert record["category"] == "can" and record["class_id"] == 4
    predictor = Predictor.from_checkpoint(checkpoint)
    api = {}
    for c in (3, 4):  # can, laptop (0-based)
        predictor.rng = np.random.default_rng(0)  # the CLI's fresh predictor
        api[c] = predictor(color, depth, REAL_INTRINSICS, (mask == inst[0])[None], [c])[0]
    np.testing.assert_allclose(record["size"], api[3]["size"], rtol=1e-6)
    np.testing.assert_allclose(record["rotation"], api[3]["rotation"], rtol=1e-6)
    assert not np.allclose(api[4]["size"], api[3]["size"], rtol=1e-6, atol=0)  # the class changes the output


@pytest.mark.parametrize("cls", ["0", "7", "cup"])
def test_predict_cli_refuses_unknown_classes(cls: str, checkpoint: Path, capsys) -> None:
    """The classes are the checkpoint's (NOCS here), resolved once it is read."""
    assert main([str(checkpoint), "--color", "a", "--depth", "b", "--mask", "c", "--instance", f"1={cls}"]) == 2
    err = capsys.readouterr().err
    assert f"unknown class '{cls}'" in err and "1-based" in err
    assert "1 bottle, 2 bowl, 3 camera, 4 can, 5 laptop, 6 mug" in err


def test_predict_cli_reads_a_colour_mask_by_its_red_channel(
    checkpoint: Path, synthetic_root: Path, tmp_path: Path
) -> None:
    """NOCS masks saved in colour carry the ids in red (OpenCV's channel 2): the same poses as the grey mask."""
    _, _, mask, inst, cls = frame_inputs(synthetic_root)
    rgb = np.stack([mask, np.full_like(mask, 7), 255 - mask], axis=-1)  # green and blue hold other values
    Image.fromarray(rgb, mode="RGB").save(tmp_path / "mask_rgb.png")
    instances = [f"--instance={i}={c + 1}" for i, c in zip(inst, cls)]
    assert main([*cli_args(checkpoint, synthetic_root), *instances, "--out", str(tmp_path / "a.json")]) == 0
    assert (
        main(
            [
                *cli_args(checkpoint, synthetic_root, tmp_path / "mask_rgb.png"),
                *instances,
                "--out",
                str(tmp_path / "b.json"),
            ]
        )
        == 0
    )
    assert json.loads((tmp_path / "a.json").read_text()) == json.loads((tmp_path / "b.json").read_text())


class CentroidNet(torch.nn.Module):
    """A network whose outputs are fixed by construction: R = I, t = the centroid of its input points, size =
    their extents. What Predictor returns is then a function of how it back-projects the frame alone."""

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        pts = batch["pts"]
        b = pts.shape[0]
        return {
            "rotation": torch.eye(3).expand(b, 3, 3),
            "translation": pts.mean(dim=1),
            "size": pts.amax(dim=1) - pts.amin(dim=1),
        }


def test_predictor_frame_conventions_on_a_known_frame(synthetic_root: Path) -> None:
    """Back-projection, units and pixel axes: the centroid of the sampled points equals the centroid of every
    valid pixel of the mask back-projected here by hand (x = (u - cx) z / fx, y = (v - cy) z / fy, z in m)
    to the sampling error (a few mm), and lies near the labelled object centre. A swapped axis, millimetres
    or another principal point would be off by centimetres to metres."""
    import pickle

    predictor = Predictor(CentroidNet(), image_size=32, num_points=1024, fill_holes=False)
    color, depth, mask, inst, cls = frame_inputs(synthetic_root)
    masks = np.stack([mask == i for i in inst])
    poses = predictor(color, depth, REAL_INTRINSICS, masks, cls)
    fx, fy, cx, cy = REAL_INTRINSICS
    with open(synthetic_root / "segmentation_results" / "REAL275" / "results_test_scene_1_0000.pkl", "rb") as f:
        gt = pickle.load(f)
    for pose, m, cat in zip(poses, masks, cls):
        assert pose is not None
        v, u = np.nonzero(m & (depth > 0))
        z = depth[v, u] / 1000.0
        centroid = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1).mean(0)
        np.testing.assert_allclose(pose["translation"], centroid, atol=0.006)
        k = int(np.argmin(np.linalg.norm(gt["gt_RTs"][:, :3, 3] - centroid, axis=1)))
        assert gt["gt_class_ids"][k] == cat + 1
        assert np.linalg.norm(pose["translation"] - gt["gt_RTs"][k, :3, 3]) < 0.08  # surface vs box centre
        np.testing.assert_array_equal(pose["rotation"], np.eye(3, dtype=np.float32))
