"""The released AG-Pose readers' outputs on a small synthetic tree, for ``tests/test_released_readers.py``.

Run from the repository root, with a checkout of the released code (https://github.com/Leeiieeo/AG-Pose; only
its ``provider/``, ``utils/`` and ``config/`` are read)::

    PYTHONPATH=src python tests/data/released_readers/make_released_readers.py /path/to/AG-Pose [--commit SHA]

It needs what agpose needs (numpy, torch, OpenCV, Pillow, PyYAML), not torchvision: ``transforms.ToTensor``,
``Normalize`` and ``Compose`` are stubbed here with torchvision's arithmetic (``x / 255``, ``(x - mean) / std``
in float32), ``ColorJitter`` as the identity (its draws come from torch's generator and its ops are
torchvision's, so colour jitter is not compared: our readers run with ``color_jitter=False``). It writes, beside
itself, ``released_readers.npz`` (the outputs, 1.3 MB) and ``tree_md5.json`` (md5s of every file of the
generated trees: of its bytes and of its content, :func:`tree_md5`), in about 15 s on one core.

What it does:

1. :func:`make_trees`: a NOCS tree (folder ``data``, as the released composed-depth path rule wants) and a
   HouseCat6D tree from ``agpose.data.synthetic`` with fixed seeds and counts; their md5s are taken; then
   :func:`punch_holes` zeroes squares and a stripe of depth inside the boxes of a few frames, so that every step
   of the hole filling has work (the synthetic REAL-like depth has holes of at most about 15 pixels: edges,
   grazing angles, single pixels; the CAMERA composed depth none on the objects).
2. The released dataset classes (``provider/nocs_dataset.py``, ``provider/housecat6d_dataset.py``) are imported
   from the checkout with the stubs in ``sys.modules``. Their ``np.random`` is replaced by :class:`LegacyRandom`:
   the legacy calls they make (``rand``, ``randn``, ``randint``, ``choice``, ``normal``, ``shuffle``) drawn from
   a ``numpy.random.Generator`` seeded per case. Our readers draw from ``default_rng(seed)`` in the same order
   with the same distributions, so both pick the same instance, pixels, point noise and image noise.
3. :data:`CASES` are run: every detection of one frame of the REAL275-, CAMERA25- and HouseCat6D-layout test
   sets (test readers), one training sample of each training reader (NOCS real, NOCS camera, HouseCat6D; point
   and image noise on), and the released ``rgb_add_noise`` alone on a stored 64 x 64 patch with seeds chosen so
   that every branch (sharpen, motion blur, both Gaussian blurs, both noise levels, the extra noise) runs.
   The network's RGB input is stored as the uint8 crop it was normalised from (checked to give the released
   float tensor back bit for bit), to keep the file small.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pickle
import subprocess
import sys
import types
from pathlib import Path
from typing import Any

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
NPZ, MD5 = HERE / "released_readers.npz", HERE / "tree_md5.json"

#: The generated trees: arguments of ``agpose.data.synthetic.generate``.
NOCS_TREE = dict(n_train=2, n_test=2, seed=11, n_models_train=1, n_models_test=1)
HOUSECAT6D_TREE = dict(n_train=2, n_test=1, seed=11, n_train_scenes=1, n_val_scenes=1, n_test_scenes=1)
#: Frames whose depth PNG gets holes (relative to their tree's root).
HOLE_FRAMES = {
    "nocs": ["real/test/scene_1/0000", "real/train/scene_1/0000"],
    "housecat6d": ["test_scene1/000000", "scene01/000000"],
}
#: (name, reader, where, index, seed): ``where`` is the test split or training source; ``index`` the frame (the
#: sorted result pkl, list entry or rgb/*.png) the released and our reader both read; ``seed`` their generator's.
CASES = [
    ("real275", "nocs_test", "REAL275", 0, 101),
    ("camera25", "nocs_test", "CAMERA25", 0, 102),
    ("housecat6d_test", "housecat6d_test", "", 0, 103),
    ("real_train", "nocs_train", "real", 0, 104),
    ("camera_train", "nocs_train", "camera", 0, 122),  # draws the bowl: a symmetric class (canonicalised)
    ("housecat6d_train", "housecat6d_train", "", 0, 106),
]
#: Branches of ``rgb_add_noise`` that the image-noise cases must run between them.
NOISE_BRANCHES = ("plain", "sharpen", "motion", "gauss3", "gauss5", "sigma15", "sigma25", "extra")
#: The 64 x 64 patch of the image-noise cases: frame and top-left corner in the NOCS tree.
NOISE_PATCH = ("real/train/scene_1/0000_color.png", 200, 280)

IMAGENET_MEAN, IMAGENET_STD = [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]


# ------------------------------------------------------------------------------ shared with the test
def make_trees(base: Path) -> dict[str, Path]:
    """Generate both trees under ``base`` (``base/data``, ``base/housecat6d``); returns ``{layout: root}``."""
    from agpose.data.synthetic import generate

    nocs = generate(base / "data", progress=False, workers=1, **NOCS_TREE)  # type: ignore[arg-type]
    hc = generate(base / "housecat6d", layout="housecat6d", progress=False, workers=1, **HOUSECAT6D_TREE)
    return {"nocs": Path(nocs), "housecat6d": Path(hc)}


def _content(obj: Any) -> bytes:
    """A canonical byte form of unpickled label data: dict keys sorted, arrays as dtype, shape and values."""
    if isinstance(obj, dict):
        return b"{" + b",".join(repr(k).encode() + b":" + _content(obj[k]) for k in sorted(obj, key=repr)) + b"}"
    if isinstance(obj, (list, tuple)):
        return b"[" + b",".join(_content(v) for v in obj) + b"]"
    if isinstance(obj, np.ndarray) and obj.dtype != object:
        return f"{obj.dtype.str}{obj.shape}".encode() + np.ascontiguousarray(obj).tobytes()
    if isinstance(obj, np.ndarray):
        return _content(obj.tolist())
    return repr(obj.item() if isinstance(obj, np.generic) else obj).encode()


def tree_md5(root: Path) -> dict[str, dict[str, str]]:
    """``{relative path: {"bytes": md5 of the file, "content": md5 of what it holds}}`` of every file but the
    generator's marker (it holds the agpose version). The content of a PNG is its decoded pixels (shape, dtype,
    values), of a pickle its unpickled data (:func:`_content`), of any other file its bytes: the test compares
    contents, which another PNG encoder or pickle format would leave alone."""
    out = {}
    for path in sorted(p for p in root.rglob("*") if p.is_file() and p.name != ".agpose_synthetic.json"):
        data = path.read_bytes()
        content = data
        if path.suffix == ".png":
            arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            content = f"{arr.dtype.str}{arr.shape}".encode() + arr.tobytes()
        elif path.suffix == ".pkl":
            content = _content(pickle.loads(data))
        md5 = hashlib.md5
        out[path.relative_to(root).as_posix()] = {"bytes": md5(data).hexdigest(), "content": md5(content).hexdigest()}
    return out


def _hole_files(layout: str, root: Path, frame: str) -> tuple[Path, Path]:
    """The depth PNG and label pickle of a frame."""
    if layout == "nocs":
        depth = root / f"{frame}_depth.png"
        if frame.startswith("camera/"):
            depth = root / ("camera_full_depths" + frame[len("camera") :] + "_composed.png")
        return depth, root / f"{frame}_label.pkl"
    scene, stem = frame.split("/")
    return root / scene / "depth" / f"{stem}.png", root / scene / "labels" / f"{stem}_label.pkl"


def punch_holes(roots: dict[str, Path]) -> None:
    """Zero the depth of :data:`HOLE_FRAMES` inside each labelled box: a centred square of a third of the box's
    smaller side, a 4 x 4 square at its upper quarter and a 3-row stripe across its lower third. Deterministic."""
    for layout, frames in HOLE_FRAMES.items():
        for frame in frames:
            depth_path, label_path = _hole_files(layout, roots[layout], frame)
            depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
            with open(label_path, "rb") as f:
                boxes = np.asarray(pickle.load(f)["bboxes"]).reshape(-1, 4).astype(int)
            for y1, x1, y2, x2 in boxes:
                cy, cx, half = (y1 + y2) // 2, (x1 + x2) // 2, max(1, min(y2 - y1, x2 - x1) // 6)
                depth[cy - half : cy + half, cx - half : cx + half] = 0
                qy = y1 + (y2 - y1) // 4
                depth[qy : qy + 4, cx : cx + 4] = 0
                sy = y1 + 2 * (y2 - y1) // 3
                depth[sy : sy + 3, x1:x2] = 0
            cv2.imwrite(str(depth_path), depth)


def noise_patch(nocs_root: Path) -> np.ndarray:
    """The ``(64, 64, 3)`` uint8 RGB input of the image-noise cases."""
    name, r, c = NOISE_PATCH
    return np.ascontiguousarray(cv2.imread(str(nocs_root / name))[r : r + 64, c : c + 64, ::-1])


# --------------------------------------------------------------------------------- the released code
class LegacyRandom:
    """What the released readers call on ``np.random``, drawn from ``self.gen`` (a ``numpy.random.Generator``)
    with the same distributions: ``rand`` = ``random``, ``randn`` = ``standard_normal``, ``randint`` =
    ``integers``, ``choice``, ``normal`` and ``shuffle`` as they are. ``calls`` logs the method names and args."""

    def __init__(self) -> None:
        self.gen = np.random.default_rng(0)
        self.calls: list[tuple[str, tuple]] = []

    def seed(self, seed: int) -> None:
        self.gen, self.calls = np.random.default_rng(seed), []

    def rand(self):
        self.calls.append(("rand", ()))
        return self.gen.random()

    def randn(self, *shape):
        self.calls.append(("randn", shape))
        return self.gen.standard_normal(shape)

    def randint(self, low, high=None):
        self.calls.append(("randint", (low, high)))
        return self.gen.integers(low, high)

    def choice(self, a, size=None, replace=True):
        self.calls.append(("choice", (np.size(a), size, replace)))
        return self.gen.choice(a, size, replace=replace)

    def normal(self, loc=0.0, scale=1.0, size=None):
        self.calls.append(("normal", (loc, scale, size)))
        return self.gen.normal(loc, scale, size)

    def shuffle(self, x) -> None:
        self.calls.append(("shuffle", (len(x),)))
        self.gen.shuffle(x)


class _NumpyWith:
    """numpy, with ``random`` replaced (installed as the released modules' global ``np``)."""

    def __init__(self, random: LegacyRandom) -> None:
        self.random = random

    def __getattr__(self, name: str) -> Any:
        return getattr(np, name)


class _CV2Log:
    """cv2 that logs the filter calls of ``rgb_add_noise`` (which branches ran)."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, Any]] = []

    def __getattr__(self, name: str) -> Any:
        fn = getattr(cv2, name)
        if name in ("filter2D", "GaussianBlur"):

            def logged(*args, **kwargs):
                self.calls.append((name, args[2] if name == "filter2D" else args[1]))  # the kernel, the ksize
                return fn(*args, **kwargs)

            return logged
        return fn


def _torchvision_stub() -> types.ModuleType:
    import torch

    class ToTensor:  # an (H, W, C) uint8 array -> (C, H, W) float32 / 255, torchvision's arithmetic
        def __call__(self, pic):
            return torch.from_numpy(np.ascontiguousarray(pic.transpose(2, 0, 1))).contiguous().to(torch.float32) / 255

    class Normalize:
        def __init__(self, mean, std):
            self.mean, self.std = mean, std

        def __call__(self, t):
            mean = torch.as_tensor(self.mean, dtype=t.dtype)[:, None, None]
            std = torch.as_tensor(self.std, dtype=t.dtype)[:, None, None]
            return t.sub(mean).div(std)

    class Compose:
        def __init__(self, transforms):
            self.transforms = transforms

        def __call__(self, x):
            for t in self.transforms:
                x = t(x)
            return x

    class ColorJitter:  # not compared (torch's generator, torchvision's PIL ops): the identity
        def __init__(self, *args, **kwargs):
            pass

        def __call__(self, img):
            return img

    transforms = types.ModuleType("torchvision.transforms")
    transforms.ToTensor, transforms.Normalize, transforms.Compose = ToTensor, Normalize, Compose  # type: ignore[attr-defined]
    transforms.ColorJitter = ColorJitter  # type: ignore[attr-defined]
    tv = types.ModuleType("torchvision")
    tv.transforms = transforms  # type: ignore[attr-defined]
    return tv


def import_released(checkout: Path) -> tuple[dict[str, types.ModuleType], LegacyRandom]:
    """The released reader modules with the stubs in place, and the shared :class:`LegacyRandom`."""
    import importlib

    tv = _torchvision_stub()
    sys.modules["torchvision"], sys.modules["torchvision.transforms"] = tv, tv.transforms  # type: ignore[attr-defined]
    sys.path[:0] = [str(checkout), str(checkout / "provider")]
    mods = {
        name: importlib.import_module(name)
        for name in ("utils.data_utils", "utils.housecat6d_utils", "nocs_dataset", "housecat6d_dataset")
    }
    rnd = LegacyRandom()
    for mod in mods.values():
        mod.np = _NumpyWith(rnd)  # type: ignore[attr-defined]
    return mods, rnd


def _u8_of(rgb) -> np.ndarray:
    """The uint8 ``(..., S, S, 3)`` crop(s) that the stubbed ToTensor + Normalize turned into ``rgb`` ``(..., 3, S,
    S)``; asserts that normalising it again gives ``rgb`` bit for bit."""
    import torch

    x = rgb.numpy().astype(np.float64)
    mean, std = np.array(IMAGENET_MEAN)[:, None, None], np.array(IMAGENET_STD)[:, None, None]
    u8 = np.rint((x * std + mean) * 255).astype(np.uint8)
    t = torch.from_numpy(u8).to(torch.float32) / 255
    again = t.sub(torch.tensor(IMAGENET_MEAN)[:, None, None]).div(torch.tensor(IMAGENET_STD)[:, None, None])
    assert torch.equal(again, rgb), "the released RGB tensor is not a normalised uint8 image"
    return np.ascontiguousarray(np.moveaxis(u8, -3, -1))


def _np(t) -> np.ndarray:
    return t.numpy() if hasattr(t, "numpy") else np.asarray(t)


def released_case(mods, rnd: LegacyRandom, roots: dict[str, Path], case: tuple, cfg: dict) -> dict[str, np.ndarray]:
    """The released reader's output of one case, as arrays (RGB as uint8 ``(..., S, S, 3)``)."""
    name, reader, where, index, seed = case
    rnd.seed(seed)
    if reader == "nocs_test":
        dataset_name = {"REAL275": "real", "CAMERA25": "camera"}[where]
        ds = mods["nocs_dataset"].TestDataset(
            cfg["test_size"], cfg["test_points"], str(roots["nocs"]), "supervised", dataset_name
        )
        out = ds[index]
    elif reader == "housecat6d_test":
        ds = mods["housecat6d_dataset"].HouseCat6DTestDataset(
            cfg["hc_test_size"], cfg["hc_test_points"], str(roots["housecat6d"])
        )
        ds.test_img_list.sort()  # glob order otherwise; ours reads the frames sorted
        out = ds[index]
    elif reader == "nocs_train":
        data_type = {"real": "real_withLabel", "camera": "syn"}[where]
        ds = mods["nocs_dataset"].TrainingDataset(
            cfg["train_size"], cfg["train_points"], str(roots["nocs"]), data_type, threshold=cfg["outlier_th"]
        )
        rnd.seed(seed)
        out = ds[index]
    else:
        ds = mods["housecat6d_dataset"].HouseCat6DTrainingDataset(
            cfg["hc_train_size"], cfg["hc_train_points"], str(roots["housecat6d"])
        )
        rnd.seed(seed)  # its constructor shuffles with np.random
        out = ds._read_data(index)
    arrays = {k: _np(v) for k, v in out.items() if k not in ("rgb", "qo")}  # qo: a loss input, not a reader output
    arrays["rgb"] = _u8_of(out["rgb"])
    arrays["draws"] = np.array([c[0] for c in rnd.calls])  # the np.random calls made, in order
    return arrays


def noise_cases(mods, rnd: LegacyRandom, patch: np.ndarray, tries: int = 500) -> dict[str, np.ndarray]:
    """``rgb_add_noise`` on ``patch`` for the first seeds that, between them, run every :data:`NOISE_BRANCHES`."""
    du = mods["utils.data_utils"]
    log = _CV2Log()
    du.cv2 = log
    chosen: dict[str, np.ndarray] = {}
    missing = set(NOISE_BRANCHES)
    for seed in range(tries):
        rnd.seed(seed)
        log.calls = []
        out = du.rgb_add_noise(patch.copy())
        ran = set()
        for fn, arg in log.calls:
            if fn == "GaussianBlur":
                ran.add(f"gauss{arg[0]}")
            else:
                ran.add("sharpen" if (np.asarray(arg) < 0).any() else "motion")
        ran |= {f"sigma{args[0]}" for fn, args in rnd.calls if fn == "randint"}
        ran |= {"extra" for fn, _ in rnd.calls if fn == "normal"}
        if not ran & {"sharpen", "motion", "gauss3", "gauss5"}:
            ran.add("plain")
        if ran & missing:
            missing -= ran
            chosen[f"noise_{seed}"] = out
            chosen[f"noise_{seed}_branches"] = np.array(sorted(ran))
        if not missing:
            break
    du.cv2 = cv2
    assert not missing, f"no seed below {tries} runs {sorted(missing)}"
    return chosen


def released_config(checkout: Path) -> dict[str, Any]:
    """Crop sizes, point counts and the outlier threshold of the released configs."""
    import yaml

    real = yaml.safe_load((checkout / "config" / "REAL" / "camera_real.yaml").read_text())
    hc = yaml.safe_load((checkout / "config" / "HouseCat6D" / "housecat6d.yaml").read_text())
    return {
        "train_size": real["train_dataset"]["image_size"],
        "train_points": real["train_dataset"]["sample_num"],
        "outlier_th": real["train_dataset"]["outlier_th"],
        "test_size": real["test_dataset"]["img_size"],
        "test_points": real["test_dataset"]["sample_num"],
        "hc_train_size": hc["train_dataset"]["image_size"],
        "hc_train_points": hc["train_dataset"]["sample_num"],
        "hc_test_size": hc["test_dataset"]["img_size"],
        "hc_test_points": hc["test_dataset"]["sample_num"],
    }


def _commit(checkout: Path, given: str | None) -> str:
    if given:
        return given
    try:
        return subprocess.run(
            ["git", "-C", str(checkout), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv: list[str] | None = None) -> int:
    import tempfile

    import torch

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("checkout", type=Path, help="the released AG-Pose code (holds provider/, utils/, config/)")
    p.add_argument("--commit", help="the checkout's commit, when it is no git work tree")
    args = p.parse_args(argv)
    checkout = args.checkout.resolve()
    cfg = released_config(checkout)
    mods, rnd = import_released(checkout)
    with tempfile.TemporaryDirectory() as tmp:
        roots = make_trees(Path(tmp))
        md5 = {layout: tree_md5(root) for layout, root in roots.items()}
        punch_holes(roots)
        for layout, root in roots.items():
            holes = [_hole_files(layout, root, frame)[0].relative_to(root).as_posix() for frame in HOLE_FRAMES[layout]]
            md5[f"{layout}_with_holes"] = {k: v for k, v in tree_md5(root).items() if k in holes}
        arrays: dict[str, np.ndarray] = {}
        for case in CASES:
            for key, value in released_case(mods, rnd, roots, case, cfg).items():
                arrays[f"{case[0]}.{key}"] = value
        patch = noise_patch(roots["nocs"])
        arrays["noise_patch"] = patch
        arrays |= noise_cases(mods, rnd, patch)
    meta = {
        "released_commit": _commit(checkout, args.commit),
        "config": cfg,
        "cases": CASES,
        "versions": {"numpy": np.__version__, "opencv": cv2.__version__, "torch": torch.__version__},
    }
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez_compressed(NPZ, **arrays)
    MD5.write_text(json.dumps(md5, indent=1, sort_keys=True) + "\n")
    print(f"wrote {NPZ} ({NPZ.stat().st_size / 1e6:.2f} MB) and {MD5}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
