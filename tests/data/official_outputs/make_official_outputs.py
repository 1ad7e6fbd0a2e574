"""Record what the released AG-Pose network computes on fixed inputs, for ``tests/test_official_outputs.py``.

Run it from the repository root, on CPU (under a minute), with checkouts of the released code and of DINOv2::

    git clone https://github.com/Leeiieeo/AG-Pose /tmp/AG-Pose
    git clone https://github.com/facebookresearch/dinov2 /tmp/dinov2
    python tests/data/official_outputs/make_official_outputs.py /tmp/AG-Pose --dinov2 /tmp/dinov2

(From a bare mirror that lacks the blob of ``model/resnet18-5c106cde.pth``, which is not needed:
``git clone --no-checkout MIRROR DIR && git -C DIR sparse-checkout set --no-cone '/*' '!*.pth' '!*.egg' &&
git -C DIR checkout``.) The stored file was made from AG-Pose 09daeee and dinov2 b8931f7 (its ``provenance``
entry), with torch 2.13.0. Only torch, numpy, PyYAML and what the released ``model/`` and ``utils/`` import
(cv2, scipy, tqdm) are needed; agpose is not imported.

For each image backbone of the released config (``pose_net.rgb_backbone``: ``resnet``, ``dino``) it builds
``model/Net.py``'s ``Net`` from ``config/REAL/camera_real.yaml`` on CPU, loads the deterministic weights of
``tests/official_weights.py`` with ``strict=True``, sets the backbones' BatchNorm running statistics to those
of their inputs on the batch below (:func:`calibrate_batchnorm`), runs it in eval mode under
``torch.no_grad()`` on one fixed batch (2 objects, the config's 1024 points and 224 px crop, distinct valid ``choose`` indices, categories
1 and 4), and writes ``official_outputs.npz`` next to this file:

* inputs: ``pts`` (2,1024,3) float32, ``rgb_uint8`` (2,224,224,3) (normalised by
  ``official_weights.normalise_rgb`` as the released loader does), ``choose`` (2,1024), ``category_label`` (2,);
* per backbone ``<backbone>.<name>``: every entry of the eval-mode ``end_points`` (``pred_rotation``,
  ``pred_translation``, ``pred_size``, ``pred_kpt_3d``, ``kpt_nocs``), and, caught by forward hooks,
  ``heat_map`` (IAKD's (B,96,N) heatmap; its first 8 keypoints, to keep the file small), ``recon_model`` (the
  Reconstructor's points in the camera frame, ``recon_model^T + c``, as the training branch writes it without
  augmentation) and ``recon_delta``;
* ``<backbone>.bn_stats``: the BatchNorm statistics, calibrated ones included
  (:func:`official_weights.pack_bn_stats`), and ``<backbone>.state_summary``: :func:`official_weights.state_summary` of the weights used (with them).

It also checks that the released ResNet ``Net`` has exactly the keys and shapes of
``tests/data/official_state_keys.json`` and writes ``tests/data/official_state_keys_dino.json`` (the DINOv2
``Net``'s keys, the ViT under ``rgb_extractor.``).

The released code is run as it is on disk (no file is copied or edited). What it needs from a GPU is replaced
before it is imported:

* ``pointnet2._ext`` (the compiled PointNet++ CUDA ops) by :data:`EXT`, pure-PyTorch functions that follow
  ``model/pointnet2/_ext_src/src/*_gpu.cu`` step by step (see each function), their ``*_grad`` kernels too
  (used by ``tests/data/official_training/make_official_training.py``);
* ``torch.Tensor.cuda`` by the identity (``Net.forward``, ``NOCS_Predictor``, ``utils/rotation_utils.py``);
* ``torch.hub.load('facebookresearch/dinov2', 'dinov2_vits14')`` by the local ``--dinov2`` checkout's hubconf
  with ``pretrained=False``, and ``torch.utils.model_zoo.load_url`` (the ImageNet ResNet-18 that
  ``model/resnet.py`` reads) by a fresh ResNet-18's state dict: every weight comes from the deterministic
  state dict.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import subprocess
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.utils.model_zoo
import yaml

HERE = Path(__file__).resolve().parent
TESTS = HERE.parents[1]
BATCH = 2
CATEGORIES = (1, 4)  # 0-based, as the released loader's category_label
SEED = 20240607
HEATMAP_KPTS = 8


def _load_weights_module() -> types.ModuleType:
    spec = importlib.util.spec_from_file_location("official_weights", TESTS / "official_weights.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


W = _load_weights_module()


# ------------------------------------------------------------------ pointnet2._ext in pure PyTorch
# Shapes as in the kernels: xyz (B, N, 3) float32, features (B, C, N), indices int32.
_TOTAL_THREADS = 512  # cuda_utils.h


def _opt_n_threads(work_size: int) -> int:
    """``opt_n_threads``: the largest power of two <= work_size (from a double log ratio), at most 512."""
    pow_2 = int(math.log(float(work_size)) / math.log(2.0))
    return max(min(1 << pow_2, _TOTAL_THREADS), 1)


def furthest_point_sampling(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    """``furthest_point_sampling_kernel`` (sampling_gpu.cu), simulating its threads.

    One block of ``T = opt_n_threads(N)`` threads per batch item; ``temp`` starts at 1e10 (sampling.cpp) and
    the first pick is index 0. Each step, thread ``t`` scans ``k = t, t + T, ...``: points with
    ``mag = x*x + y*y + z*z <= 1e-3`` are skipped, the others get ``temp[k] = min(d, temp[k])`` with
    ``d = dx*dx + dy*dy + dz*dz`` to the last pick, and the thread keeps the first ``k`` of largest ``temp``
    (``best`` starts at -1, ``besti`` at 0, strict ``>``). The shared-memory tree then halves the slots,
    ``dists[i] = max(v1, v2); dists_i[i] = v2 > v1 ? i2 : i1`` for ``i < h``, ``h = T/2 ... 1``, and slot 0
    is the next pick.
    """
    b, n, _ = xyz.shape
    threads = _opt_n_threads(n)
    rows = -(-n // threads)
    x, y, z = (c.contiguous() for c in xyz.float().unbind(-1))  # (B, N) each
    mag = x * x + y * y + z * z
    valid = ~(mag.double() <= 1e-3)
    temp = torch.full((b, n), 1e10, dtype=torch.float32)
    ar = torch.arange(b)
    old = torch.zeros(b, dtype=torch.int64)
    out = torch.zeros(b, npoint, dtype=torch.int32)
    for j in range(1, npoint):
        x1, y1, z1 = x[ar, old, None], y[ar, old, None], z[ar, old, None]
        d = (x - x1) * (x - x1) + (y - y1) * (y - y1) + (z - z1) * (z - z1)
        temp = torch.where(valid, torch.minimum(d, temp), temp)
        best = torch.full((b, threads), -1.0)
        besti = torch.zeros(b, threads, dtype=torch.int64)
        for r in range(rows):  # thread t's r-th point is k = r * T + t
            k = torch.arange(r * threads, min((r + 1) * threads, n))
            t = k - r * threads
            d2 = temp[:, k]
            better = valid[:, k] & (d2 > best[:, t])
            best[:, t] = torch.where(better, d2, best[:, t])
            besti[:, t] = torch.where(better, k.expand(b, -1), besti[:, t])
        h = threads // 2
        while h >= 1:
            v1, v2, i1, i2 = best[:, :h], best[:, h : 2 * h], besti[:, :h], besti[:, h : 2 * h]
            best, besti = torch.maximum(v1, v2), torch.where(v2 > v1, i2, i1)
            h //= 2
        old = besti[:, 0]
        out[:, j] = old.to(torch.int32)
    return out


def gather_points(features: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``gather_points_kernel``: ``out[b, c, j] = points[b, c, idx[b, j]]``, (B, C, N) -> (B, C, M)."""
    return torch.gather(features, 2, idx.long()[:, None, :].expand(-1, features.shape[1], -1))


