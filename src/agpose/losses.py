"""Training losses of AG-Pose: pure functions on tensors plus :class:`LossSet`, the composable total.

Conventions (see :mod:`agpose.models.rotation`): points are ``(B, N, 3)`` row vectors in metres in the
camera frame, rotations ``(B, 3, 3)`` act on column vectors, ``x_cam = ||s|| R x_nocs + t`` with ``s``
the metric box extents ``(B, 3)``, so ``P_nocs = (P_cam - t) @ R / ||s||``.

Every per-sample loss takes ``reduction="mean" | "none"``; ``"none"`` returns one value per sample
``(B,)`` so that :class:`LossSet` can apply per-sample or per-domain weights (:func:`weighted_mean`).
All distances are Euclidean (not squared) and are computed from coordinate differences with a norm
whose gradient is 0 (not NaN) where two points coincide, the subgradient ``torch.norm`` uses.

Paper (CVPR 2024) vs. the official implementation, as far as the losses go:

* ``L_div``: the paper sums the hinge ``max(th1 - d_ij, 0)`` over ``i != j`` (``form="paper"``); the
  code divides each term by ``th1`` and the sum by ``k (k - 1)`` (``form="official"``), so
  paper = official * th1 * k (k - 1) (91.2 at th1 = 0.01, k = 96).
* Keypoint chamfer: the paper's ``L_ocd`` goes to the object-aware filtered points (:func:`object_aware_mask`,
  th2 = 0.1); the code (``cd_dis_k2p``) goes to all observed points (``L_ucd``) and uses the mask only
  in the reconstruction Chamfer.
* NOCS GT: the paper writes ``R_gt (P - t) / ||s||``; the code uses ``(P - t) / ||s|| @ R_gt``, i.e.
  ``R_gt^T (P - t) / ||s||``, which is the correct inverse of ``x_cam = ||s|| R x + t``; we use ``R^T``.
* Pose: the paper calls it L1 but writes L2 norms; the code takes the per-column L2 norm of
  ``R - R_gt`` (mean over the 3 columns), plus the L2 norms of the t and s errors.
* The official total adds a keypoint-based reconstruction Chamfer and an offset regulariser
  (extended version, not in the paper).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Literal

import torch
import torch.nn.functional as F

from agpose.config import instantiate_preset

__all__ = [
    "pairwise_distances",
    "diversity_loss",
    "chamfer_keypoints_to_points",
    "object_aware_mask",
    "nocs_targets",
    "smooth_l1",
    "nocs_loss",
    "pose_loss",
    "reconstruction_loss",
    "offset_loss",
    "weighted_mean",
    "pc_mask_of",
    "LossTerm",
    "KeypointChamfer",
    "KeypointDiversity",
    "KeypointNOCS",
    "PoseSize",
    "Reconstruction",
    "ReconstructionOffsets",
    "LossSet",
]

Reduction = Literal["mean", "none"]
_NOCS_EPS = 1e-8


# ----------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------
def _safe_norm(x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Euclidean norm over ``dim`` with gradient 0 (not NaN) at the zero vector."""
    sq = (x * x).sum(dim)
    pos = sq > 0
    root = torch.where(pos, sq, torch.ones_like(sq)).sqrt()
    return torch.where(pos, root, torch.zeros_like(sq))


