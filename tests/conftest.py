"""Shared pytest fixtures."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory: pytest.TempPathFactory):
    """A small synthetic CAMERA25/REAL275-style tree, generated once per test session.

    ``agpose.data.synthetic.generate(root, n_train=8, n_test=4, seed=0)`` with 2 training / 2 held-out
    models per category and domain: 8 frames in each of camera/train, real/train and 4 in each of
    camera/val, real/test (with their segmentation_results pkls). The root folder is named ``data``
    (AG-Pose finds CAMERA composed depths by replacing ``/data/camera/``). Treat it as read-only.
    """
    from agpose.data.synthetic import generate

    root = tmp_path_factory.mktemp("synthetic") / "data"
    return generate(root, n_train=8, n_test=4, seed=0, n_models_train=2, n_models_test=2, progress=False)