def ball_query(new_xyz: torch.Tensor, xyz: torch.Tensor, radius: float, nsample: int) -> torch.Tensor:
    """``query_ball_point_kernel`` (ball_query_gpu.cu): for each centre, scan ``k = 0 .. N-1`` while fewer
    than ``nsample`` are found; a point with ``d2 < radius2`` (``radius2 = radius * radius`` in float) is
    written at slot ``cnt``, and the first one found is first written to every slot. Balls with no point
    keep the zeros of the output's ``torch::zeros`` (ball_query.cpp). Returns (B, M, nsample) int32."""
    b, m, _ = new_xyz.shape
    n = xyz.shape[1]
    r = torch.tensor(radius, dtype=torch.float32)
    radius2 = r * r
    nx, ny, nz = (c[:, :, None] for c in new_xyz.float().unbind(-1))  # (B, M, 1)
    x, y, z = (c[:, None, :] for c in xyz.float().unbind(-1))  # (B, 1, N)
    d2 = (nx - x) * (nx - x) + (ny - y) * (ny - y) + (nz - z) * (nz - z)  # (B, M, N)
    idx = torch.zeros(b, m, nsample, dtype=torch.int32)
    cnt = torch.zeros(b, m, dtype=torch.int64)
    for k in range(n):
        hit = (d2[:, :, k] < radius2) & (cnt < nsample)
        if not bool(hit.any()):
            continue
        idx[hit & (cnt == 0)] = k
        bi, mi = hit.nonzero(as_tuple=True)
        idx[bi, mi, cnt[bi, mi]] = k
        cnt += hit.long()
    return idx