def pairwise_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Euclidean distances ``(B, n, 3) x (B, m, 3) -> (B, n, m)`` from coordinate differences.

    Differentiable everywhere (gradient 0 where ``a_i == b_j``). Memory is ``B n m 3`` floats.
    """
    return _safe_norm(a.unsqueeze(2) - b.unsqueeze(1), dim=-1)


def _check_points(name: str, x: torch.Tensor) -> None:
    if x.dim() != 3 or x.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (B, n, 3), got {tuple(x.shape)}")


def _reduce(values: torch.Tensor, reduction: Reduction, valid: torch.Tensor | None = None) -> torch.Tensor:
    if reduction == "none":
        return values
    if reduction != "mean":
        raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
    return weighted_mean(values, valid=valid)


# ----------------------------------------------------------------------------------------------------
# keypoint losses
# ----------------------------------------------------------------------------------------------------
def diversity_loss(
    kpts: torch.Tensor,
    th: float = 0.01,
    form: Literal["official", "paper"] = "official",
    reduction: Reduction = "mean",
) -> torch.Tensor:
    """Diversity loss ``L_div`` pushing keypoints at least ``th`` apart.

    With ``d_ij = ||p_i - p_j||`` and the hinge ``h_ij = max(th - d_ij, 0)`` over pairs ``i != j``:

    * ``form="official"``: ``sum_{i != j} h_ij / th / (k (k - 1))`` (``model/Net.py
      diversity_loss_3d``, whose diagonal is pushed past ``th`` so that it adds nothing); in [0, 1].
    * ``form="paper"``: ``sum_{i != j} h_ij`` (paper eq. for ``L_div``, unnormalised, in metres).

    Both are per sample, then averaged over the batch (``reduction="mean"``). Coincident keypoints
    give a finite (zero) gradient.

    Args:
        kpts: ``(B, k, 3)`` keypoints, ``k >= 2``.
        th: the threshold ``th1`` (m).
        form: ``"official"`` or ``"paper"``.
        reduction: ``"mean"`` over the batch or ``"none"`` for ``(B,)``.

    Example:
        >>> p = torch.zeros(1, 2, 3)  # two coincident keypoints
        >>> diversity_loss(p, th=0.01, form="official").item(), round(diversity_loss(p, form="paper").item(), 6)
        (1.0, 0.02)
    """
    _check_points("kpts", kpts)
    k = kpts.shape[1]
    if k < 2:
        raise ValueError(f"diversity_loss needs at least 2 keypoints, got {k}")
    if form not in ("official", "paper"):
        raise ValueError(f"form must be 'official' or 'paper', got {form!r}")
    d = pairwise_distances(kpts, kpts)
    off_diag = ~torch.eye(k, dtype=torch.bool, device=kpts.device)
    hinge = (th - d).clamp_min(0.0) * off_diag
    per_sample = hinge.sum(dim=(1, 2))
    if form == "official":
        per_sample = per_sample / (th * k * (k - 1))
    return _reduce(per_sample, reduction)


def chamfer_keypoints_to_points(
    kpts: torch.Tensor,
    points: torch.Tensor,
    mask: torch.Tensor | None = None,
    reduction: Reduction = "mean",
) -> torch.Tensor:
    """One-directional chamfer: mean over keypoints of the distance to the nearest (kept) point.

    ``L = 1/k sum_i min_{j: mask_j} ||kpt_i - point_j||`` per sample (paper eq. for ``L_ocd``; with
    ``mask=None`` it is the official ``cd_dis_k2p``, i.e. ``L_ucd``).

    Empty masks: a sample whose mask row is all False has no target. It contributes 0 and is
    **excluded** from the batch mean (``reduction="mean"`` divides by the number of samples with at
    least one kept point; 0 if there is none). With ``reduction="none"`` its entry is 0; use
    ``mask.any(1)`` as the ``valid`` argument of :func:`weighted_mean`. (The official code never meets
    this case: its keypoint chamfer is unmasked. Its masked reconstruction Chamfer skips empty samples
    but still divides by ``B``; see :func:`reconstruction_loss`.)

    Args:
        kpts: ``(B, k, 3)``.
        points: ``(B, N, 3)``.
        mask: ``(B, N)`` bool (or 0/1) of points to keep, or ``None`` for all.
        reduction: ``"mean"`` or ``"none"``.
    """
    _check_points("kpts", kpts)
    _check_points("points", points)
    d = pairwise_distances(kpts, points)  # (B, k, N)
    if mask is None:
        return _reduce(d.min(dim=2).values.mean(dim=1), reduction)
    mask = mask.bool()
    if mask.shape != points.shape[:2]:
        raise ValueError(f"mask must have shape {tuple(points.shape[:2])}, got {tuple(mask.shape)}")
    valid = mask.any(dim=1)
    big = torch.finfo(d.dtype).max
    nearest = d.masked_fill(~mask.unsqueeze(1), big).min(dim=2).values  # (B, k)
    per_sample = torch.where(valid.unsqueeze(1), nearest, torch.zeros_like(nearest)).mean(dim=1)
    return _reduce(per_sample, reduction, valid=valid)


@torch.no_grad()
def object_aware_mask(
    pts: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    size: torch.Tensor,
    model_points: torch.Tensor,
    th2: float = 0.1,
) -> torch.Tensor:
    """Object-aware outlier filter: keep points whose NOCS-frame position lies within ``th2`` of the
    instance model.

    ``q = (p - t) / (||s|| + 1e-8) @ R`` (i.e. ``R^T (p - t) / ||s||``, the official ``pc_mask`` of
    ``provider/nocs_dataset.py``; the paper writes ``R (p - t)``); keep ``p`` iff
    ``min_j ||q - m_j|| < th2``. ``R`` should already be symmetry-canonicalised as in the data pipeline
    (the model of a y-symmetric category is symmetric about y, so the mask is unaffected anyway).

    Args:
        pts: ``(B, N, 3)`` observed camera-frame points (m).
        R: ``(B, 3, 3)``; t: ``(B, 3)``; size: ``(B, 3)`` metric box extents (m).
        model_points: ``(B, M, 3)`` instance model points in NOCS (the obj_models pickles).
        th2: the threshold (NOCS units).

    Returns:
        ``(B, N)`` bool.
    """
    _check_points("pts", pts)
    _check_points("model_points", model_points)
    scale = size.norm(dim=-1).add(_NOCS_EPS)[:, None, None]
    q = (pts - t.unsqueeze(1)) / scale @ R
    d = torch.cdist(q, model_points.to(q.dtype), compute_mode="donot_use_mm_for_euclid_dist")
    return d.min(dim=2).values < th2


# ----------------------------------------------------------------------------------------------------
# NOCS and pose
# ----------------------------------------------------------------------------------------------------
def nocs_targets(kpts_cam: torch.Tensor, R_gt: torch.Tensor, t_gt: torch.Tensor, size_gt: torch.Tensor) -> torch.Tensor:
    """NOCS coordinates of camera-frame points under the GT pose: ``R^T (P - t) / (||s|| + 1e-8)``.

    Not detached: built from the predicted keypoints, gradients flow back into them (official).
    """
    scale = size_gt.norm(dim=-1).add(_NOCS_EPS)[:, None, None]
    return (kpts_cam - t_gt.unsqueeze(1)) / scale @ R_gt


def smooth_l1(pred: torch.Tensor, target: torch.Tensor, beta: float = 0.1) -> torch.Tensor:
    """Elementwise SmoothL1: ``d^2 / (2 beta)`` if ``|d| <= beta`` else ``|d| - beta / 2``."""
    return F.smooth_l1_loss(pred, target, reduction="none", beta=beta)


def nocs_loss(
    kpts_cam: torch.Tensor,
    kpts_nocs_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    size_gt: torch.Tensor,
    beta: float = 0.1,
    reduction: Reduction = "mean",
) -> torch.Tensor:
    """``L_nocs``: SmoothL1 between predicted keypoint NOCS and the GT-pose projection of the
    (predicted, non-detached) camera-frame keypoints.

    Summed over xyz, averaged over keypoints (per sample) and then over the batch.

    Args:
        kpts_cam: ``(B, k, 3)`` predicted keypoints, camera frame.
        kpts_nocs_pred: ``(B, k, 3)`` predicted NOCS coordinates of the keypoints.
        R_gt, t_gt, size_gt: ``(B, 3, 3)``, ``(B, 3)``, ``(B, 3)`` (metric extents).
        beta: SmoothL1 transition point.
    """
    _check_points("kpts_cam", kpts_cam)
    if kpts_nocs_pred.shape != kpts_cam.shape:
        raise ValueError(f"kpts_nocs_pred {tuple(kpts_nocs_pred.shape)} != kpts_cam {tuple(kpts_cam.shape)}")
    target = nocs_targets(kpts_cam, R_gt, t_gt, size_gt)
    per_sample = smooth_l1(kpts_nocs_pred, target, beta).sum(dim=2).mean(dim=1)
    return _reduce(per_sample, reduction)


def pose_loss(
    R: torch.Tensor,
    t: torch.Tensor,
    s: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    s_gt: torch.Tensor,
    reduction: Reduction = "mean",
) -> torch.Tensor:
    """``L_pose = mean_j ||R[:, j] - R_gt[:, j]|| + ||t - t_gt|| + ||s - s_gt||`` (L2 norms, not squared).

    The rotation term is the mean over the 3 **columns** of their L2 error (official ``PoseDis``), not
    the Frobenius norm. Per sample, then averaged over the batch.
    """
    rot = _safe_norm(R - R_gt, dim=1).mean(dim=1)  # norm over rows -> one value per column
    per_sample = rot + _safe_norm(t - t_gt, dim=-1) + _safe_norm(s - s_gt, dim=-1)
    return _reduce(per_sample, reduction)


# ----------------------------------------------------------------------------------------------------
# reconstruction (official extended version)
# ----------------------------------------------------------------------------------------------------
def reconstruction_loss(
    recon: torch.Tensor,
    pts: torch.Tensor,
    pc_mask: torch.Tensor | None = None,
    reduction: Reduction = "mean",
) -> torch.Tensor:
    """Symmetric Chamfer between the reconstruction and the (masked) observed points.

    Per sample: ``0.5 mean_{p in obs} min_r ||p - r|| + 0.5 mean_{r in recon} min_{p in obs} ||r - p||``
    over the observed points kept by ``pc_mask``. With ``reduction="mean"`` the values are **summed
    over non-empty samples and divided by B** (official ``ChamferDis_with_mask``): an empty mask
    contributes 0 but counts in the denominator. ``pc_mask=None`` uses all points (official
    ``obj_aware=False``).

    Args:
        recon: ``(B, M, 3)`` reconstructed points (camera frame).
        pts: ``(B, N, 3)`` observed points.
        pc_mask: ``(B, N)`` bool or ``None``.
    """
    _check_points("recon", recon)
    _check_points("pts", pts)
    d = pairwise_distances(pts, recon)  # (B, N, M)
    if pc_mask is None:
        per_sample = 0.5 * d.min(dim=2).values.mean(dim=1) + 0.5 * d.min(dim=1).values.mean(dim=1)
        return _reduce(per_sample, reduction)
    mask = pc_mask.bool()
    if mask.shape != pts.shape[:2]:
        raise ValueError(f"pc_mask must have shape {tuple(pts.shape[:2])}, got {tuple(mask.shape)}")
    count = mask.sum(dim=1)
    valid = count > 0
    obs_to_rec = (d.min(dim=2).values * mask).sum(dim=1) / count.clamp_min(1)
    big = torch.finfo(d.dtype).max
    rec_to_obs = d.masked_fill(~mask.unsqueeze(2), big).min(dim=1).values.mean(dim=1)
    per_sample = torch.where(valid, 0.5 * obs_to_rec + 0.5 * rec_to_obs, torch.zeros_like(obs_to_rec))
    return _reduce(per_sample, reduction)


def offset_loss(offsets: torch.Tensor, reduction: Reduction = "mean") -> torch.Tensor:
    """Offset regulariser: mean L2 norm of the reconstruction offsets ``(B, M, 3)``."""
    _check_points("offsets", offsets)
    return _reduce(_safe_norm(offsets, dim=-1).mean(dim=1), reduction)


# ----------------------------------------------------------------------------------------------------
# batch reduction
# ----------------------------------------------------------------------------------------------------
def weighted_mean(
    values: torch.Tensor,
    valid: torch.Tensor | None = None,
    sample_weight: torch.Tensor | None = None,
    domain: torch.Tensor | None = None,
    domain_weights: Sequence[float] | torch.Tensor | None = None,
) -> torch.Tensor:
    """Reduce per-sample losses ``(B,)`` to a scalar.

    Let ``w_i = sample_weight_i`` (default 1) times ``valid_i`` (default True).

    * Without ``domain``: ``sum_i w_i l_i / sum_i w_i``.
    * With ``domain`` (``(B,)`` int ids): first a weighted mean per domain,
      ``L_d = sum_{i in d} w_i l_i / sum_{i in d} w_i``, then ``sum_d W_d L_d / sum_d W_d`` over the
      domains that have weight in this batch. ``W_d = domain_weights[d]``; with ``domain_weights=None``
      ``W_d = sum_{i in d} w_i``, which is the same as no ``domain`` at all.

    The official CAMERA+REAL step computes each loss on the 30 CAMERA and the 10 REAL samples of one
    forward and returns ``(30 L_syn + 10 L_real) / 40``: ``domain`` = 0 / 1 with
    ``domain_weights=(30, 10)``. Since every official term is a per-sample mean, that equals the plain
    batch mean while the batch really holds 30 + 10 samples; fixed ``domain_weights`` keep the 3:1
    ratio when it does not (other batch sizes, dropped samples).

    Returns 0 (still attached to the graph of ``values``) when no sample has weight.
    """
    if values.dim() != 1:
        raise ValueError(f"values must have shape (B,), got {tuple(values.shape)}")
    w = torch.ones_like(values) if sample_weight is None else sample_weight.to(values)
    if w.shape != values.shape:
        raise ValueError(f"sample_weight must have shape {tuple(values.shape)}, got {tuple(w.shape)}")
    if valid is not None:
        w = w * valid.to(values)
    # 0 * l is NaN where l is inf/NaN in a sample with no weight: select instead of multiplying.
    wl = torch.where(w > 0, w * values, torch.zeros_like(values))
    tiny = torch.finfo(values.dtype).tiny
    if domain is None:
        return wl.sum() / w.sum().clamp_min(tiny)  # 0 / tiny = 0 when no sample has weight
    domain = torch.as_tensor(domain, device=values.device).long().reshape(-1)
    if domain.shape != values.shape:
        raise ValueError(f"domain must have shape {tuple(values.shape)}, got {tuple(domain.shape)}")
    if (domain < 0).any():
        raise ValueError("domain ids must be >= 0")
    n_dom = int(domain.max().item()) + 1
    if domain_weights is not None:
        W = torch.as_tensor(domain_weights, dtype=values.dtype, device=values.device).reshape(-1)
        if W.numel() < n_dom:
            raise ValueError(f"domain id {n_dom - 1} has no entry in domain_weights of length {W.numel()}")
        n_dom = W.numel()
    w_d = values.new_zeros(n_dom).index_add(0, domain, w)
    wl_d = values.new_zeros(n_dom).index_add(0, domain, wl)
    present = w_d > 0
    L_d = torch.where(present, wl_d / torch.where(present, w_d, torch.ones_like(w_d)), torch.zeros_like(w_d))
    W = w_d if domain_weights is None else W * present
    return (W * L_d).sum() / W.sum().clamp_min(tiny)


# ----------------------------------------------------------------------------------------------------
# the terms: one per entry of LossSet's mapping
# ----------------------------------------------------------------------------------------------------
TermValue = torch.Tensor | tuple[torch.Tensor, torch.Tensor | None]


def pc_mask_of(batch: Mapping[str, torch.Tensor], th2: float = 0.1) -> torch.Tensor:
    """The object-aware mask ``(B, N)`` bool: ``batch["pc_mask"]`` when the data pipeline made it (used as it
    is), else :func:`object_aware_mask` from ``batch["model_points"]`` with outlier distance ``th2``."""
    if batch.get("pc_mask") is not None:
        return batch["pc_mask"].bool()
    if batch.get("model_points") is None:
        raise KeyError("the object-aware mask needs batch['pc_mask'] or batch['model_points']")
    return object_aware_mask(
        batch["pts"], batch["rotation"], batch["translation"], batch["size"], batch["model_points"], th2
    )


class LossTerm:
    """The contract of a loss term (a term may also be a plain function with the same call).

    ``term(outputs, batch)`` returns the per-sample values ``(B,)``, or ``(values, valid)`` with ``valid``
    ``(B,)`` bool: samples with ``valid`` False are left out of the batch mean (e.g. an empty mask).
    ``needs``: the ``outputs`` keys it reads, checked against the network's outputs at start;
    ``min_keypoints``: the fewest keypoints it is defined for. Constructor arguments are the term's options,
    given beside its ``_target_`` and ``weight`` in ``conf/loss/``.
    """

    needs: tuple[str, ...] = ()
    min_keypoints: int = 1

    def __call__(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor]) -> TermValue:
        raise NotImplementedError

    def __repr__(self) -> str:
        options = ", ".join(f"{k}={v!r}" for k, v in vars(self).items())
        return f"{type(self).__name__}({options})"


class KeypointChamfer(LossTerm):
    """``L_cd``: keypoints to the observed points (:func:`chamfer_keypoints_to_points`). ``masked=True``:
    ``L_ocd``, to the object-aware filtered points (:func:`pc_mask_of`, outlier distance ``th2``; a sample
    with an empty mask is left out); ``masked=False``: ``L_ucd``, to all points (the released code)."""

    needs = ("keypoints",)

    def __init__(self, masked: bool = True, th2: float = 0.1) -> None:
        if th2 <= 0:
            raise ValueError(f"th2 must be > 0, got {th2}")
        self.masked, self.th2 = bool(masked), float(th2)

    def __call__(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor]) -> TermValue:
        if not self.masked:
            return chamfer_keypoints_to_points(outputs["keypoints"], batch["pts"], None, reduction="none")
        mask = pc_mask_of(batch, self.th2)
        values = chamfer_keypoints_to_points(outputs["keypoints"], batch["pts"], mask, reduction="none")
        return values, mask.any(dim=1)


class KeypointDiversity(LossTerm):
    """``L_div`` (:func:`diversity_loss`): the hinge with margin ``th`` (m), ``form`` ``official`` (averaged
    over pairs, the released code) or ``paper`` (the CVPR text's sum)."""

    needs = ("keypoints",)
    min_keypoints = 2

    def __init__(self, th: float = 0.01, form: Literal["official", "paper"] = "official") -> None:
        if form not in ("official", "paper"):
            raise ValueError(f"form must be 'official' or 'paper', got {form!r}")
        if th <= 0:
            raise ValueError(f"th must be > 0, got {th}")
        self.th, self.form = float(th), form

    def __call__(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor]) -> TermValue:
        return diversity_loss(outputs["keypoints"], self.th, self.form, reduction="none")


