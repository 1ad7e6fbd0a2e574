"""Our readers against the released AG-Pose readers on the same frames (``tests/data/released_readers/``).

``make_released_readers.py`` there ran the released dataset classes on small synthetic trees stored beside it
(``trees.tar.gz``, holes punched into some depth maps) and stored their outputs; here our readers run on the same
files and frames with the same generator seeds (colour jitter off: it is not compared). Integers must be equal,
floats equal to 1e-6, and images that went through the image noise within :data:`NOISE_ATOL` (see there); the
largest differences are printed.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from agpose.data import augment
from agpose.data.housecat6d import HouseCat6DTestDataset, HouseCat6DTrainDataset
from agpose.data.nocs import NOCSTestDataset, NOCSTrainDataset
from script_modules import load_script

HERE = Path(__file__).parent / "data" / "released_readers"
make = load_script(HERE / "make_released_readers.py", "make_released_readers")

#: Floats: float32 arithmetic (back-projection, point noise, normalisation) in other orders and SIMD widths moves
#: values by a few ulps (measured: 7.5e-7 on points 1-2 m away under ATEN_CPU_CAPABILITY=default, ~6 ulps), so
#: |ours - theirs| <= FLOAT_ATOL + FLOAT_RTOL * |theirs| (32 ulps of float32 plus an absolute floor).
FLOAT_ATOL, FLOAT_RTOL = 1e-6, 4e-6
#: The image noise filters uint8 images with float kernels (``filter2D``, ``GaussianBlur``) and rounds back to
#: uint8; OpenCV's SIMD paths (AVX2, AVX-512, SSE, none) sum in different orders, so a value near x.5 rounds
#: either way: 128 of 12,288 values differed by 1 between two x86 machines. A later blur can carry such a
#: difference on (measured with ``cv2.setUseOptimized(False)``, see ``NOISE_MAX_FRACTION``). A wrong branch, kernel
#: or draw moves most values by many levels.
NOISE_ATOL, NOISE_MAX_FRACTION = 2, 0.05

pytestmark = [pytest.mark.slow, pytest.mark.numeric]  # numeric: also run under the second floating-point setting


@pytest.fixture(scope="module")
def released() -> dict[str, np.ndarray]:
    with np.load(HERE / "released_readers.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def meta(released) -> dict:
    return json.loads(str(released["meta"]))


@pytest.fixture(scope="module")
def roots(tmp_path_factory) -> dict[str, Path]:
    """The stored input trees (holes punched), extracted: the released outputs were made on these very files."""
    return make.extract_trees(tmp_path_factory.mktemp("released_readers"))


def _torchvision_normalize(u8: np.ndarray) -> np.ndarray:
    """``(..., S, S, 3)`` uint8 -> ``(..., 3, S, S)``: torchvision's ``ToTensor`` + ImageNet ``Normalize``."""
    t = torch.from_numpy(np.ascontiguousarray(np.moveaxis(u8, -1, -3))).to(torch.float32) / 255
    mean = torch.tensor(make.IMAGENET_MEAN)[:, None, None]
    std = torch.tensor(make.IMAGENET_STD)[:, None, None]
    return t.sub(mean).div(std).numpy()


