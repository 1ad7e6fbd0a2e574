"""Our training step against the released one (``tests/data/official_training/``), for both image backbones.

``make_official_training.py`` there ran the released ``Net`` in training mode and its ``Loss`` on a fixed mixed
batch (3 CAMERA + 1 REAL objects in one forward, each domain's loss weighted by its count), in float64, from the
deterministic weights of ``tests/official_weights.py``, with fixed augmentation draws and dropout off, and
stored the loss terms, every gradient's norm and a sample of its elements, and the optimiser's learning rates.
Here ``experiment=official_resnet`` / ``official_dino`` builds our module, the same weights are loaded (renamed by
``official_to_ours``), the same draws injected, and one step is compared:

- the loss terms to 1e-6 relative: float64 on both sides, the same operations in another order (measured 7e-8);
- every gradient's norm and sampled elements to 1e-3 relative of the tensor's norm: the two PointNet++
  implementations pick the same points, but the IAKD queries' gradients pass through a softmax over 1,024 points
  and the float64 rounding there reaches 3e-4 (most tensors agree to 1e-6); a tensor whose gradient is zero up to
  rounding (a bias in front of a train-mode BatchNorm) is compared against 1e-9 of the largest gradient norm;
- the optimiser (class and hyper-parameters), its learning rates over the first steps and across the cycle,
  and the trainer settings that touch the update (clipping, accumulation, precision).
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
import numpy as np
import pytest
import torch

import official_weights as W
from agpose.config import compose
from agpose.lit_module import AGPoseModule
from agpose.models import agpose as agpose_net
from agpose.models.augmentation import PointAugmentation
from agpose.models.official import official_to_ours
from script_modules import load_script

pytestmark = pytest.mark.slow  # float64 on both sides: not rerun under the second floating-point setting

HERE = Path(__file__).parent / "data" / "official_training"
RECORD = HERE / "official_training.npz"
# its sample_index and dropout_off, the same on both sides
make = load_script(HERE / "make_official_training.py", "make_official_training")
EXPERIMENTS = {"resnet": "official_resnet", "dino": "official_dino"}
#: the released ``Loss`` entries (weighted) and our unweighted terms
LOSS_KEYS = ("loss_all", "loss_pose", "loss_nocs", "loss_cd", "loss_diversity", "loss_recon", "loss_delta")
OURS = {"loss_pose": "pose", "loss_nocs": "nocs", "loss_cd": "cd", "loss_diversity": "div"}
OURS |= {"loss_recon": "recon", "loss_delta": "delta"}
LOSS_RTOL, GRAD_RTOL, ZERO_GRAD = 1e-6, 1e-3, 1e-9


@pytest.fixture(scope="module")
def record() -> dict[str, np.ndarray]:
    with np.load(RECORD) as data:
        return {k: data[k] for k in data.files}


def build_module(experiment: str, overrides=()) -> AGPoseModule:
    """The LightningModule of ``experiment=<experiment>`` (its network, loss, optimiser and schedule)."""
    cfg = compose("train", [f"experiment={experiment}", "model.results_dir=null", "model.viz_dir=null", *overrides])
    return hydra.utils.instantiate(cfg.model)


def our_step(backbone: str, record: dict[str, np.ndarray], monkeypatch: pytest.MonkeyPatch, overrides=()):
    """Our module of ``experiment=...`` with the released weights, one float64 forward + loss + backward on the
    recorded batch; returns the module and the loss dict."""
    with np.load(W.OUTPUTS) as forward:
        state = W.with_bn_stats(W.deterministic_state(W.official_keys(backbone)), forward[f"{backbone}.bn_stats"])
    # built in float64, as the released network was: constants made at construction (the NOCS head's bin
    # centres) are then float64 on both sides, not float32 values cast up
    torch.set_default_dtype(torch.float64)
    try:
        module = build_module(EXPERIMENTS[backbone], overrides)
    finally:
        torch.set_default_dtype(torch.float32)
    ours = {official_to_ours(k): v for k, v in state.items()}
    module.net.load_state_dict({k: v for k, v in ours.items() if k is not None}, strict=True)
    make.dropout_off(module.net)
    module.net.double().train()
    aug = PointAugmentation(
        rotation=torch.from_numpy(record["delta_r"]),
        translation=torch.from_numpy(record["delta_t"][:, 0]),
        scale=torch.from_numpy(record["delta_s"][:, 0]),
    )
    monkeypatch.setattr(agpose_net, "sample_point_augmentation", lambda *a, **k: aug)
    batch = {
        "pts": torch.from_numpy(record["pts"]).double(),
        "rgb": W.normalise_rgb(record["rgb_uint8"]).double(),
        "choose": torch.from_numpy(record["choose"]).long(),
        "category": torch.from_numpy(record["category_label"]),
        "rotation": torch.from_numpy(record["rotation_label"]).double(),
        "translation": torch.from_numpy(record["translation_label"]).double(),
        "size": torch.from_numpy(record["size_label"]).double(),
        "pc_mask": torch.from_numpy(record["pc_mask"]),
        "domain": torch.from_numpy(record["domain"]),
    }
    losses = module.loss(module.net(batch), batch)
    losses["loss"].backward()
    return module, losses


def released_terms(record: dict[str, np.ndarray], backbone: str) -> dict[str, float]:
    """The mixed-batch value of every released entry: ``(b1 * syn + b2 * real) / (b1 + b2)`` as the solver logs it."""
    b = np.bincount(record["domain"], minlength=2)
    mixed = (b[0] * record[f"{backbone}.loss_syn"] + b[1] * record[f"{backbone}.loss_real"]) / b.sum()
    return dict(zip(LOSS_KEYS, mixed.tolist()))


def compare_gradients(module, record: dict[str, np.ndarray], backbone: str) -> list[str]:
    """Every released gradient against ours (see the module docstring); returns the mismatches."""
    names = json.loads(str(record[f"{backbone}.grad_names"]))
    params = dict(module.net.named_parameters())
    norms, samples = record[f"{backbone}.grad_norm"], record[f"{backbone}.grad_sample"]
    floor = ZERO_GRAD * float(norms.max())
    bad = []
    for i, name in enumerate(names):
        if official_to_ours(name) is None:  # a key we drop (the ImageNet ResNet's fc): unused, so zero
            if norms[i] > floor:
                bad.append(f"{name}: dropped by ours, but its released gradient is {norms[i]:.3g}")
            continue
        p = params[official_to_ours(name)]
        assert p.grad is not None, f"{name}: no gradient in ours"
        g = p.grad.reshape(-1)
        scale = max(float(norms[i]), floor)
        idx = make.sample_index(g.numel())
        err = max(abs(float(g.norm()) - norms[i]), float(np.abs(g[idx].numpy() - samples[i, : len(idx)]).max()))
        if not err <= GRAD_RTOL * scale:
            bad.append(f"{name}: |diff| {err:.3g} against norm {norms[i]:.3g}")
    for name in json.loads(str(record[f"{backbone}.frozen"])):
        ours = official_to_ours(name)
        if ours is not None and params[ours].requires_grad:
            bad.append(f"{name}: frozen in the released network, trained in ours")
    trained = {official_to_ours(n) for n in names} - {None}
    extra = [n for n, p in params.items() if p.requires_grad and n not in trained]
    return bad + [f"{n}: trained in ours, not in the released network" for n in extra]


@pytest.mark.parametrize("backbone", ["resnet", "dino"])
def test_training_step_equals_released(backbone: str, record, monkeypatch) -> None:
    module, losses = our_step(backbone, record, monkeypatch)
    released = released_terms(record, backbone)
    weights = module.loss.weights
    assert set(weights) == set(OURS.values())
    got = {"loss_all": float(losses["loss"])} | {k: weights[v] * float(losses[f"loss_{v}"]) for k, v in OURS.items()}
    for key, value in released.items():
        assert got[key] == pytest.approx(value, rel=LOSS_RTOL, abs=1e-12), (key, got[key], value)
    bad = compare_gradients(module, record, backbone)
    assert not bad, f"{len(bad)} gradients differ: {bad[:8]}"


def test_optimiser_and_schedule_equal_released(record) -> None:
    """``experiment=official_resnet``'s optimiser, learning rates and update settings against the released solver."""
    cfg = compose("train", ["experiment=official_resnet"])
    released = json.loads(str(record["optimizer"]))
    module = build_module("official_resnet")
    conf = module.configure_optimizers()
    optimizer = conf["optimizer"] if isinstance(conf, dict) else conf
    scheduler = conf["lr_scheduler"]["scheduler"] if isinstance(conf, dict) else None
    assert type(optimizer).__name__ == released.pop("class")
    group = optimizer.param_groups[0]
    for key, value in released.items():
        assert group[key] == (tuple(value) if isinstance(value, list) else value), key
    assert scheduler is not None
    if isinstance(conf, dict):
        assert conf["lr_scheduler"].get("interval") == "step"  # the solver steps it every iteration
    steps = (0, 1, 2, 3, 10, 100, 19999, 20000, 20001, 39999, 40000, 40001, 60000)
    lrs = []
    for step in range(max(steps) + 1):
        if step in steps:
            lrs.append(optimizer.param_groups[0]["lr"])
        scheduler.step()
    np.testing.assert_allclose(lrs, record["lr"], rtol=1e-12)
    trainer = cfg.trainer
    assert trainer.get("gradient_clip_val") in (None, 0)  # the solver does not clip
    assert trainer.get("accumulate_grad_batches", 1) == 1
    assert str(trainer.get("precision", "32-true")) in ("32", "32-true")
