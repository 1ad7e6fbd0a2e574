"""Pretrained-weight resolution through torch.hub's checkpoint cache. No test touches the network:
``TORCH_HOME`` points at ``tmp_path``, offline mode is on, and the download function is replaced."""

from __future__ import annotations

from pathlib import Path
from urllib.error import URLError

import pytest
import torch

from agpose.errors import InputError
from agpose.weights import REGISTRY, cache_dir, resolve_weights

DINO_URL = "https://dl.fbaipublicfiles.com/dinov2/dinov2_vits14/dinov2_vits14_pretrain.pth"
RESNET_URL = "https://download.pytorch.org/models/resnet18-5c106cde.pth"


@pytest.fixture(autouse=True)
def no_network(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A private torch hub folder, offline mode, and a download function that fails the test if called."""
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.setenv("AGPOSE_OFFLINE", "1")

    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError(f"network access attempted: {args}")

    monkeypatch.setattr(torch.hub, "download_url_to_file", forbidden)
    return tmp_path / "torch" / "hub" / "checkpoints"


def test_registry() -> None:
    assert REGISTRY["imagenet"].filename == "resnet18-5c106cde.pth"
    assert REGISTRY["imagenet"].url == RESNET_URL and REGISTRY["imagenet"].hash_prefix == "5c106cde"
    assert REGISTRY["dinov2"].filename == "dinov2_vits14_pretrain.pth"
    assert REGISTRY["dinov2"].url == DINO_URL


def test_cached_file_used(no_network: Path) -> None:
    assert cache_dir() == no_network
    no_network.mkdir(parents=True)
    (no_network / "dinov2_vits14_pretrain.pth").write_bytes(b"x")
    assert resolve_weights("dinov2") == no_network / "dinov2_vits14_pretrain.pth"


def test_explicit_path_used(tmp_path: Path) -> None:
    path = tmp_path / "my_weights.pth"
    path.write_bytes(b"x")
    assert resolve_weights(path) == path
    assert resolve_weights(str(path)) == path


def test_explicit_path_missing(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=f"not found: {tmp_path / 'nope.pth'}"):
        resolve_weights(tmp_path / "nope.pth")
    with pytest.raises(InputError, match="is not a file"):
        resolve_weights(tmp_path)


@pytest.mark.parametrize(
    ("name", "filename", "url"),
    [("dinov2", "dinov2_vits14_pretrain.pth", DINO_URL), ("imagenet", "resnet18-5c106cde.pth", RESNET_URL)],
)
def test_missing_offline_one_line_error(no_network: Path, name: str, filename: str, url: str) -> None:
    with pytest.raises(InputError) as info:
        resolve_weights(name)
    message = str(info.value)
    assert "\n" not in message
    assert filename in message and str(no_network) in message and url in message
    assert "offline" in message and "pass the path" in message


def test_offline_parameter_overrides_env(no_network: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("AGPOSE_OFFLINE")
    with pytest.raises(InputError, match="offline"):
        resolve_weights("dinov2", offline=True)


def test_online_download_into_cache(no_network: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []

    def fake_download(url: str, dst: str, hash_prefix: str | None = None, progress: bool = True) -> None:
        calls.append((url, dst, hash_prefix, progress))
        Path(dst).write_bytes(b"x")

    monkeypatch.setattr(torch.hub, "download_url_to_file", fake_download)
    dst = resolve_weights("imagenet", offline=False)
    assert dst == no_network / "resnet18-5c106cde.pth" and dst.is_file()
    assert calls == [(RESNET_URL, str(dst), "5c106cde", True)]


def test_failed_download_one_line_error(no_network: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def unreachable(*args: object, **kwargs: object) -> None:
        raise URLError("[Errno -3] Temporary failure\nin name resolution")

    monkeypatch.setattr(torch.hub, "download_url_to_file", unreachable)
    monkeypatch.setenv("AGPOSE_OFFLINE", "0")
    with pytest.raises(InputError) as info:
        resolve_weights("dinov2")
    message = str(info.value)
    assert "\n" not in message and "download failed" in message
    assert str(no_network / "dinov2_vits14_pretrain.pth") in message and DINO_URL in message


def test_unknown_name() -> None:
    with pytest.raises(InputError, match="unknown pretrained weights 'dinov3': expected one of dinov2, imagenet"):
        resolve_weights("dinov3")


def test_find_weights_falls_back_to_none_without_downloading(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, no_network: Path
) -> None:
    """The demo's lenient lookup: the cached file or None, never a download (even online: the fixture's download
    function fails the test); an explicit path must still exist."""
    from agpose.weights import find_weights

    monkeypatch.delenv("AGPOSE_OFFLINE", raising=False)
    assert find_weights("imagenet", if_missing="random") is None
    cached = no_network / "resnet18-5c106cde.pth"
    cached.parent.mkdir(parents=True)
    cached.write_bytes(b"x")
    assert find_weights("imagenet", if_missing="random") == cached
    with pytest.raises(InputError, match="not found"):
        find_weights(str(tmp_path / "mine.pth"), if_missing="random")