class Diffs:
    """Comparisons of one case; ``report`` prints the largest float differences, then fails on any mismatch
    (naming the library versions the released outputs were made with, and ours)."""

    def __init__(self, case: str, made_with: dict[str, str]):
        self.case, self.made_with, self.rows, self.bad = case, made_with, [], []

    def equal(self, name: str, ours, theirs) -> None:
        ours, theirs = np.asarray(ours), np.asarray(theirs)
        same = ours.shape == theirs.shape and np.array_equal(ours, theirs)
        self.rows.append(f"{name}: {'equal' if same else 'DIFFERENT'}")
        if not same:
            n = int((ours != theirs).sum()) if ours.shape == theirs.shape else "shape"
            self.bad.append(f"{name}: {ours.shape} vs {theirs.shape}, {n} values differ")

    def close(self, name: str, ours, theirs, atol: float = FLOAT_ATOL) -> None:
        ours, theirs = np.asarray(ours, np.float64), np.asarray(theirs, np.float64)
        if ours.shape != theirs.shape:
            self.bad.append(f"{name}: shape {ours.shape} vs {theirs.shape}")
            return
        diff = float(np.abs(ours - theirs).max(initial=0.0))
        self.rows.append(f"{name}: max |diff| {diff:.3g}")
        over = np.abs(ours - theirs) > atol + FLOAT_RTOL * np.abs(theirs)
        if over.any() or np.isnan(ours).any() != np.isnan(theirs).any():
            self.bad.append(
                f"{name}: max |diff| {diff:.3g}, {int(over.sum())} values beyond {atol} + {FLOAT_RTOL} x |value|"
            )

    def rounding(self, name: str, ours, theirs) -> None:
        """uint8 images equal up to the rounding of float filters: within :data:`NOISE_ATOL`, and differing in at
        most :data:`NOISE_MAX_FRACTION` of the values."""
        ours, theirs = np.asarray(ours, np.int64), np.asarray(theirs, np.int64)
        if ours.shape != theirs.shape:
            self.bad.append(f"{name}: shape {ours.shape} vs {theirs.shape}")
            return
        diff = np.abs(ours - theirs)
        frac = float((diff > 0).mean()) if diff.size else 0.0
        self.rows.append(f"{name}: max |diff| {int(diff.max(initial=0))}, {frac:.2%} differ")
        if diff.max(initial=0) > NOISE_ATOL or frac > NOISE_MAX_FRACTION:
            self.bad.append(f"{name}: max |diff| {int(diff.max(initial=0))}, {frac:.2%} of the values differ")

    def report(self) -> None:
        print(f"\n[{self.case}] " + "; ".join(self.rows))
        ours = {"numpy": np.__version__, "opencv": cv2.__version__, "torch": torch.__version__}
        assert not self.bad, (
            f"{self.case}: ours and the released reader differ: "
            + "; ".join(self.bad)
            + f" (released outputs made with {self.made_with}, this run {ours})"
        )


def _test_item(case, root: Path, cfg: dict):
    name, reader, where, index, seed = case
    if reader == "nocs_test":
        ds = NOCSTestDataset(
            root, where, image_size=cfg["test_size"], num_points=cfg["test_points"], on_bad_frame="raise"
        )
    else:
        ds = HouseCat6DTestDataset(
            root, image_size=cfg["hc_test_size"], num_points=cfg["hc_test_points"], on_bad_frame="raise"
        )
    return ds[(index, seed)]


def _train_item(case, root: Path, cfg: dict):
    name, reader, where, index, seed = case
    if reader == "nocs_train":
        ds = NOCSTrainDataset(
            root, where, image_size=cfg["train_size"], num_points=cfg["train_points"],
            outlier_threshold=cfg["outlier_th"], color_jitter=False, on_bad_frame="raise",
        )  # fmt: skip
    else:
        ds = HouseCat6DTrainDataset(
            root, image_size=cfg["hc_train_size"], num_points=cfg["hc_train_points"], color_jitter=False,
            on_bad_frame="raise",
        )  # fmt: skip
    return ds[(index, seed)]


