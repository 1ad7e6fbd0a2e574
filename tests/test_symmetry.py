"""Symmetries of your own categories (conf/categories/*.yaml ``symmetry:``): a continuous axis x, y or z, or a
discrete rotation group, read by the training labels (agpose.geometry.canonical_rotation) and by the metric
(agpose.metrics.symmetry); the built-in sets keep the official y rule bit for bit."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from agpose.geometry import (
    CATEGORY_SETS,
    axis_permutation,
    canonical_rotation,
    canonicalize_symmetric,
    named_rotation,
    read_category_sets,
    rotation_group,
)
from agpose.metrics.evaluate import evaluate_results

SET_TEXT = """categories: [plain, spool, crate, can]
symmetric: [can]
symmetry:
  spool: z
  crate: [x180, z180]
"""


@pytest.fixture
def shapes(tmp_path: Path):
    (tmp_path / "shapes.yaml").write_text(SET_TEXT)
    return read_category_sets(tmp_path)["shapes"]


def rotations(n: int, seed: int) -> torch.Tensor:
    return torch.as_tensor(Rotation.random(n, random_state=seed).as_matrix())


def about(axis: int, angles: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(Rotation.from_rotvec(np.eye(3)[axis] * np.asarray(angles)[:, None]).as_matrix())


def test_the_file_gives_axes_and_closed_groups(shapes, tmp_path: Path) -> None:
    assert shapes.symmetric_ids == (1, 3) and shapes.axes == ((1, 2),)
    assert [shapes.axis(c) for c in range(4)] == [None, 2, None, 1]
    group = shapes.group(2)
    assert group.shape == (4, 3, 3) and np.array_equal(group[0], np.eye(3))  # I, x180, z180 and their product
    assert any(np.allclose(g, named_rotation("y180")) for g in group) and shapes.group(0) is None
    assert len(rotation_group([named_rotation("z90"), named_rotation("x90")])) == 24  # the cube's rotations
    assert np.allclose(named_rotation("y90") @ [0, 0, 1], [1, 0, 0])  # right-handed: z turns to x
    for entry, says in [
        ("spool: w", "'w' is not an axis"),
        ("spool: [z7]", "'z7' is not a rotation name"),
        ("spool: [[[1, 0, 0], [0, 1, 0], [0, 0, 2]]]", "is not a rotation matrix"),
        ("spool: [[0.9, -0.43588989, 0, 0.43588989, 0.9, 0, 0, 0, 1]]", "do not close into a group"),
        ("can: z", r"\['can'\] are in both"),
        ("cube: z", "symmetry \\['cube'\\]"),
    ]:
        (tmp_path / "shapes.yaml").write_text(
            f"categories: [plain, spool, can]\nsymmetric: [can]\nsymmetry:\n  {entry}\n"
        )
        with pytest.raises(ValueError, match=rf"shapes.yaml: write `categories: .*{says}"):
            read_category_sets(tmp_path)


def test_the_y_rule_of_the_built_in_sets_is_the_official_one_bit_for_bit() -> None:
    R, cat = rotations(64, 0), torch.arange(64) % 6
    nocs = CATEGORY_SETS["nocs"]
    assert torch.equal(canonical_rotation(R, cat, nocs), canonicalize_symmetric(R, cat, nocs.symmetric_ids))
    assert torch.equal(
        canonical_rotation(R, cat, nocs, handle_visible=False), canonicalize_symmetric(R, cat, (0, 1, 3, 5))
    )


def test_each_symmetric_pose_canonicalises_to_one_rotation(shapes) -> None:
    """Every pose of a symmetry class maps to one representative, itself a pose of the class; the others are
    left alone."""
    n = 48
    R = rotations(n, 1)
    for c, axis in [(1, 2), (3, 1)]:  # spool about z, can about y
        cat = torch.full((n,), c)
        spun = R @ about(axis, np.linspace(-3, 3, n))
        a, b = canonical_rotation(R, cat, shapes), canonical_rotation(spun, cat, shapes)
        assert torch.allclose(a, b, atol=1e-9)
        assert torch.allclose(a[:, :, axis], R[:, :, axis], atol=1e-12)  # the axis itself stays
        assert torch.allclose(canonical_rotation(a, cat, shapes), a, atol=1e-9)  # idempotent
    group = torch.as_tensor(shapes.group(2))
    cat = torch.full((n,), 2)
    a = canonical_rotation(R, cat, shapes)
    for g in group:
        assert torch.allclose(canonical_rotation(R @ g, cat, shapes), a, atol=1e-12)
    assert all(any(torch.allclose(a[i], R[i] @ g) for g in group) for i in range(n))
    assert torch.equal(canonical_rotation(R, torch.zeros(n, dtype=torch.long), shapes), R)


def test_axis_relabelling_is_the_same_box() -> None:
    for axis in range(3):
        perm = axis_permutation(axis)
        P = np.eye(3)[:, perm].T  # R[:, perm] == R @ P.T
        assert np.isclose(np.linalg.det(P), 1) and np.array_equal(P @ np.eye(3)[axis], np.eye(3)[1])


def results_of(gt_R: np.ndarray, pred_R: np.ndarray, cls: np.ndarray, scales: np.ndarray) -> list[dict]:
    """One image per pose: a GT and a prediction of the same class, 4 cm apart, the given rotations."""
    out = []
    for Rg, Rp, c, s in zip(gt_R, pred_R, cls, scales):
        gt, pred = np.eye(4), np.eye(4)
        gt[:3, :3], gt[:3, 3] = Rg * 0.2, [0.0, 0.0, 0.8]
        pred[:3, :3], pred[:3, 3] = Rp * 0.2, [0.0, 0.01, 0.8]
        out.append(dict(
            gt_class_ids=np.array([c]), gt_RTs=gt[None], gt_scales=s[None], gt_handle_visibility=np.ones(1),
            pred_class_ids=np.array([c]), pred_RTs=pred[None], pred_scales=s[None], pred_scores=np.ones(1),
        ))  # fmt: skip
    return out


def test_the_metric_forgives_the_axis_and_the_group_and_nothing_else(shapes) -> None:
    n = 12
    gt = rotations(n, 2).numpy()
    scales = np.tile([[0.3, 0.5, 0.8]], (n, 1))
    plain = dataclasses.replace(shapes, symmetric_ids=(), axes=(), groups=())
    spin = about(2, np.linspace(0.5, 2.5, n)).numpy()
    flips = np.stack([shapes.group(2)[1 + i % 3] for i in range(n)])
    for cls, pred in [(2, gt @ spin), (3, gt @ flips)]:  # 1-based: spool spun about z, crate flipped
        results = results_of(gt, pred, np.full(n, cls), scales)
        ours, none = evaluate_results(results, category_set=shapes), evaluate_results(results, category_set=plain)
        name = shapes.categories[cls - 1]
        assert ours[f"{name}/5deg2cm"] == 1.0 and ours[f"{name}/IoU75"] == 1.0
        assert none[f"{name}/5deg2cm"] == 0.0 and none[f"{name}/IoU75"] < 1.0
    tilted = gt @ about(0, np.full(n, 0.3)).numpy()  # 17 degrees off the spool's axis: no symmetry forgives it
    assert evaluate_results(results_of(gt, tilted, np.full(n, 2), scales), category_set=shapes)["spool/10deg5cm"] == 0


def test_a_z_axis_scores_as_the_y_axis_of_the_relabelled_frame(shapes) -> None:
    """The spool (z) and the can (y) on the same poses, written in frames relabelled into each other, score the
    same: the y rule applied as it is, with the legacy IoU's yaw search."""
    n = 16
    gt, pred = rotations(n, 3).numpy(), rotations(n, 4).numpy()
    pred = gt @ about(2, np.linspace(0, 6, n)).numpy() @ about(0, np.linspace(0, 0.6, n)).numpy()
    scales = np.tile([[0.3, 0.4, 0.9]], (n, 1))
    perm = axis_permutation(2)
    spool = evaluate_results(results_of(gt, pred, np.full(n, 2), scales), category_set=shapes)
    can = evaluate_results(results_of(gt[:, :, perm], pred[:, :, perm], np.full(n, 4), scales[:, perm]),
                           category_set=shapes)  # fmt: skip
    for key in ("IoU25", "IoU50", "IoU75", "5deg2cm", "10deg2cm", "10deg5cm"):
        assert spool[f"spool/{key}"] == can[f"can/{key}"], key
    assert 0 < spool["spool/IoU75"] < 1 and 0 < spool["spool/10deg2cm"] < 1
