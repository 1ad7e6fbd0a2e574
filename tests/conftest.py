"""Shared pytest fixtures."""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

if os.environ.get("PYTEST_XDIST_WORKER"):  # one of several test processes (pytest-xdist, pyproject's addopts)
    # Share the cores: each worker (and what it starts: training subprocesses inherit the variable) gets its part.
    # Two processes that each spin up an OpenMP pool for every core stall each other (benchmarks/train_step.py).
    _workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    os.environ["OMP_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // _workers))
    import torch

    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))

if os.environ.get("AGPOSE_CV2_UNOPTIMIZED") == "1":  # part of the second floating-point setting
    import cv2

    cv2.setUseOptimized(False)


def pytest_report_header() -> str:
    """The floating-point setting the run computes under (``tests/test_float_environments.py`` reads it)."""
    import cv2
    import torch

    blas = os.environ.get("OPENBLAS_CORETYPE", "auto")
    return f"floating point: torch {torch.backends.cpu.get_cpu_capability()}, cv2 optimised {cv2.useOptimized()}, OpenBLAS {blas}"


@pytest.fixture(scope="session", autouse=True)
def pretrained_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """torch.hub's checkpoint cache for the whole session, as on a machine that has fetched both pretrained
    files once: ``resnet18-5c106cde.pth`` (torchvision format) and ``dinov2_vits14_pretrain.pth`` (the DINOv2
    release's keys), with random values made here. ``AGPOSE_OFFLINE=1``: no test touches the network.
    Subprocesses inherit both variables; tests of a missing file point ``TORCH_HOME`` elsewhere."""
    import torch

    from agpose.models.dinov2 import DinoV2ViT
    from agpose.models.psp_resnet import ResNet18Trunk

    home = tmp_path_factory.mktemp("torch_home")
    cache = home / "hub" / "checkpoints"
    cache.mkdir(parents=True)
    with torch.random.fork_rng():
        torch.manual_seed(20240101)
        resnet = {**ResNet18Trunk().state_dict(), "fc.weight": torch.randn(1000, 512), "fc.bias": torch.zeros(1000)}
        torch.save(resnet, cache / "resnet18-5c106cde.pth")
        torch.save(DinoV2ViT().state_dict(), cache / "dinov2_vits14_pretrain.pth")
    saved = {k: os.environ.get(k) for k in ("TORCH_HOME", "AGPOSE_OFFLINE")}
    os.environ["TORCH_HOME"], os.environ["AGPOSE_OFFLINE"] = str(home), "1"
    yield cache
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


