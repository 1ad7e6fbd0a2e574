"""Record one training step of the released AG-Pose code, for ``tests/test_official_training.py``.

Run it from the repository root, on CPU (about a minute), with the checkouts that ``make_official_outputs.py``
beside ``../official_outputs`` needs (its stand-ins for the PointNet++ CUDA ops, its import of the released
``model/Net.py`` and its deterministic weights are used as they are)::

    python tests/data/official_training/make_official_training.py /tmp/AG-Pose --dinov2 /tmp/dinov2

For each image backbone (``resnet``, ``dino``) it builds the released ``Net`` from ``config/REAL/camera_real.yaml``,
loads the deterministic weights of ``tests/official_weights.py`` (the BatchNorm statistics of the forward
record), builds it under ``torch.set_default_dtype(torch.float64)`` (its modules make constants with the
default dtype: the NOCS head's bin centres) and runs it under the usual float32 default, turns every dropout off (``Dropout.p = 0``, ``MultiheadAttention.dropout = 0``: the draws are not
comparable across implementations), converts it to float64 and runs the released training step of
``utils/solver.py::step_camera_real`` in training mode on one fixed mixed batch: 3 CAMERA and 1 REAL object
(the released 30 + 10 at a quarter of the count) in one forward, ``model/Net.py::Loss`` (the config's ``loss``
node) on each domain's slice, ``(loss_syn * b1 + loss_real * b2) / (b1 + b2)`` backward. The online point
augmentation (``utils/data_utils.py::generate_augmentation``) is replaced by fixed draws from its
distributions (stored, so that our network receives them too), and the float32 square root of the 3-NN
distances is rounded as on CUDA (:class:`_CorrectlyRoundedSqrt`). It writes ``official_training.npz`` here:

* the batch: ``pts`` (4,1024,3), ``rgb_uint8`` (4,224,224,3), ``choose``, ``category_label`` (4,),
  ``rotation_label`` (4,3,3), ``translation_label`` (4,3), ``size_label`` (4,3), ``pc_mask`` (4,1024) bool,
  ``domain`` (4,) (0 CAMERA, 1 REAL) and the augmentation ``delta_r`` (4,3,3), ``delta_t`` (4,1,3),
  ``delta_s`` (4,1), all float64 where the step computes in float64;
* per backbone ``<backbone>.loss_syn`` / ``.loss_real`` (7,): the released ``Loss`` entries in the order of
  :data:`LOSS_KEYS` (weighted, as it returns them), ``.loss_all`` (): the mixed-batch total;
* per backbone ``.grad_names`` (the released parameter names with a gradient, JSON), ``.grad_norm`` (P,) and
  ``.grad_sample`` (P, up to 32): each gradient's norm and its elements at :func:`sample_index`;
  ``.frozen`` (JSON): the names without a gradient (DINOv2's ViT);
* ``lr``: the released optimiser's learning rate at the steps :data:`LR_STEPS`, and ``optimizer`` (JSON): its
  class and hyper-parameters. ``gorilla.solver.build_optimizer`` / ``build_lr_scheduler`` (gorilla-core 0.2.7.8)
  build ``torch.optim.<name>(params=[p for p in model.parameters() if p.requires_grad], **rest)`` and
  ``torch.optim.lr_scheduler.<name>(optimizer, **rest)`` from the config's ``optimizer`` and ``lr_scheduler``
  nodes; the solver steps the scheduler once per iteration. That construction is made here with torch's classes
  (gorilla itself is not needed).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

HERE = Path(__file__).resolve().parent
OUT = HERE / "official_training.npz"
B_SYN, B_REAL = 3, 1
CATEGORIES = (0, 2, 4, 5)  # bottle, camera, laptop (CAMERA), mug (REAL)
SEED = 20261218
SAMPLES = 32
LOSS_KEYS = ("loss_all", "loss_pose", "loss_nocs", "loss_cd", "loss_diversity", "loss_recon", "loss_delta")
LR_STEPS = (0, 1, 2, 3, 10, 100, 19999, 20000, 20001, 39999, 40000, 40001, 60000)


def _load(name: str, path: Path) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


O = _load("make_official_outputs", HERE.parent / "official_outputs" / "make_official_outputs.py")
W = O.W


def sample_index(numel: int) -> np.ndarray:
    """The flat indices of a tensor's gradient that are stored: up to :data:`SAMPLES`, evenly spread."""
    return np.unique(np.linspace(0, numel - 1, min(SAMPLES, numel)).round().astype(np.int64))


def _rotation(g: torch.Generator) -> torch.Tensor:
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))
    return q * torch.sign(torch.det(q))