def group_points(features: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``group_points_kernel``: (B, C, N) features, (B, M, K) indices -> (B, C, M, K)."""
    b, m, k = idx.shape
    flat = idx.long().reshape(b, 1, m * k).expand(-1, features.shape[1], -1)
    return torch.gather(features, 2, flat).reshape(b, features.shape[1], m, k)


def three_nn(unknown: torch.Tensor, known: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``three_nn_kernel`` (interpolate_gpu.cu): scan the known points ``k = 0 .. M-1`` with float
    ``d = dx*dx + dy*dy + dz*dz`` and keep the three smallest in doubles (starting at 1e40, index 0) by
    strict ``<`` insertion. Returns the squared distances (B, n, 3) float32 and indices (B, n, 3) int32."""
    b, n, _ = unknown.shape
    ux, uy, uz = (c for c in unknown.float().unbind(-1))  # (B, n)
    best = [torch.full((b, n), 1e40, dtype=torch.float64) for _ in range(3)]
    besti = [torch.zeros(b, n, dtype=torch.int64) for _ in range(3)]
    for k in range(known.shape[1]):
        x, y, z = (known[:, k, c, None].float() for c in range(3))  # (B, 1)
        d = ((ux - x) * (ux - x) + (uy - y) * (uy - y) + (uz - z) * (uz - z)).double()
        c1 = d < best[0]
        c2 = ~c1 & (d < best[1])
        c3 = ~c1 & ~c2 & (d < best[2])
        kk = torch.full((b, n), k, dtype=torch.int64)
        best[2] = torch.where(c1 | c2, best[1], torch.where(c3, d, best[2]))
        besti[2] = torch.where(c1 | c2, besti[1], torch.where(c3, kk, besti[2]))
        best[1] = torch.where(c1, best[0], torch.where(c2, d, best[1]))
        besti[1] = torch.where(c1, besti[0], torch.where(c2, kk, besti[1]))
        best[0] = torch.where(c1, d, best[0])
        besti[0] = torch.where(c1, kk, besti[0])
    return torch.stack(best, -1).float(), torch.stack(besti, -1).to(torch.int32)


def three_interpolate(features: torch.Tensor, idx: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``three_interpolate_kernel``: ``out[b, l, j] = p[i1] * w1 + p[i2] * w2 + p[i3] * w3`` with
    ``p = features[b, l]`` (B, C, m), ``idx``/``weight`` (B, n, 3) -> (B, C, n)."""
    c = features.shape[1]
    terms = [
        torch.gather(features, 2, idx[:, None, :, i].long().expand(-1, c, -1)) * weight[:, None, :, i] for i in range(3)
    ]
    return terms[0] + terms[1] + terms[2]


def gather_points_grad(grad_out: torch.Tensor, idx: torch.Tensor, n: int) -> torch.Tensor:
    """``gather_points_grad_kernel``: ``grad_points[b, c, idx[b, j]] += grad_out[b, c, j]`` (atomicAdd),
    (B, C, M) -> (B, C, N)."""
    b, c, _ = grad_out.shape
    out = grad_out.new_zeros(b, c, n)
    return out.scatter_add_(2, idx.long()[:, None, :].expand(-1, c, -1), grad_out)


def group_points_grad(grad_out: torch.Tensor, idx: torch.Tensor, n: int) -> torch.Tensor:
    """``group_points_grad_kernel``: ``grad_points[b, c, idx[b, j, k]] += grad_out[b, c, j, k]``,
    (B, C, M, K) -> (B, C, N)."""
    b, c, m, k = grad_out.shape
    out = grad_out.new_zeros(b, c, n)
    flat = idx.long().reshape(b, 1, m * k).expand(-1, c, -1)
    return out.scatter_add_(2, flat, grad_out.reshape(b, c, m * k))


def three_interpolate_grad(grad_out: torch.Tensor, idx: torch.Tensor, weight: torch.Tensor, m: int) -> torch.Tensor:
    """``three_interpolate_grad_kernel``: ``grad_points[b, c, idx[b, j, i]] += grad_out[b, c, j] * w[b, j, i]``
    for the three neighbours ``i``, (B, C, n) -> (B, C, m)."""
    b, c, _ = grad_out.shape
    out = grad_out.new_zeros(b, c, m)
    for i in range(3):
        index = idx[:, None, :, i].long().expand(-1, c, -1)
        out.scatter_add_(2, index, grad_out * weight[:, None, :, i].to(grad_out.dtype))
    return out


EXT = types.ModuleType("pointnet2._ext")
EXT.__dict__.update(
    furthest_point_sampling=furthest_point_sampling,
    gather_points=gather_points,
    gather_points_grad=gather_points_grad,
    ball_query=ball_query,
    group_points=group_points,
    group_points_grad=group_points_grad,
    three_nn=three_nn,
    three_interpolate=three_interpolate,
    three_interpolate_grad=three_interpolate_grad,
)


# --------------------------------------------------------------------------- the released network
class _Cfg(dict[str, Any]):
    """The attribute access to YAML nodes that the released code expects of its (gorilla) config."""

    def __getattr__(self, name: str) -> object:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None


def _cfg(node: object) -> object:
    if isinstance(node, dict):
        return _Cfg({k: _cfg(v) for k, v in node.items()})
    if isinstance(node, list):
        return [_cfg(v) for v in node]
    return node


def import_released(official: Path, dinov2: Path | None) -> types.ModuleType:
    """Import the released ``model/Net.py`` with the stand-ins in place (sys.path as ``train.py`` sets it)."""
    pkg = types.ModuleType("pointnet2")
    pkg.__path__ = []  # a package with only the _ext stand-in
    pkg._ext = EXT  # type: ignore[attr-defined]
    sys.modules["pointnet2"], sys.modules["pointnet2._ext"] = pkg, EXT
    torch.Tensor.cuda = lambda self, *args, **kwargs: self  # type: ignore[method-assign]
    hub_load = torch.hub.load

    def local_hub_load(repo: str, model: str, *args: object, **kwargs: object) -> torch.nn.Module:
        if (repo, model) != ("facebookresearch/dinov2", "dinov2_vits14") or dinov2 is None:
            raise RuntimeError(f"unexpected torch.hub.load({repo!r}, {model!r}) (or no --dinov2 checkout)")
        return hub_load(str(dinov2), model, source="local", pretrained=False)

    torch.hub.load = local_hub_load  # type: ignore[assignment]

    def no_download(url: str, *args: object, **kwargs: object) -> dict[str, torch.Tensor]:
        # resnet.resnet18(pretrained=True) reads the ImageNet weights; they are overwritten, so a fresh
        # ResNet-18's own state dict stands in for them (nothing is downloaded or read)
        if not url.endswith("/resnet18-5c106cde.pth"):
            raise RuntimeError(f"unexpected download {url}")
        resnet = sys.modules["resnet"]
        state: dict[str, torch.Tensor] = resnet.ResNet(resnet.BasicBlock, [2, 2, 2, 2]).state_dict()
        return state

    torch.utils.model_zoo.load_url = no_download
    sys.dont_write_bytecode = True  # leave the checkout as it is (no __pycache__)
    for sub in ("", "model", "model/pointnet2", "utils"):
        sys.path.insert(0, str(official / sub))
    import Net

    return Net


def build_released(net_module: types.ModuleType, official: Path, backbone: str) -> torch.nn.Module:
    config = yaml.safe_load((official / "config" / "REAL" / "camera_real.yaml").read_text())
    cfg = _cfg({**config["pose_net"], "rgb_backbone": backbone})
    net: torch.nn.Module = net_module.Net(cfg)
    return net


def make_inputs(config: dict[str, Any]) -> dict[str, np.ndarray]:
    """One fixed batch: per object, points uniform in an ellipsoid (semi-axes 4-10 cm, rotated, 0.5-0.9 m
    from the camera), so that FPS meets points within 3.2 cm of the centroid (its ``mag <= 1e-3`` skip) and
    the 1 cm balls are partly empty; distinct crop pixels for ``choose``; a random uint8 crop."""
    n = int(config["test_dataset"]["sample_num"])
    s = int(config["test_dataset"]["img_size"])
    g = torch.Generator().manual_seed(SEED)
    pts = []
    for _ in range(BATCH):
        u = torch.randn(n, 3, generator=g, dtype=torch.float64)
        u = u / u.norm(dim=1, keepdim=True) * torch.rand(n, 1, generator=g, dtype=torch.float64) ** (1 / 3)
        axes = 0.04 + 0.06 * torch.rand(3, generator=g, dtype=torch.float64)
        q, _ = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))
        t = torch.tensor([0.2, 0.2, 0.4], dtype=torch.float64) * torch.rand(3, generator=g, dtype=torch.float64)
        t = t + torch.tensor([-0.1, -0.1, 0.5], dtype=torch.float64)
        pts.append((u * axes) @ q.T + t)
    choose = torch.stack([torch.randperm(s * s, generator=g)[:n] for _ in range(BATCH)])
    rgb = torch.randint(0, 256, (BATCH, s, s, 3), generator=g, dtype=torch.uint8)
    return {
        "pts": torch.stack(pts).float().numpy(),
        "rgb_uint8": rgb.numpy(),
        "choose": choose.to(torch.int32).numpy(),
        "category_label": np.asarray(CATEGORIES, dtype=np.int64),
    }


def released_batch(inputs: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """The batch as the released test loader collates it (``category_label`` (B, 1))."""
    return {
        "pts": torch.from_numpy(inputs["pts"]),
        "rgb": W.normalise_rgb(inputs["rgb_uint8"]),
        "choose": torch.from_numpy(inputs["choose"]).long(),
        "category_label": torch.from_numpy(inputs["category_label"]).reshape(-1, 1),
    }


def calibrate_batchnorm(net: torch.nn.Module, inputs: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """The running statistics that make the BatchNorms of the image and point backbones (``rgb_extractor.``,
    ``pts_extractor.``: statistics over pixels or points) normalise their inputs on ``inputs``: one forward
    with only those BatchNorms in training mode (``momentum=None``: the running mean and unbiased variance of
    that one batch); the network itself stays in eval mode (no augmentation, no dropout).

    The BatchNorms over keypoints (GAFA's, the NOCS head's) keep the drawn statistics: in a random network
    the 96 keypoint features barely differ, so their batch variances are down to 1e-6, and normalising by
    them would amplify float rounding a thousandfold."""
    net.eval()
    norms = {
        n: m
        for n, m in net.named_modules()
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm) and n.startswith(("rgb_extractor.", "pts_extractor."))
    }
    for m in norms.values():
        m.reset_running_stats()
        m.momentum = None
        m.train()
    with torch.no_grad():
        net(released_batch(inputs))
    stats = {}
    for n, m in norms.items():
        m.eval()
        m.momentum = 0.1
        assert m.running_mean is not None and m.running_var is not None
        stats[f"{n}.running_mean"], stats[f"{n}.running_var"] = m.running_mean.clone(), m.running_var.clone()
    return stats


def run_released(net: Any, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``net(inputs)`` in eval mode: its ``end_points`` plus the heatmap and reconstruction (hooks)."""
    caught: dict[str, torch.Tensor] = {}
    hooks = [
        net.IAKD.register_forward_hook(lambda m, a, out: caught.update(heat_map=out[1])),
        net.reconstructor.register_forward_hook(
            lambda m, a, out: caught.update(recon_model=out[0], recon_delta=out[1])
        ),
    ]
    batch = released_batch(inputs)
    net.eval()
    with torch.no_grad():
        end_points = net(batch)
    for hook in hooks:
        hook.remove()
    centre = batch["pts"].mean(dim=1, keepdim=True)
    out = {k: v.numpy() for k, v in end_points.items()}
    out["heat_map"] = caught["heat_map"][:, :HEATMAP_KPTS].numpy()
    out["recon_model"] = (caught["recon_model"].transpose(1, 2) + centre).numpy()
    out["recon_delta"] = caught["recon_delta"].numpy()
    return out


def _commit(path: Path) -> str:
    try:
        return subprocess.run(
            ["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("official", type=Path, help="checkout of github.com/Leeiieeo/AG-Pose")
    parser.add_argument("--dinov2", type=Path, required=True, help="checkout of github.com/facebookresearch/dinov2")
    parser.add_argument("--out", type=Path, default=W.OUTPUTS)
    args = parser.parse_args(argv)
    official, dinov2 = args.official.resolve(), args.dinov2.resolve()
    torch.manual_seed(0)  # the constructors' random init is overwritten; this only makes the run repeatable
    net_module = import_released(official, dinov2)
    config = yaml.safe_load((official / "config" / "REAL" / "camera_real.yaml").read_text())
    inputs = make_inputs(config)
    record: dict[str, Any] = dict(inputs)
    for backbone in ("resnet", "dino"):
        net = build_released(net_module, official, backbone)
        keys = {k: list(v.shape) for k, v in net.state_dict().items()}
        if backbone == "resnet":
            if keys != W.official_keys("resnet"):
                raise SystemExit(f"the released Net's keys differ from {W.KEY_FILES['resnet']}")
        else:
            W.KEY_FILES["dino"].write_text(json.dumps(keys, indent=2) + "\n")
        state = W.deterministic_state(keys)
        net.load_state_dict(state, strict=True)
        state = W.with_bn_stats(state, W.pack_bn_stats({**state, **calibrate_batchnorm(net, inputs)}))
        net.load_state_dict(state, strict=True)
        outputs = run_released(net, inputs)
        record[f"{backbone}.bn_stats"] = W.pack_bn_stats(state)
        for name, value in outputs.items():
            record[f"{backbone}.{name}"] = value
            print(f"{backbone:6s} {name:16s} {tuple(value.shape)!s:16s} max|x| {np.abs(value).max():.4g}")
        record[f"{backbone}.state_summary"] = W.state_summary(state)
    record["provenance"] = np.asarray(
        f"AG-Pose {_commit(official)}, dinov2 {_commit(dinov2)}, torch {torch.__version__}, "
        f"made by tests/data/official_outputs/make_official_outputs.py"
    )
    np.savez_compressed(args.out, **record)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
