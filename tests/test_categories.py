"""Your own categories: a file of conf/categories/ is a category set (agpose.geometry.read_category_sets) that the
BOP reader's category map, the training labels' symmetry, the network's class count and the metric's table read."""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from agpose.data import bop
from agpose.data.reader import DataError
from agpose.geometry import (
    CATEGORY_SETS,
    canonical_rotation,
    canonicalize_symmetric,
    named_rotation,
    read_category_sets,
    rotation_group,
)

#: the synthetic tree's NOCS categories onto conf/categories/tabletop.yaml's
ONTO_TABLETOP = {"bottle": "bottle", "bowl": "bowl", "camera": "box", "can": "bottle", "laptop": "box", "mug": "mug"}


def test_a_file_is_a_category_set_and_a_bad_one_names_itself(tmp_path: Path) -> None:
    assert CATEGORY_SETS["tabletop"].categories == ("mug", "bowl", "bottle", "box")
    assert CATEGORY_SETS["tabletop"].symmetric_ids == (1, 2)
    (tmp_path / "toys.yaml").write_text("categories: [car, ball]\nsymmetric: [ball]\n")
    assert read_category_sets(tmp_path)["toys"].symmetric_ids == (1,)
    for text, says in [
        ("symmetric: [ball]\n", "KeyError"),
        ("categories: [car, ball]\nsymmetric: [cube]\n", "symmetric \\['cube'\\]"),
        ("categories: [car, car]\n", "categories \\['car', 'car'\\]"),
    ]:
        (tmp_path / "toys.yaml").write_text(text)
        with pytest.raises(ValueError, match=rf"toys.yaml: write `categories: .*{says}"):
            read_category_sets(tmp_path)
    (tmp_path / "toys.yaml").unlink()
    (tmp_path / "nocs.yaml").write_text("categories: [a]\n")
    with pytest.raises(ValueError, match="nocs.yaml: 'nocs' is a built-in category set"):
        read_category_sets(tmp_path)


@pytest.fixture
def tabletop_root(bop_root: Path, tmp_path: Path) -> Path:
    """The synthetic BOP tree with its objects mapped onto the tabletop categories."""
    root = tmp_path / "bop"
    shutil.copytree(bop_root, root)
    doc = yaml.safe_load((bop_root / "categories.yaml").read_text())
    objects = {int(k): ONTO_TABLETOP[v] for k, v in doc["objects"].items()}
    (root / "categories.yaml").write_text(yaml.safe_dump({"category_set": "tabletop", "objects": objects}))
    return root


def test_the_reader_labels_and_canonicalises_by_the_set(tabletop_root: Path) -> None:
    ds = bop.BOPTrainDataset(tabletop_root, category_set="tabletop", image_size=32, num_points=64)
    seen = set()
    for i in range(len(ds)):
        item = ds[(i, 1)]
        cat = int(item["category"])
        seen.add(cat)
        rot = item["rotation"][None]
        canonical = canonicalize_symmetric(rot, item["category"][None], (1, 2))[0]
        assert torch.allclose(canonical, item["rotation"], atol=1e-5) or cat not in (1, 2)  # bowl, bottle: y-free
    assert seen <= {0, 1, 2, 3} and len(seen) >= 3
    with pytest.raises(Exception, match=r"maps to the 'tabletop' categories, the run to 'nocs'"):
        bop.BOPTrainDataset(tabletop_root, category_set="nocs")


