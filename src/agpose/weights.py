"""Pretrained weights as a user gets them: through torch.hub's checkpoint cache.

Two files are known by name (:data:`REGISTRY`):

| name | file | from |
|---|---|---|
| ``imagenet`` | ``resnet18-5c106cde.pth`` (torchvision's ImageNet ResNet-18, the file the released code loads) | ``download.pytorch.org`` |
| ``dinov2`` | ``dinov2_vits14_pretrain.pth`` (DINOv2 ViT-S/14, LVD-142M) | ``dl.fbaipublicfiles.com`` |

:func:`resolve_weights` turns a name or an explicit file path into the path of a file on disk. A name is
looked up in the cache folder ``torch.hub.get_dir()/checkpoints`` (``$TORCH_HOME/hub/checkpoints/``, the
folder ``torch.hub.load_state_dict_from_url`` and torchvision fill, so a file fetched by either is found
here too); a missing file is downloaded there with ``torch.hub.download_url_to_file`` unless offline mode
is on (``offline=True`` or the environment variable ``AGPOSE_OFFLINE=1``), which never touches the network.
A file that is missing and cannot be downloaded raises :class:`~agpose.errors.InputError` with one line that
names the file, the folder to put it in, its URL and the alternative of passing an explicit path.

:func:`find_weights` is the lenient form for CPU demos: with ``if_missing="random"`` it looks in the cache only
(never downloads) and returns None when the file is not there, so the caller starts from random weights and
says so in the log.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch

from agpose.errors import InputError

__all__ = [
    "CHECKPOINT",
    "OFFLINE_ENV",
    "REGISTRY",
    "WeightsFile",
    "cache_dir",
    "cached_path",
    "find_weights",
    "is_offline",
    "resolve_weights",
]

log = logging.getLogger(__name__)

OFFLINE_ENV = "AGPOSE_OFFLINE"
#: A backbone's weights argument when a checkpoint loaded after construction fills it (no file is read).
CHECKPOINT = "checkpoint"


@dataclass(frozen=True)
class WeightsFile:
    """One downloadable file: its cache file name, URL and (optional) SHA-256 prefix that torch.hub checks."""

    filename: str
    url: str
    hash_prefix: str | None = None
    description: str = ""


REGISTRY: dict[str, WeightsFile] = {
    "imagenet": WeightsFile(
        filename="resnet18-5c106cde.pth",
        url="https://download.pytorch.org/models/resnet18-5c106cde.pth",
        hash_prefix="5c106cde",
        description="torchvision ImageNet ResNet-18",
    ),
    "dinov2": WeightsFile(
        filename="dinov2_vits14_pretrain.pth",
        url="https://dl.fbaipublicfiles.com/dinov2/dinov2_vits14/dinov2_vits14_pretrain.pth",
        hash_prefix=None,  # the DINOv2 release publishes no hash (its hub code loads without check_hash)
        description="DINOv2 ViT-S/14",
    ),
}


def cache_dir() -> Path:
    """torch.hub's checkpoint cache, ``torch.hub.get_dir()/checkpoints`` (``$TORCH_HOME/hub/checkpoints``)."""
    return Path(torch.hub.get_dir()) / "checkpoints"


def cached_path(name: str) -> Path:
    """Where the registry file ``name`` lives in the cache (whether or not it is there)."""
    return cache_dir() / _entry(name).filename


def is_offline(offline: bool | None = None) -> bool:
    """``offline`` when given, else whether ``AGPOSE_OFFLINE`` is set to ``1``/``true``/``yes``/``on``."""
    if offline is not None:
        return offline
    return os.environ.get(OFFLINE_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def _unknown(name: str) -> InputError:
    known = ", ".join(sorted(REGISTRY))
    return InputError(f"unknown pretrained weights {name!r}: expected one of {known} or the path of an existing file")


def _entry(name: str) -> WeightsFile:
    if name not in REGISTRY:
        raise _unknown(name)
    return REGISTRY[name]


def _looks_like_path(spec: str) -> bool:
    return os.sep in spec or "/" in spec or spec.startswith((".", "~")) or Path(spec).suffix != ""


def _missing_message(name: str, entry: WeightsFile, dst: Path, reason: str) -> str:
    reason = " ".join(reason.split())  # one line, whatever the exception text holds
    return (
        f"pretrained weights {name!r} ({entry.description}): {entry.filename} is not in {dst.parent} and {reason}; "
        f"download {entry.url} to {dst}, or pass the path of the file instead of {name!r}"
    )


def resolve_weights(spec: str | os.PathLike[str], offline: bool | None = None) -> Path:
    """The file for ``spec``: a registry name (``imagenet``, ``dinov2``) or an explicit file path.

    A registry name gives the cached file ``cache_dir()/<filename>`` when present; otherwise, unless offline
    (``offline=True`` or ``AGPOSE_OFFLINE=1``), the file is downloaded there (torch.hub, with its hash check
    where the registry has a prefix). A name is tried as a registry name first; write ``./imagenet`` for a
    local file of that name. An explicit path must name an existing file.

    Raises:
        InputError: an explicit path that does not exist, an unknown name, or a registry file that is
            missing and cannot be downloaded (offline, no network, bad hash): one line naming the file, the
            cache folder, the URL and the alternative of an explicit path.
    """
    if not isinstance(spec, str):
        spec = os.fspath(spec)
    if spec in REGISTRY:
        return _resolve_registered(spec, is_offline(offline))
    path = Path(spec).expanduser()
    if path.is_file():
        return path
    if path.exists():
        raise InputError(f"pretrained weights {spec!r}: {path} is not a file")
    if _looks_like_path(spec):
        raise InputError(f"pretrained weights file not found: {path}")
    raise _unknown(spec)


def _resolve_registered(name: str, offline: bool) -> Path:
    entry = REGISTRY[name]
    dst = cache_dir() / entry.filename
    if dst.is_file():
        return dst
    if offline:
        raise InputError(_missing_message(name, entry, dst, f"offline mode ({OFFLINE_ENV}=1) does not download"))
    log.info("downloading %s to %s", entry.url, dst)
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        torch.hub.download_url_to_file(entry.url, str(dst), hash_prefix=entry.hash_prefix, progress=True)
    except OSError as exc:  # URLError, HTTPError, timeouts, an unwritable cache folder
        raise InputError(_missing_message(name, entry, dst, f"the download failed ({exc})")) from exc
    except RuntimeError as exc:  # torch.hub's hash check (the partial file is removed)
        raise InputError(_missing_message(name, entry, dst, f"the download was rejected ({exc})")) from exc
    return dst


def find_weights(spec: str | os.PathLike[str], if_missing: Literal["error", "random"] = "error") -> Path | None:
    """:func:`resolve_weights`, or with ``if_missing="random"`` the cached file of a registry name or None
    (nothing is downloaded; an explicit path must still exist)."""
    if if_missing not in ("error", "random"):
        raise InputError(f"if_missing={if_missing!r}: expected 'error' or 'random'")
    if if_missing == "error" or not (isinstance(spec, str) and spec in REGISTRY):
        return resolve_weights(spec)
    path = cached_path(spec)
    return path if path.is_file() else None