@pytest.mark.parametrize("case", [c for c in make.CASES if c[1].endswith("_test")], ids=lambda c: c[0])
def test_test_readers_equal_released(case, roots, released, meta) -> None:
    """Every detection of one frame: points, crops, choose and what the metric reads."""
    name = case[0]
    item = _test_item(case, roots["nocs" if case[1].startswith("nocs") else "housecat6d"], meta["config"])
    theirs = {k.split(".", 1)[1]: v for k, v in released.items() if k.startswith(f"{name}.")}
    d = Diffs(name, meta["versions"])
    d.equal("kept detections", int(item["kept"].sum()), len(theirs["pts"]))
    d.equal("draws", ["choice"] * int(item["kept"].sum()), theirs["draws"])
    d.close("pts", item["pts"], theirs["pts"])
    d.close("rgb", item["rgb"], _torchvision_normalize(theirs["rgb"]))
    d.equal("choose", item["choose"], theirs["choose"])
    d.equal("category", item["category"], theirs["category_label"])
    d.equal("pred_class_ids", item["pred_class_ids"] + 1, theirs["pred_class_ids"])  # the files' 1-based ids
    d.equal("pred_bboxes", item["pred_bboxes"], theirs["pred_bboxes"])
    d.close("pred_scores", item["pred_scores"], theirs["pred_scores"])
    d.equal("gt_class_ids", item["gt_class_ids"] + 1, theirs["gt_class_ids"])
    d.equal("gt_bboxes", item["gt_bboxes"], theirs["gt_bboxes"])
    d.close("gt_RTs", item["gt_RTs"], theirs["gt_RTs"])
    d.close("gt_scales", item["gt_scales"], theirs["gt_scales"])
    if "gt_handle_visibility" in theirs:
        d.equal("gt_handle_visibility", item["gt_handle_visibility"], theirs["gt_handle_visibility"])
    d.report()


@pytest.mark.parametrize("case", [c for c in make.CASES if c[1].endswith("_train")], ids=lambda c: c[0])
def test_training_readers_equal_released(case, roots, released, meta) -> None:
    """One training sample with the released draws (instance, pixels, point noise, image noise; no colour jitter)."""
    name = case[0]
    item = _train_item(case, roots["nocs" if case[1].startswith("nocs") else "housecat6d"], meta["config"])
    theirs = {k.split(".", 1)[1]: v for k, v in released.items() if k.startswith(f"{name}.")}
    d = Diffs(name, meta["versions"])
    d.close("pts", item["pts"], theirs["pts"])
    ours_u8 = _u8(item["rgb"].numpy())
    d.rounding("rgb (uint8 crop, image noise on)", ours_u8, theirs["rgb"])
    d.close("rgb (normalised)", item["rgb"], _torchvision_normalize(ours_u8))
    d.equal("choose", item["choose"], theirs["choose"])
    d.equal("category", item["category"].reshape(1), theirs["category_label"])
    d.close("rotation", item["rotation"], theirs["rotation_label"])
    d.close("translation", item["translation"], theirs["translation_label"])
    d.close("size", item["size"], theirs["size_label"])
    if "pc_mask" in theirs:
        d.equal("pc_mask", item["pc_mask"], theirs["pc_mask"].astype(bool))
        d.close("model_points", item["model_points"], theirs["model"])
    d.report()


def _u8(rgb: np.ndarray) -> np.ndarray:
    """The uint8 ``(S, S, 3)`` crop a normalised ``(3, S, S)`` input came from."""
    mean, std = np.array(make.IMAGENET_MEAN)[:, None, None], np.array(make.IMAGENET_STD)[:, None, None]
    return np.moveaxis(np.rint((rgb.astype(np.float64) * std + mean) * 255).astype(np.uint8), 0, -1)


def test_image_noise_equals_released(released, meta) -> None:
    """``official_image_noise`` and the released ``rgb_add_noise`` on one patch, for seeds that run every branch."""
    patch = released["noise_patch"]
    seeds = sorted(int(k[6:]) for k in released if k.startswith("noise_") and k[6:].isdigit())
    ran = {b for s in seeds for b in released[f"noise_{s}_branches"].tolist()}
    assert ran == set(make.NOISE_BRANCHES), ran
    d = Diffs("image noise", meta["versions"])
    for s in seeds:
        d.rounding(f"seed {s} ({', '.join(released[f'noise_{s}_branches'].tolist())})",
                   augment.official_image_noise(patch, np.random.default_rng(s)), released[f"noise_{s}"])  # fmt: skip
    d.report()