def test_models_info_symmetries_hold_the_categories(
    tabletop_root: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """The generator lists the lathe shapes' y axis in models_info.json; a category whose symmetry an object of it
    lacks is one error naming the object; a group of rotations about a listed axis holds, and its labels come out
    canonical; objects that list nothing are named in a warning."""
    info = json.loads((tabletop_root / "models" / "models_info.json").read_text())
    axes = [e["symmetries_continuous"][0]["axis"] for e in info.values() if "symmetries_continuous" in e]
    assert axes and all(a == [0, 1, 0] for a in axes)
    tabletop = CATEGORY_SETS["tabletop"]
    monkeypatch.setitem(CATEGORY_SETS, "tabletop", dataclasses.replace(tabletop, axes=((2, 2),)))  # bottle about z
    with pytest.raises(
        DataError,
        match=r"models_info.json: object \d+ \(bottle\) does not list its category's "
        r"symmetry \(continuous about z, conf/categories/tabletop.yaml\); lacking \[\[0.0, 0.0, 1.0\]\]",
    ):
        bop.BOPTrainDataset(tabletop_root, category_set="tabletop")
    y180 = tuple(rotation_group([named_rotation("y180")]).reshape(-1).tolist())
    x180 = tuple(rotation_group([named_rotation("x180")]).reshape(-1).tolist())
    grouped = dataclasses.replace(tabletop, symmetric_ids=(1,), groups=((2, y180), (3, x180)))  # bottle, box
    monkeypatch.setitem(CATEGORY_SETS, "tabletop", grouped)
    with caplog.at_level(logging.WARNING, logger="agpose.data.bop"):
        ds = bop.BOPTrainDataset(tabletop_root, category_set="tabletop", image_size=32, num_points=64)
    boxes = sorted(int(k) for k, v in yaml.safe_load((tabletop_root / "categories.yaml").read_text())["objects"].items()
                   if v == "box")  # fmt: skip
    assert f"lists no symmetry for objects {boxes} of symmetric categories" in caplog.text
    seen = set()
    for i in range(len(ds)):
        item = ds[(i, 2)]
        seen.add(int(item["category"]))
        again = canonical_rotation(item["rotation"][None], item["category"][None], grouped)[0]
        assert torch.allclose(again, item["rotation"], atol=1e-6)
        flipped = (
            item["rotation"] @ torch.as_tensor(named_rotation("y180" if item["category"] == 2 else "x180")).float()
        )
        assert int(item["category"]) not in (2, 3) or torch.trace(item["rotation"]) >= torch.trace(flipped) - 1e-6
    assert {2, 3} <= seen
    bottle = next(k for k, v in info.items() if "symmetries_continuous" in v)
    info[bottle]["symmetries_discrete"] = [[1, 2, 3]]  # not a 4x4 matrix
    (tabletop_root / "models" / "models_info.json").write_text(json.dumps(info))
    with pytest.raises(DataError, match=rf"models_info.json: object {bottle}'s symmetries do not read \(ValueError"):
        bop.BOPTrainDataset(tabletop_root, category_set="tabletop")


@pytest.mark.slow
def test_training_on_your_own_categories_reports_them(tabletop_root: Path, tmp_path: Path) -> None:
    """data.category_set=tabletop data.num_categories=4 trains and prints the table by the set's names; a class
    count that disagrees with the set is one error line with the fix."""
    run = dict(cwd=tmp_path, capture_output=True, text=True, timeout=600)
    base = [
        sys.executable,
        "-m",
        "agpose.train",
        "data=bop",
        f"data.root={tabletop_root}",
        "data.category_set=tabletop",
    ]
    trained = subprocess.run([*base, "data.num_categories=4", "trainer.fast_dev_run=true"], **run)
    assert trained.returncode == 0, trained.stderr[-3000:]
    table = trained.stdout + trained.stderr
    assert all(f"│ {name} " in table for name in ("mug", "bowl", "bottle", "box")) and "│ laptop" not in table
    wrong = subprocess.run([*base, "trainer.fast_dev_run=true"], **run)
    assert wrong.returncode != 0 and "num_categories=6, but dataset bop has 4 categories: set it to 4" in wrong.stderr
    unknown = subprocess.run([*base, "data.category_set=toys", "trainer.fast_dev_run=true"], **run)
    assert unknown.returncode != 0 and "category_set='toys': one of nocs, housecat6d" in unknown.stderr