class KeypointNOCS(LossTerm):
    """``L_nocs`` (:func:`nocs_loss`): the predicted keypoint NOCS against the keypoints under the GT pose,
    smooth-L1 with ``beta``."""

    needs = ("keypoints", "keypoints_nocs")

    def __init__(self, beta: float = 0.1) -> None:
        self.beta = float(beta)

    def __call__(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor]) -> TermValue:
        return nocs_loss(
            outputs["keypoints"],
            outputs["keypoints_nocs"],
            batch["rotation"],
            batch["translation"],
            batch["size"],
            beta=self.beta,
            reduction="none",
        )


class PoseSize(LossTerm):
    """``L_pose`` (:func:`pose_loss`): rotation columns, translation and size against the GT."""

    needs = ("rotation", "translation", "size")

    def __call__(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor]) -> TermValue:
        return pose_loss(
            outputs["rotation"],
            outputs["translation"],
            outputs["size"],
            batch["rotation"],
            batch["translation"],
            batch["size"],
            reduction="none",
        )


class Reconstruction(LossTerm):
    """``L_recon`` (:func:`reconstruction_loss`, the released extended model): the reconstruction's Chamfer
    to the points, to the object-aware ones when ``masked`` (outlier distance ``th2``)."""

    needs = ("reconstruction",)

    def __init__(self, masked: bool = True, th2: float = 0.1) -> None:
        self.masked, self.th2 = bool(masked), float(th2)

    def __call__(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor]) -> TermValue:
        mask = pc_mask_of(batch, self.th2) if self.masked else None
        return reconstruction_loss(outputs["reconstruction"], batch["pts"], mask, reduction="none")