@pytest.fixture
def ddp_lock(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Hold the test session's DDP lock for the test: one multi-process run at a time across the xdist workers.
    Two CPU DDP launches that start together can draw the same free port (Lightning binds port 0 and closes it,
    and the next bind may get it again); their ranks then join the wrong group and both runs hang."""
    with _locked(_workers_folder(tmp_path_factory) / "ddp.lock"):
        yield


def _workers_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The folder every xdist worker of this session shares (the basetemp's parent), or the basetemp alone."""
    root = tmp_path_factory.getbasetemp()
    return root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    import fcntl

    with open(path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _made_once(tmp_path_factory: pytest.TempPathFactory, name: str, make: Callable[[Path], Path]) -> Path:
    """``make(folder)`` run once per test session, by the first xdist worker that asks, under a lock; the others
    wait for it and get the same path (a read-only tree the tests share). ``done`` marks a finished one."""
    folder = _workers_folder(tmp_path_factory) / f"shared_{name}"
    with _locked(_workers_folder(tmp_path_factory) / f"{name}.lock"):
        done = folder / "done"
        if not done.exists():
            shutil.rmtree(folder, ignore_errors=True)  # a worker that died half-way
            folder.mkdir()
            done.write_text(str(make(folder)))
        return Path(done.read_text())


@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory: pytest.TempPathFactory):
    """A small synthetic CAMERA25/REAL275-style tree, generated once per test session.

    ``agpose.data.synthetic.generate(root, n_train=8, n_test=4, seed=0)`` with 2 training / 2 held-out
    models per category and domain: 8 frames in each of camera/train, real/train and 4 in each of
    camera/val, real/test (with their segmentation_results pkls). The root folder is named ``data``
    (AG-Pose finds CAMERA composed depths by replacing ``/data/camera/``). Treat it as read-only.
    """
    from agpose.data.synthetic import generate

    def make(folder: Path) -> Path:
        return generate(folder / "data", n_train=8, n_test=4, seed=0, n_models_train=2, n_models_test=2, progress=False)

    return _made_once(tmp_path_factory, "synthetic", make)


@pytest.fixture(scope="session")
def bop_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The REAL-like scenes of ``synthetic_root`` (same arguments) in the BOP layout, once per session; read-only."""
    from agpose.data.synthetic import generate

    def make(folder: Path) -> Path:
        return generate(
            folder / "bop", n_train=8, n_test=4, seed=0, n_models_train=2, n_models_test=2, layout="bop", progress=False
        )

    return _made_once(tmp_path_factory, "bop", make)


#: The raw NOCS tree of ``raw_nocs_root``: every edge case of ``--layout nocs-raw`` and a few plain frames.
RAW_NOCS_COUNTS = dict(n_train=16, n_test=4, seed=0, n_models_train=2, n_models_test=1)


@pytest.fixture(scope="session")
def raw_nocs_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A synthetic raw NOCS tree (``layout="nocs-raw"``, :data:`RAW_NOCS_COUNTS`), once per session; read-only."""
    from agpose.data.synthetic import generate

    def make(folder: Path) -> Path:
        return generate(folder / "data", layout="nocs-raw", progress=False, **RAW_NOCS_COUNTS)

    return _made_once(tmp_path_factory, "synthetic_raw", make)


@pytest.fixture(scope="session")
def housecat6d_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small synthetic HouseCat6D tree (2 training, 1 validation, 2 test scenes of 2 frames), once per session."""
    from agpose.data.synthetic import generate

    counts = dict(n_train=2, n_test=2, n_train_scenes=2, n_val_scenes=1, n_test_scenes=2)

    def make(folder: Path) -> Path:
        return generate(folder / "housecat6d", seed=0, layout="housecat6d", progress=False, **counts)

    return _made_once(tmp_path_factory, "housecat6d", make)


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory: pytest.TempPathFactory):
    """A checkpoint in the form agpose.train writes (network config and crop size stored): the paper network
    with kpt=16, untrained (seed 0), crop 32."""
    import torch
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from agpose.train import CONFIG_DIR

    GlobalHydra.instance().clear()
    with initialize_config_dir(version_base="1.3", config_dir=CONFIG_DIR):
        cfg = compose(config_name="train", overrides=["kpt=16"])
    config = OmegaConf.to_container(cfg.model.net, resolve=True)
    torch.manual_seed(0)
    net = instantiate(config)
    path = tmp_path_factory.mktemp("ckpt") / "last.ckpt"
    torch.save(
        {
            "state_dict": {f"net.{k}": v for k, v in net.state_dict().items()},
            "agpose_model_config": config,
            "agpose_data_shape": {"image_size": 32, "num_points": int(cfg.data.num_points)},
        },
        path,
    )
    return path


#: the session fixture that holds a tree of each layout's synthetic stand-in (``Layout.synthetic``)
LAYOUT_TREES = {"nocs": "synthetic_root", "housecat6d": "housecat6d_root", "bop": "bop_root"}


def layout_tree(layout_name: str, request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    """A data root of the layout ``layout_name`` (a ``layout:`` of conf/data/): the suite's tree of its synthetic
    stand-in, or a small one generated in ``tmp_path`` for a layout the suite has no tree of."""
    from agpose.data import synthetic
    from agpose.data.layout import layout_of

    layout = layout_of(layout_name)
    if layout.synthetic in LAYOUT_TREES:
        return Path(request.getfixturevalue(LAYOUT_TREES[layout.synthetic]))
    assert layout.synthetic is not None, f"{type(layout).__name__}: no synthetic stand-in to read"
    return synthetic.generate(tmp_path / "tree", n_train=4, n_test=2, seed=3, layout=layout.synthetic, progress=False)
