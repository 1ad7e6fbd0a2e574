"""AG-Pose network components; ``AGPose`` composes them (see ``models/agpose.py``)."""

from agpose.models.agpose import PRESETS, AGPose, build_agpose
from agpose.models.official import load_official

__all__ = ["AGPose", "PRESETS", "build_agpose", "load_official"]
