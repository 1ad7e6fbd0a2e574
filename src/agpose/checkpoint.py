"""Reading the checkpoints that ``agpose.train`` writes, with errors that name the file and the fix.

* :func:`read_checkpoint`: a checkpoint file -> its dict (``state_dict``, ``agpose_model_config``, ...).
* :func:`read_ckpt_path`: the same for the ``ckpt_path`` of a run config, the error naming the key.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig

from agpose.errors import CheckpointError


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint of ``agpose.train`` on the CPU, or raise :class:`CheckpointError` naming the file.

    Refused, each with its fix: a missing file, an unreadable or truncated one (a job killed while writing
    it), a file that is not a Lightning checkpoint, and an official AG-Pose checkpoint (bare weights, read
    by ``agpose.models.load_official``). Returns the checkpoint dict (``state_dict``, and ``agpose_model_config``
    / ``agpose_data_shape`` when ``agpose.train`` wrote it).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"{path}: no such checkpoint file (agpose.train writes <run dir>/checkpoints/last.ckpt and "
            "epoch_XXX.ckpt; check the path)"
        )
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:
        first_line = str(err).splitlines()[0] if str(err) else ""
        raise CheckpointError(
            f"{path}: not a readable checkpoint ({type(err).__name__}: {first_line}); it may be truncated (a "
            "copy cut short, a full disk): use another one (e.g. the previous epoch_XXX.ckpt in the same folder)"
        ) from None
    if not isinstance(ckpt, dict) or not isinstance(ckpt.get("state_dict"), dict):
        raise CheckpointError(
            f"{path}: not a checkpoint of agpose.train (no 'state_dict' entry); an official AG-Pose "
            "checkpoint is read with agpose.models.load_official(path)"
        )
    if "agpose_model_config" not in ckpt and not any(k.startswith("net.") for k in ckpt["state_dict"]):
        raise CheckpointError(
            f"{path}: holds no agpose.train weights (no 'net.*' keys); an official AG-Pose checkpoint is "
            "read with agpose.models.load_official(path)"
        )
    return ckpt


def read_ckpt_path(cfg: DictConfig) -> dict[str, Any]:
    """:func:`read_checkpoint` of ``cfg.ckpt_path``; its error names the key (``ckpt_path=...: ...``)."""
    try:
        return read_checkpoint(str(cfg.ckpt_path))
    except CheckpointError as err:
        raise CheckpointError(f"ckpt_path={err}") from None