def augmentation(g: torch.Generator, b: int) -> dict[str, torch.Tensor]:
    """Draws from ``generate_augmentation``'s distributions, made with its formulas (float64)."""
    t = torch.empty(b, 1, 3, dtype=torch.float64).uniform_(-0.02, 0.02, generator=g)
    angle = torch.empty(b, 3, dtype=torch.float64).uniform_(-20, 20, generator=g) / 180 * torch.pi
    eye = torch.eye(3, dtype=torch.float64).repeat(b, 1, 1)
    rx, ry, rz = eye.clone(), eye.clone(), eye.clone()
    c, s = torch.cos(angle), torch.sin(angle)
    rx[:, 1, 1], rx[:, 1, 2], rx[:, 2, 1], rx[:, 2, 2] = c[:, 0], -s[:, 0], s[:, 0], c[:, 0]
    ry[:, 0, 0], ry[:, 0, 2], ry[:, 2, 0], ry[:, 2, 2] = c[:, 1], s[:, 1], -s[:, 1], c[:, 1]
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1] = c[:, 2], -s[:, 2], s[:, 2], c[:, 2]
    scale = torch.empty(b, 1, dtype=torch.float64).uniform_(0.8, 1.2, generator=g)
    return {"delta_r": rx @ ry @ rz, "delta_t": t, "delta_s": scale}


def make_batch(config: dict[str, Any]) -> dict[str, np.ndarray]:
    """Objects as in the forward record (points in a rotated ellipsoid 0.5-0.9 m away), with labels: the GT
    rotation a random one, the translation the points' centre moved by up to 1 cm, the size the ellipsoid's
    extents jittered by 10%, about 70% of the points on the object (``pc_mask``)."""
    n, s, b = int(config["train_dataset"]["sample_num"]), int(config["train_dataset"]["image_size"]), B_SYN + B_REAL
    g = torch.Generator().manual_seed(SEED)
    pts, rot, trans, size = [], [], [], []
    for _ in range(b):
        u = torch.randn(n, 3, generator=g, dtype=torch.float64)
        u = u / u.norm(dim=1, keepdim=True) * torch.rand(n, 1, generator=g, dtype=torch.float64) ** (1 / 3)
        axes = 0.04 + 0.06 * torch.rand(3, generator=g, dtype=torch.float64)
        R = _rotation(g)
        t = torch.tensor([-0.1, -0.1, 0.5], dtype=torch.float64) + 0.2 * torch.rand(3, generator=g, dtype=torch.float64)
        pts.append((u * axes) @ R.T + t)
        rot.append(R)
        trans.append(t + 0.01 * (2 * torch.rand(3, generator=g, dtype=torch.float64) - 1))
        size.append(2 * axes * (0.9 + 0.2 * torch.rand(3, generator=g, dtype=torch.float64)))
    choose = torch.stack([torch.randperm(s * s, generator=g)[:n] for _ in range(b)])
    rgb = torch.randint(0, 256, (b, s, s, 3), generator=g, dtype=torch.uint8)
    mask = torch.rand(b, n, generator=g) < 0.7
    aug = augmentation(g, b)
    return {
        "pts": torch.stack(pts).float().numpy(),
        "rgb_uint8": rgb.numpy(),
        "choose": choose.to(torch.int32).numpy(),
        "category_label": np.asarray(CATEGORIES, dtype=np.int64),
        "rotation_label": torch.stack(rot).float().numpy(),
        "translation_label": torch.stack(trans).float().numpy(),
        "size_label": torch.stack(size).float().numpy(),
        "pc_mask": mask.numpy(),
        "domain": np.asarray([0] * B_SYN + [1] * B_REAL, dtype=np.int64),
        **{k: v.numpy() for k, v in aug.items()},
    }


class _CorrectlyRoundedSqrt:
    """``torch`` as ``pointnet2_utils`` sees it, with CUDA's square root: ``ThreeNN`` takes ``torch.sqrt`` of the
    float32 squared distances, which CUDA rounds correctly and CPU torch does not (about 0.6% of the values one
    ulp off); the double root rounded to float32 is correctly rounded, as ``agpose.ops.points.three_nn`` has it."""

    def __getattr__(self, name: str) -> Any:
        return getattr(torch, name)

    @staticmethod
    def sqrt(x: torch.Tensor) -> torch.Tensor:
        return torch.sqrt(x.double()).to(x.dtype) if x.dtype == torch.float32 else torch.sqrt(x)


def cuda_sqrt(pointnet2_utils: types.ModuleType) -> None:
    pointnet2_utils.torch = _CorrectlyRoundedSqrt()  # type: ignore[attr-defined]


def dropout_off(net: torch.nn.Module) -> None:
    for m in net.modules():
        if isinstance(m, torch.nn.modules.dropout._DropoutNd):
            m.p = 0.0
        elif isinstance(m, torch.nn.MultiheadAttention):
            m.dropout = 0.0


