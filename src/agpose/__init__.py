"""agpose: AG-Pose (CVPR 2024) category-level 6D object pose estimation with Lightning and Hydra."""

__version__ = "0.1.0"

#: Category names in 0-based id order (tensors); NOCS files use 1-based ids.
CATEGORIES: tuple[str, ...] = ("bottle", "bowl", "camera", "can", "laptop", "mug")
#: 0-based ids of the categories that are rotationally symmetric about their y axis.
SYMMETRIC_IDS: tuple[int, ...] = (0, 1, 3)
