"""Constants of the NOCS data (CAMERA25 / REAL275), in one place for the generator and the readers."""

from __future__ import annotations

#: Camera intrinsics (fx, fy, cx, cy) in pixels.
CAMERA_INTRINSICS: tuple[float, float, float, float] = (577.5, 577.5, 319.5, 239.5)
REAL_INTRINSICS: tuple[float, float, float, float] = (591.0125, 590.16775, 322.525, 244.11084)

#: Image size of every NOCS frame (rows, columns).
IMAGE_HEIGHT: int = 480
IMAGE_WIDTH: int = 640

#: Depth PNGs hold millimetres; tensors hold metres.
DEPTH_SCALE: float = 1000.0

#: ShapeNet synset of each category, by 1-based NOCS class id.
SYNSETS: dict[int, str] = {
    1: "02876657",  # bottle
    2: "02880940",  # bowl
    3: "02942699",  # camera
    4: "02946921",  # can
    5: "03642806",  # laptop
    6: "03797390",  # mug
}

#: Mask value of background pixels.
MASK_BACKGROUND: int = 255
