"""Pose and size of every detected instance of an RGB-D frame.

Python::

    from agpose.predict import Predictor
    predictor = Predictor.from_checkpoint("logs/train/runs/<time>/checkpoints/last.ckpt")
    poses = predictor(color, depth_mm, REAL_INTRINSICS, masks, class_ids)   # one dict (or None) per mask

There ``class_ids`` are 0-based, as every tensor in agpose (0 bottle, 1 bowl, 2 camera, 3 can, 4 laptop, 5 mug).

Command line (masks from a NOCS-style instance PNG)::

    python -m agpose.predict CKPT --color F_color.png --depth F_depth.png --mask F_mask.png \\
        --instance 1=mug --instance 2=1 [--intrinsics real|camera|fx,fy,cx,cy] [--out poses.json]

``--instance ID=CLASS``: ID is the mask value, CLASS a category name or its 1-based NOCS id, as in NOCS meta
files: 1 bottle, 2 bowl, 3 camera, 4 can, 5 laptop, 6 mug (``2=1`` is a bottle); a checkpoint of a run on your own
categories (``data.category_set``) takes theirs. A folder of frames: ``--scene DIR`` (a BOP scene) or ``--frames
DIR`` (loose NOCS-style files), with pictures and keypoints: :mod:`agpose.predict_scene`. The JSON has ``units``,
``intrinsics``, ``checkpoint``, ``weights`` (how they were chosen: :func:`agpose.checkpoint.weights_of`),
``category_set`` (what the class ids number) and one entry per instance with ``category``, ``class_id`` (1-based),
``score`` (1.0: the masks are given, there is no detector), ``status`` and the camera-frame pose
``rotation`` (3x3), ``translation`` (m), ``size`` (m, positive extents); an instance with too few valid depth
pixels has a ``status`` that says so and null pose fields.

The preprocessing is the test reader's (``agpose.data.preprocess.prepare_detections``): hole filling, the
official crop window, 1024 sampled pixels, a detection kept only with more than 16 valid pixels.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from agpose.checkpoint import net_config_for_restore, read_checkpoint, weights_of
from agpose.data import preprocess as pp
from agpose.data.constants import CAMERA_INTRINSICS, REAL_INTRINSICS
from agpose.data.depth import fill_missing
from agpose.errors import CheckpointError, InputError
from agpose.geometry import CATEGORIES, CATEGORY_SETS


class Predictor:
    """Run an AG-Pose network on whole frames.

    Args:
        net: an ``agpose.models.AGPose`` (put in eval mode here).
        image_size, num_points: crop side S and points per instance N the network was trained with.
        device: where the network runs.
        fill_holes: IP-Basic depth hole filling, as the official test preprocessing.
        min_pixels: a detection is used only with more than this many valid pixels (official 16).
        seed: seed of the pixel sampling.
        category_set: the categories the class ids number (:data:`agpose.geometry.CATEGORY_SETS`; a checkpoint's
            is its run's ``data.category_set``).
    """

    def __init__(
        self,
        net: nn.Module,
        image_size: int = 192,
        num_points: int = 1024,
        device: str | torch.device = "cpu",
        fill_holes: bool = True,
        min_pixels: int = 16,
        seed: int = 0,
        category_set: str = "nocs",
    ) -> None:
        if category_set not in CATEGORY_SETS:
            raise InputError(f"category_set {category_set!r} is not one of {', '.join(CATEGORY_SETS)}")
        self.category_set = category_set
        self.net = net.to(device).eval()
        self.image_size, self.num_points = int(image_size), int(num_points)
        self.device = torch.device(device)
        self.fill_holes, self.min_pixels = fill_holes, int(min_pixels)
        self.rng = np.random.default_rng(seed)
        # how the weights were chosen (agpose.checkpoint.weights_of), when loaded from a checkpoint
        self.weights: dict[str, Any] | None = None

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu", **kwargs: Any) -> Predictor:
        """Load a checkpoint written by ``agpose.train`` (network config and crop size are stored in it)."""
        from hydra.utils import instantiate

        ckpt = read_checkpoint(path)
        if "agpose_model_config" not in ckpt:
            raise CheckpointError(f"{path}: has no stored model config (written by an older agpose.train?)")
        net = instantiate(net_config_for_restore(ckpt["agpose_model_config"]))
        state = {k[len("net.") :]: v for k, v in ckpt["state_dict"].items() if k.startswith("net.")}
        net.load_state_dict(state)
        shape = ckpt.get("agpose_data_shape", {})
        kwargs = {**shape, "category_set": ckpt.get("agpose_category_set", "nocs"), **kwargs}
        predictor = cls(net, device=device, **kwargs)
        predictor.weights = weights_of(ckpt, path)
        return predictor

    @torch.no_grad()
    def __call__(
        self,
        color: np.ndarray,
        depth_mm: np.ndarray,
        intrinsics: Sequence[float],
        masks: np.ndarray,
        class_ids: Sequence[int],
    ) -> list[dict[str, np.ndarray] | None]:
        """Args: ``color`` (H,W,3) uint8 RGB, ``depth_mm`` (H,W) depth in millimetres, ``intrinsics``
        (fx, fy, cx, cy), ``masks`` (K,H,W) bool, ``class_ids`` (K,) 0-based (0 bottle ... 5 mug, the order
        of ``agpose.CATEGORIES``; NOCS files number them from 1).

        Returns one entry per mask: ``{"rotation" (3,3), "translation" (3,) m, "size" (3,) m}`` in the camera
        frame (``x_cam = R @ x_obj + t``, ``x_obj`` metric object coordinates in the box of extents ``size``;
        the columns of R are the object axes; sizes are absolute values, as the NOCS evaluation takes them),
        with the keypoints the pose is read off, ``"keypoints" (k,3)`` camera frame (m) and ``"keypoints_nocs"
        (k,3)`` their NOCS coordinates; or ``None`` for a mask with ``min_pixels`` or fewer valid depth pixels.
        """
        n_classes = len(CATEGORY_SETS[self.category_set].categories)
        color, depth_mm, masks, ids = _checked_inputs(color, depth_mm, intrinsics, masks, class_ids, n_classes)
        h, w = color.shape[:2]
        windows = _crop_windows(masks, h, w)
        depth = (
            depth_mm
            if depth_mm.dtype == np.uint16 or np.issubdtype(depth_mm.dtype, np.floating)
            else (depth_mm.astype(np.uint16))
        )
        if self.fill_holes and windows:
            depth = fill_missing(depth, window=pp.union_window(windows))
        kept, pts, rgbs, chooses = pp.prepare_detections(
            color,
            depth,
            np.moveaxis(masks, 0, -1),
            windows,
            intrinsics,
            self.image_size,
            self.num_points,
            self.min_pixels,
            self.rng,
        )
        results: list[dict[str, np.ndarray] | None] = [None] * len(masks)
        if not kept.any():
            return results
        batch = {
            "pts": torch.from_numpy(np.stack(pts)),
            "rgb": torch.from_numpy(np.stack(rgbs)),
            "choose": torch.from_numpy(np.stack(chooses)),
            "category": torch.from_numpy(ids[kept]),
        }
        out = self.net({k: v.to(self.device) for k, v in batch.items()})
        for row, j in enumerate(np.flatnonzero(kept)):
            keys = ("rotation", "translation", "size", "keypoints", "keypoints_nocs")  # keypoints: AGPose's
            pose = {k: out[k][row].float().cpu().numpy() for k in keys if k in out}
            pose["size"] = np.abs(pose["size"])  # an extent's sign is meaningless (the metric takes |size| too)
            results[j] = pose
        return results


def _checked_inputs(
    color: np.ndarray,
    depth_mm: np.ndarray,
    intrinsics: Sequence[float],
    masks: np.ndarray,
    class_ids: Sequence[int],
    n_classes: int = len(CATEGORIES),
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`Predictor.__call__`'s inputs as arrays (masks bool, class ids int64), each checked; raises
    ``ValueError`` naming the input."""
    color, depth_mm, masks = np.asarray(color), np.asarray(depth_mm), np.asarray(masks, dtype=bool)
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise ValueError(f"color must be (H,W,3) uint8, got {color.shape} {color.dtype}")
    h, w = color.shape[:2]
    if depth_mm.shape != (h, w):
        raise ValueError(f"depth_mm must be (H,W)=({h},{w}), got {depth_mm.shape}")
    if masks.ndim != 3 or masks.shape[1:] != (h, w):
        raise ValueError(f"masks must be (K,H,W) with H,W=({h},{w}), got {masks.shape}")
    ids = np.asarray(class_ids, dtype=np.int64).reshape(-1)
    if len(ids) != len(masks):
        raise ValueError(f"class_ids has {len(ids)} entries for {len(masks)} masks")
    if ((ids < 0) | (ids >= n_classes)).any():
        raise ValueError(f"class_ids must be 0-based in 0..{n_classes - 1}, got {ids.tolist()}")
    if len(intrinsics) != 4:
        raise ValueError(f"intrinsics must be (fx, fy, cx, cy), got {intrinsics}")
    return color, depth_mm, masks, ids


def _crop_windows(masks: np.ndarray, h: int, w: int) -> list:
    """The official crop window of each mask ``(K, H, W)`` of an ``h`` x ``w`` image; ``(0, 0, 0, 0)`` for an
    empty mask."""
    windows = []
    for m in masks:
        rows, cols = np.nonzero(m)
        if len(rows) == 0:
            windows.append((0, 0, 0, 0))
            continue
        windows.append(pp.crop_window([rows.min(), cols.min(), rows.max() + 1, cols.max() + 1], h, w))
    return windows


#: The CLI's class convention: names or 1-based NOCS ids.
CLASS_LIST = ", ".join(f"{i} {name}" for i, name in enumerate(CATEGORIES, start=1))

#: The ``units`` block of the CLI's JSON.
UNITS = {
    "rotation": "3x3 matrix, columns = object axes in the camera frame (x_cam = R @ x_obj + t, x_obj in metres)",
    "translation": "m, camera frame (OpenCV: x right, y down, z forward)",
    "size": "m, the box extents along the object axes (absolute values; NOCS coordinates: x_obj = |size| x_nocs)",
    "score": "detection score; 1.0 for every instance: the masks are given, there is no detector",
    "class_id": "1-based id of the category set (NOCS: " + CLASS_LIST + ")",
}
#: ``--scene``'s ``units``: the frame's, and the keypoints'
UNITS_SCENE = {
    **UNITS,
    "keypoints": "(k, 3) m, camera frame: the keypoints the pose is fitted to",
    "keypoints_nocs": "(k, 3) the keypoints' NOCS coordinates (x_obj = |size| x_nocs, within +-0.5 of the box)",
    "seconds": "the network's time on the image (preprocessing included)",
}


def _intrinsics(text: str) -> tuple[float, float, float, float]:
    if text == "real":
        return REAL_INTRINSICS
    if text == "camera":
        return CAMERA_INTRINSICS
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4 or not all(np.isfinite(values)) or values[0] <= 0 or values[1] <= 0:
        raise argparse.ArgumentTypeError(f"expected real, camera or fx,fy,cx,cy (fx, fy > 0), got {text!r}")
    return tuple(values)  # type: ignore[return-value]


def _instance(text: str, names: Sequence[str] = CATEGORIES) -> tuple[int, int]:
    """``ID=CLASS`` -> (mask value, 0-based class id); CLASS is a name of ``names`` or its 1-based id."""
    inst, sep, cls = text.partition("=")
    if not sep or not inst.strip().isdigit():
        raise InputError(f"argument --instance: expected ID=CLASS with an integer mask value, e.g. 1=mug, got {text!r}")
    cls = cls.strip()
    if cls.lower() in names:
        return int(inst), list(names).index(cls.lower())
    if cls.isdigit() and 1 <= int(cls) <= len(names):
        return int(inst), int(cls) - 1
    listed = ", ".join(f"{i} {name}" for i, name in enumerate(names, start=1))
    raise InputError(f"argument --instance: unknown class {cls!r} in {text!r}: use a name or a 1-based id ({listed})")


def _parser() -> argparse.ArgumentParser:
    """The command line (module docstring)."""
    ap = argparse.ArgumentParser(
        prog="python -m agpose.predict", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("checkpoint", help="a checkpoint written by agpose.train")
    ap.add_argument("--color", help="RGB image (PNG/JPEG)")
    ap.add_argument("--depth", help="depth PNG in millimetres (uint16, or NOCS 3-channel)")
    ap.add_argument("--mask", help="instance mask PNG (8-bit instance ids, background 255)")
    scene = ap.add_argument_group("a folder of frames (agpose.predict_scene)")
    scene.add_argument("--scene", type=Path, help="a BOP scene folder: every image, its annotations' visible masks")
    scene.add_argument("--frames", type=Path, help="a folder of <name>_color/_depth/_mask.png and _meta.txt frames")
    scene.add_argument("--categories", type=Path, help="object id -> category (default: DIR/../../categories.yaml)")
    scene.add_argument("--viz", type=Path, help="write each image with its predicted boxes, axes and keypoints here")
    scene.add_argument("--bop-results", type=Path, help="write the poses as a BOP results CSV (never over a file)")
    scene.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument(
        "--instance",
        action="append",
        default=[],
        metavar="ID=CLASS",
        help=f"mask value and its category, by name or 1-based id (NOCS: {CLASS_LIST}; a checkpoint of your own "
        "categories: theirs), e.g. 1=mug or 1=6; repeat per instance",
    )
    ap.add_argument("--intrinsics", type=_intrinsics, default=REAL_INTRINSICS, help="real, camera or fx,fy,cx,cy")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, help="write the poses as JSON here (default: print); never over a file")
    return ap


def _check_flags(ap: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """The outputs that exist already and the flag combinations the command refuses: one usage error each."""
    for flag, given in (("--out", args.out), ("--bop-results", args.bop_results)):
        if given is not None and given.exists():
            ap.error(f"{flag} {given} exists: choose a new file name (agpose never writes over a file)")
    if args.scene is not None and args.frames is not None:
        ap.error("give --scene DIR or --frames DIR, not both")
    if args.frames is not None and args.bop_results is not None:
        ap.error("--bop-results needs --scene (the BOP models give the model frame); --frames writes the JSON")


def main(argv: list[str] | None = None) -> int:
    from agpose.data.reader import BadFrameError, load_color, load_depth, load_mask

    ap = _parser()
    args = ap.parse_args(argv)
    _check_flags(ap, args)
    if args.scene is not None or args.frames is not None:
        return _main_scene(args)
    if not (args.color and args.depth and args.mask):
        ap.error("give --color, --depth and --mask (one frame), --scene DIR (a BOP scene) or --frames DIR (a folder)")
    if not args.instance:
        ap.error("give at least one --instance ID=CLASS")
    try:
        predictor = Predictor.from_checkpoint(args.checkpoint, device=args.device)
        names = CATEGORY_SETS[predictor.category_set].categories
        instances = [_instance(text, names) for text in args.instance]
        color, depth, mask_image = load_color(args.color), load_depth(args.depth), load_mask(args.mask)
        inst_ids, classes = [i for i, _ in instances], [c for _, c in instances]
        absent = [i for i in inst_ids if not (mask_image == i).any()]
        if absent:
            raise InputError(
                f"{args.mask}: no pixel has the mask value(s) {absent} given with --instance (values present: "
                f"{sorted(set(np.unique(mask_image).tolist()) - {255})})"
            )
        masks = np.stack([mask_image == i for i in inst_ids])
        poses = predictor(color, depth, args.intrinsics, masks, classes)
    except BadFrameError as err:  # a missing or unreadable image named on the command line
        print(f"error: {err.reason}: {err.path} (check the file given on the command line)", file=sys.stderr)
        return 2
    except (OSError, ValueError) as err:  # InputError is a ValueError
        print(f"error: {err}", file=sys.stderr)
        return 2
    fx, fy, cx, cy = (float(v) for v in args.intrinsics)
    records = []
    for i, c, p in zip(inst_ids, classes, poses):
        status = "ok" if p is not None else f"no valid depth: {predictor.min_pixels} or fewer valid depth pixels"
        pose = {k: (p[k].tolist() if p is not None else None) for k in ("rotation", "translation", "size")}
        records.append({"instance": i, "category": names[c], "class_id": c + 1, "score": 1.0, "status": status, **pose})
    payload = {
        "units": UNITS,
        "intrinsics": {"fx": fx, "fy": fy, "cx": cx, "cy": cy},
        "checkpoint": str(args.checkpoint),
        "weights": predictor.weights,
        "category_set": predictor.category_set,
        "instances": records,
    }
    text = json.dumps(payload, indent=2)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        ok = sum(r["status"] == "ok" for r in records)
        print(f"wrote {args.out}: {len(records)} instances, {ok} with a pose", file=sys.stderr)
    else:
        print(text)
    return 0


def _main_scene(args: argparse.Namespace) -> int:
    """``--scene DIR`` (every image of a BOP scene folder) or ``--frames DIR`` (every loose frame of a folder):
    :mod:`agpose.predict_scene`."""
    import logging

    from agpose.predict_scene import predict_frames, predict_scene, write_outputs

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    rows: list[str] = []
    skipped: list[dict[str, str]] = []
    try:
        predictor = Predictor.from_checkpoint(args.checkpoint, device=args.device)
        if args.scene is not None:
            frames, rows = predict_scene(predictor, args.scene, args.categories, args.viz, not args.no_progress)
        else:
            frames, skipped = predict_frames(predictor, args.frames, args.intrinsics, args.viz, not args.no_progress)
    except (OSError, ValueError) as err:  # DataError, InputError, CheckpointError are ValueErrors
        print(f"error: {err}", file=sys.stderr)
        return 2
    payload = {"units": UNITS_SCENE, "checkpoint": str(args.checkpoint), "weights": predictor.weights,
               "category_set": predictor.category_set, "frames": frames}  # fmt: skip
    if args.frames is not None:
        payload["skipped"] = skipped
    write_outputs(payload, rows, args.out, args.bop_results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