def released_step(net_module: types.ModuleType, net: torch.nn.Module, batch: dict[str, np.ndarray], loss_cfg: Any):
    """``step_camera_real`` in float64 with the stored augmentation; returns the loss dicts and the total."""
    f64 = {k: torch.from_numpy(batch[k]).double() for k in ("pts", "rotation_label", "translation_label", "size_label")}
    aug = tuple(torch.from_numpy(batch[k]) for k in ("delta_r", "delta_t", "delta_s"))
    net_module.generate_augmentation = lambda b: aug  # Net.py's own name for it
    inputs = {
        "rgb": W.normalise_rgb(batch["rgb_uint8"]).double(),
        "pts": f64["pts"],
        "choose": torch.from_numpy(batch["choose"]).long(),
        "category_label": torch.from_numpy(batch["category_label"]).reshape(-1, 1),
    }
    labels = {**f64, "pc_mask": torch.from_numpy(batch["pc_mask"])}
    end_points = net(inputs)
    loss = net_module.Loss(loss_cfg)
    parts = []
    for sl in (slice(0, B_SYN), slice(B_SYN, B_SYN + B_REAL)):
        data = {k: v[sl] for k, v in {**inputs, **labels}.items()}
        data.update({k: v[sl] for k, v in end_points.items()})
        parts.append(loss(data))
    total = (parts[0]["loss_all"] * B_SYN + parts[1]["loss_all"] * B_REAL) / (B_SYN + B_REAL)
    return parts, total


def released_lr(config: dict[str, Any], net: torch.nn.Module) -> tuple[np.ndarray, dict[str, Any]]:
    opt_cfg, sch_cfg = dict(config["optimizer"]), dict(config["lr_scheduler"])
    opt_cls = getattr(torch.optim, opt_cfg.pop("name"))
    optimizer = opt_cls(params=[p for p in net.parameters() if p.requires_grad], **opt_cfg)
    sch_cls = getattr(torch.optim.lr_scheduler, sch_cfg.pop("name"))
    scheduler = sch_cls(optimizer, **sch_cfg)
    lrs = []
    for step in range(max(LR_STEPS) + 1):
        if step in LR_STEPS:
            lrs.append(optimizer.param_groups[0]["lr"])
        scheduler.step()
    group = {k: v for k, v in optimizer.param_groups[0].items() if k not in ("params", "lr", "initial_lr")}
    return np.asarray(lrs), {
        "class": opt_cls.__name__,
        **{k: v for k, v in group.items() if isinstance(v, (int, float, bool, tuple, list, str))},
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("official", type=Path, help="checkout of github.com/Leeiieeo/AG-Pose")
    parser.add_argument("--dinov2", type=Path, required=True, help="checkout of github.com/facebookresearch/dinov2")
    parser.add_argument("--provenance", default="", help="the checkouts' commits, when they are no git work trees")
    args = parser.parse_args(argv)
    official = args.official.resolve()
    torch.manual_seed(0)  # the constructors' random init is overwritten
    net_module = O.import_released(official, args.dinov2.resolve())
    cuda_sqrt(sys.modules["pointnet2_utils"])
    config = yaml.safe_load((official / "config" / "REAL" / "camera_real.yaml").read_text())
    batch = make_batch(config)
    record: dict[str, Any] = dict(batch)
    with np.load(W.OUTPUTS) as forward:
        bn_stats = {b: forward[f"{b}.bn_stats"] for b in ("resnet", "dino")}
    for backbone in ("resnet", "dino"):
        state = W.with_bn_stats(W.deterministic_state(W.official_keys(backbone)), bn_stats[backbone])  # float32
        # the released modules make float32 constants with torch's default dtype (NOCS bins, diversity eye, ...)
        torch.set_default_dtype(torch.float64)
        try:
            net = O.build_released(net_module, official, backbone)
        finally:
            torch.set_default_dtype(torch.float32)
        net.load_state_dict(state, strict=True)
        dropout_off(net)
        net.double().train()
        parts, total = released_step(net_module, net, batch, O._cfg(config["loss"]))
        total.backward()
        for name, part in zip(("syn", "real"), parts):
            record[f"{backbone}.loss_{name}"] = np.asarray([float(part[k]) for k in LOSS_KEYS])
        record[f"{backbone}.loss_all"] = np.asarray(float(total))
        named = [(n, p) for n, p in net.named_parameters() if p.grad is not None]
        record[f"{backbone}.grad_names"] = np.asarray(json.dumps([n for n, _ in named]))
        record[f"{backbone}.frozen"] = np.asarray(json.dumps([n for n, p in net.named_parameters() if p.grad is None]))
        record[f"{backbone}.grad_norm"] = np.asarray([float(p.grad.norm()) for _, p in named])
        samples = np.full((len(named), SAMPLES), np.nan)
        for i, (_, p) in enumerate(named):
            idx = sample_index(p.numel())
            samples[i, : len(idx)] = p.grad.reshape(-1)[idx].numpy()
        record[f"{backbone}.grad_sample"] = samples
        print(
            f"{backbone}: loss {float(total):.6f}, {len(named)} gradients, {len(json.loads(str(record[f'{backbone}.frozen'])))} frozen"
        )
        if backbone == "resnet":
            record["lr"], opt = released_lr(config, net)
            record["optimizer"] = np.asarray(json.dumps(opt))
    record["provenance"] = np.asarray(
        f"{args.provenance or 'AG-Pose ' + O._commit(official)}, torch {torch.__version__}, "
        "made by tests/data/official_training/make_official_training.py"
    )
    np.savez_compressed(OUT, **record)
    print(f"wrote {OUT} ({OUT.stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
