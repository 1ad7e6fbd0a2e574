"""AG-Pose network components; ``AGPose`` composes them (see ``models/agpose.py``)."""

from agpose.models.agpose import PRESETS, AGPose, build_agpose

__all__ = ["AGPose", "PRESETS", "build_agpose"]
