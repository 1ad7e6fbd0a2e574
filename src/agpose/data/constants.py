"""Constants of the NOCS data (CAMERA25 / REAL275) and of HouseCat6D, in one place for the generators and the readers."""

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

#: HouseCat6D frames (rows, columns), fixed in the released readers (``provider/housecat6d_dataset.py``).
HOUSECAT6D_IMAGE_HEIGHT: int = 852
HOUSECAT6D_IMAGE_WIDTH: int = 1096
#: Folder of the HouseCat6D object meshes (``<class>/<class>-<name>.obj``, metric, object frame).
HOUSECAT6D_MODEL_DIR: str = "obj_models_small_size_final"
