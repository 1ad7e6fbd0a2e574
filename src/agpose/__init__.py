"""agpose: AG-Pose (CVPR 2024) category-level 6D object pose estimation with Lightning and Hydra."""

__version__ = "0.1.0"

import os as _os

from omegaconf import OmegaConf as _OmegaConf

# ``${agpose.cwd:}`` in conf/paths: the directory a command is launched from. Hydra's ``${hydra:runtime.cwd}``
# is not resolvable when the basic sweeper computes ``hydra.sweep.dir`` (before the Hydra config is set),
# which broke every multirun; jobs do not change directory (``hydra.job.chdir: false``), so this is the same.
if not _OmegaConf.has_resolver("agpose.cwd"):
    _OmegaConf.register_new_resolver("agpose.cwd", _os.getcwd)