class ReconstructionOffsets(LossTerm):
    """``L_delta`` (:func:`offset_loss`): the mean L2 norm of the reconstruction offsets."""

    needs = ("reconstruction_offsets",)

    def __call__(self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor]) -> TermValue:
        return offset_loss(outputs["reconstruction_offsets"], reduction="none")


# ----------------------------------------------------------------------------------------------------
# the composable total
# ----------------------------------------------------------------------------------------------------
class LossSet:
    """The total loss: a weighted sum of named terms, ``total = sum_name weight_name * L_name``.

    Args:
        terms: ``{name: {"_target_": ..., "weight": w, **options}}``: each entry a term (:class:`LossTerm`'s
            contract, or a function with its call and ``_partial_: true``) with its weight; a term of weight 0
            is off. ``conf/loss/base.yaml`` holds the six terms of the paper and the released code (Table
            5's row 1 as the released code computes it); the other files of ``conf/loss/`` are deltas on it,
            and a run changes one with ``loss.terms.<name>.weight=...`` (``...=0`` switches it off).
        domain_weights: per-domain sample weights (e.g. ``[30, 10]`` for CAMERA:REAL), None = all 1.

    Call: ``loss_set(outputs, batch) -> dict`` with ``"loss"`` (the weighted total) and the **unweighted**
    active terms ``"loss_<name>"`` (``loss_cd``, ``loss_div``, ``loss_nocs``, ``loss_pose``, ...).

    ``outputs`` keys (camera frame, i.e. after mapping augmented predictions back): ``rotation (B,3,3)``,
    ``translation (B,3)``, ``size (B,3)``, ``keypoints (B,k,3)``, ``keypoints_nocs (B,k,3)``, and for the
    reconstruction terms ``reconstruction (B,M,3)`` and ``reconstruction_offsets (B,M,3)``. ``batch`` keys:
    ``pts (B,N,3)``, ``rotation`` (GT, already symmetry-canonicalised by the data pipeline),
    ``translation``, ``size`` (metric extents), ``category``; ``pc_mask (B,N)`` or ``model_points (B,M,3)``
    for the masked terms. Optional weighting keys (see :func:`weighted_mean`): ``sample_weight (B,)``,
    ``domain (B,)`` int, ``domain_weights (D,)`` (else the constructor's ``domain_weights``). Every term is
    reduced per sample with the same weights; samples with an empty mask are left out of ``L_ocd`` but count
    (with 0) in ``L_recon``, as in the official code.

    Example:
        >>> ls = LossSet.from_preset("div_ocd")
        >>> ls.weights
        {'cd': 1.0, 'div': 10.0, 'nocs': 1.0, 'pose': 0.3}
    """

    def __init__(self, terms: Mapping[str, Any], domain_weights: Sequence[float] | None = None) -> None:
        from hydra.utils import instantiate

        self.terms: dict[str, Callable[..., TermValue]] = {}
        #: weights of the active terms, in the order they are summed
        self.weights: dict[str, float] = {}
        for name, node in terms.items():
            if not isinstance(node, Mapping) or "_target_" not in node or "weight" not in node:
                raise ValueError(f"loss.terms.{name}: expected {{_target_: ..., weight: ..., options}}, got {node!r}")
            weight = float(node["weight"])
            if weight == 0.0:
                continue
            self.terms[name] = instantiate({k: v for k, v in node.items() if k != "weight"})
            self.weights[name] = weight
        self.domain_weights = None if domain_weights is None else [float(x) for x in domain_weights]

    @classmethod
    def from_preset(cls, name: str = "div_ocd", overrides: Sequence[str] = ()) -> LossSet:
        """The loss set of ``conf/loss/<name>.yaml`` as training builds it: ``div_ocd``, ``div_ucd``, ``div``,
        ``ocd``, ``none`` (Table 5) or ``official``. ``overrides`` are command-line overrides, e.g.
        ``["loss.terms.div.form=paper", "loss.terms.div.weight=5"]``."""
        loss = instantiate_preset("loss", name, "loss", overrides)
        if not isinstance(loss, cls):
            raise TypeError(f"conf/loss/{name}.yaml builds {type(loss).__name__}, not {cls.__name__}")
        return loss

    @property
    def active(self) -> tuple[str, ...]:
        return tuple(self.weights)

    @property
    def min_keypoints(self) -> int:
        """The fewest keypoints every active term is defined for."""
        return max([getattr(t, "min_keypoints", 1) for t in self.terms.values()], default=1)

    def missing_outputs(self, produced: Iterable[str]) -> dict[str, list[str]]:
        """Per active term, the ``outputs`` keys it needs (its ``needs``) that are not in ``produced``."""
        have = set(produced)
        missing = {name: [k for k in getattr(t, "needs", ()) if k not in have] for name, t in self.terms.items()}
        return {name: keys for name, keys in missing.items() if keys}

    def __repr__(self) -> str:
        terms = ", ".join(f"{name}={self.weights[name]:g}*{term!r}" for name, term in self.terms.items())
        return f"LossSet({terms})"

    def __call__(
        self, outputs: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        for name, keys in self.missing_outputs(outputs).items():
            raise KeyError(f"loss term {name!r} is active but outputs has no {keys[0]!r}")
        domain_weights = batch.get("domain_weights", self.domain_weights)
        result: dict[str, torch.Tensor] = {}
        total = batch["pts"].new_zeros(())
        for name, term in self.terms.items():
            value = term(outputs, batch)
            values, valid = value if isinstance(value, tuple) else (value, None)
            result[f"loss_{name}"] = weighted_mean(
                values,
                valid=valid,
                sample_weight=batch.get("sample_weight"),
                domain=batch.get("domain"),
                domain_weights=domain_weights,
            )
            total = total + self.weights[name] * result[f"loss_{name}"]
        result["loss"] = total
        return result
