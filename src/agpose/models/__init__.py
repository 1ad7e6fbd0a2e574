"""AG-Pose network components; ``AGPose`` composes them (see ``models/agpose.py``). The presets are the
YAML files of ``conf/model/``: ``AGPose.from_preset("agpose")`` (paper) or ``"agpose_official"``."""

from agpose.models.agpose import AGPose
from agpose.models.official import load_official

__all__ = ["AGPose", "load_official"]
