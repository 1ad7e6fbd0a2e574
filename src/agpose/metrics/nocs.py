"""NOCS pose mAP (REAL275 / CAMERA25) as a torchmetrics ``Metric`` (its dict-level twin,
:func:`agpose.metrics.evaluate.evaluate_results`, checks and scores per-image result dicts the same way).

Which IoU to choose (``iou=``):

* ``"nocs"`` (default): the legacy NOCS / AG-Pose 3D IoU with its min/max-axis bug (per-corner intervals,
  not a geometric IoU). This is what the AG-Pose paper and its predecessors (NOCS, SPD, SGPA, DPDN, IST-Net,
  ...) report as IoU25/50/75: compare with those tables. The pose metrics (5deg2cm, ...) are only defined
  with this option, as in the reference (they use its IoU-0.10 matches).
* ``"catre"``: CATRE's corrected IoU (axis-aligned boxes of the transformed corners in the camera frame,
  every mug treated as asymmetric), as ``compute_CATRE_IoU`` of the official code: compare with papers that
  print "CATRE IoU" / corrected IoU numbers (CATRE, AG-Pose's supplementary, later works). IoU keys only.
* ``"exact"``: the true intersection volume of the two oriented boxes, with the same 20-step yaw search and
  the NOCS symmetry rule (a hidden-handle mug is symmetric). Not comparable with any published table; it is
  the geometric quantity the other two approximate. IoU keys only.

Which benchmark (``category_set=``): ``"nocs"`` (default; REAL275 / CAMERA25, ``utils/evaluation_utils.py``)
or ``"housecat6d"`` (HouseCat6D's ten classes as ``utils/housecat6d_eval_utils.py`` scores them: bottle, can,
glass symmetric, no handle rule, shifts 2, 5, 10 cm), or a :class:`agpose.geometry.CategorySet`; see
:mod:`agpose.metrics.categories`.

Keys of the returned dict are ``"{name}/{metric}"`` with name a category of the set (NOCS: bottle, bowl, camera,
can, laptop, mug; HouseCat6D: box, bottle, can, cup, remote, teapot, cutlery, glass, shoe, tube) or mean, and
metric in IoU10, IoU25, IoU50, IoU75, 5deg2cm, 5deg5cm, 10deg2cm, 10deg5cm, 5deg, 10deg, 2cm, 5cm (HouseCat6D
adds 5deg10cm, 10deg10cm, 10cm); values are fractions, NaN where the reference gives NaN (a class predicted but
absent from the GT).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torchmetrics import Metric

from agpose.geometry import CategorySet
from agpose.metrics.boxes import IouMethod, check_iou_method
from agpose.metrics.categories import CategorySetLike, resolve_category_set
from agpose.metrics.evaluate import as_array, flatten_results, shaped
from agpose.metrics.functional import (
    DEGREE_THRESHOLDS,
    IOU_THRESHOLDS,
    NOCSEvaluation,
    nocs_evaluate,
    to_flat_dict,
)

__all__ = [
    "NOCSPoseMAP",
    "curve_rows",
    "FINE_IOU_THRESHOLDS",
    "FINE_DEGREE_THRESHOLDS",
    "FINE_SHIFT_THRESHOLDS",
]

#: The fine grids of the NOCS curves: IoU 0.00..1.00 step 0.01, 0..60 degrees step 1, 0..15 cm step 0.5
#: (the evaluator appends 360 degrees and 100 cm).
FINE_IOU_THRESHOLDS: tuple[float, ...] = tuple(round(0.01 * i, 2) for i in range(101))
FINE_DEGREE_THRESHOLDS: tuple[float, ...] = tuple(float(d) for d in range(61))
FINE_SHIFT_THRESHOLDS: tuple[float, ...] = tuple(0.5 * i for i in range(31))

# --------------------------------------------------------------------------------------------------
# The Metric
# --------------------------------------------------------------------------------------------------

# Packed row layouts (float64; float32 inputs round-trip exactly and are restored in compute).
_G_IMG, _G_CLS, _G_HV, _G_F32 = 0, 1, 2, 3
_P_IMG, _P_CLS, _P_SCORE, _P_F32 = 0, 1, 2, 3
_RT, _SC = slice(4, 20), slice(20, 23)
_ROW = 23


def _rank() -> int:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank()
    return 0


def _stack_rows(state: list[torch.Tensor] | torch.Tensor) -> NDArray[np.float64]:
    """A row state (a list of ``(n, 23)`` blocks, or one Tensor after a DDP sync) as float64 ``(N, 23)``."""
    parts = [state] if isinstance(state, torch.Tensor) else [s for s in state if s.numel()]
    if not parts:
        return np.zeros((0, _ROW))
    rows: NDArray[np.float64] = torch.cat([s.reshape(-1, _ROW) for s in parts]).double().cpu().numpy()
    return rows


def _restore_dtype(rows: NDArray[np.float64], flag_col: int, cols: int | slice) -> NDArray[np.floating]:
    """Columns ``cols`` of packed rows ``(N, 23)``, as float32 when every row's ``flag_col`` says so."""
    f32 = len(rows) > 0 and bool(np.all(rows[:, flag_col] == 1))
    values = rows[:, cols]
    return values.astype(np.float32) if f32 else values


def _pose_from(d: Mapping[str, Any], side: str, n: int, image: str) -> tuple[NDArray[Any], NDArray[Any]]:
    """RTs ``(n, 4, 4)`` and unit scales ``(n, 3)`` from ``RTs`` + ``scales``, or ``R`` + ``t`` + (``s`` +
    ``scales`` | ``sizes``)."""
    if "RTs" in d:
        RT = as_array(d["RTs"])
        if "scales" not in d:
            raise ValueError(f"{image}: {side} has RTs but no scales")
        return RT, as_array(d["scales"])
    if "R" not in d or "t" not in d:
        raise ValueError(f"{image}: {side} needs RTs + scales, or R + t + (s + scales | sizes)")
    R = shaped(as_array(d["R"]), n, (3, 3), f"{side}.R", image, f"{side}.labels")
    t = shaped(as_array(d["t"]), n, (3,), f"{side}.t", image, f"{side}.labels")
    if "sizes" in d:
        size = shaped(as_array(d["sizes"]), n, (3,), f"{side}.sizes", image, f"{side}.labels")
        s = np.linalg.norm(size, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            scales = size / s[:, None]
    else:
        if "s" not in d or "scales" not in d:
            raise ValueError(f"{image}: {side} with R + t needs s + scales, or sizes")
        s = as_array(d["s"]).reshape(-1)
        scales = as_array(d["scales"])
    dtype = np.result_type(R.dtype, np.float32)
    RT = np.zeros((n, 4, 4), dtype=dtype)
    RT[:, 3, 3] = 1
    RT[:, :3, :3] = R * np.asarray(s, dtype=dtype).reshape(-1, 1, 1)
    RT[:, :3, 3] = t
    return RT, scales


class NOCSPoseMAP(Metric):
    """NOCS pose mAP: 3D IoU and rotation/translation APs per category and mean, as the official evaluator.

    ``update(preds, target)`` takes one image (two dicts) or several (two lists of dicts). Tensors or arrays:

    * ``preds``: ``labels`` (P,) 0-based category ids of the category set (NOCS: bottle, bowl, camera, can,
      laptop, mug; HouseCat6D: box ... tube), ``scores`` (P,),
      the pose as ``RTs`` (P,4,4) ``[s*R | t]`` with ``scales`` (P,3) unit-norm extents, or as ``R`` (P,3,3),
      ``t`` (P,3) metres and either ``s`` (P,) + ``scales`` or ``sizes`` (P,3) metric extents (then
      s = ||sizes||, as AG-Pose builds its results).
    * ``target``: the same pose fields, ``labels`` (G,), and optional ``handle_visibility`` (G,) (default 1;
      only NOCS mugs use it).

    ``update(results)`` (without a target) takes NOCS result dicts instead (1-based ids, see
    :func:`evaluate_results`).
    ``compute()`` returns the dict of :func:`evaluate_results` (same keys, Python floats); :meth:`compute_curves`
    the AP arrays over the fine threshold grids. Every state is a list of per-object rows with
    ``dist_reduce_fx="cat"``; each row carries (rank, image) so that the matching stays per image under DDP,
    and the images are evaluated rank by rank in update order (a split of the images over ranks in order gives
    exactly the single-process numbers). Predictions kept in float32 (as AG-Pose writes them) are evaluated
    with the reference's float32 arithmetic.

    Args:
        iou: ``"nocs"`` (default; the legacy IoU of the paper tables, with pose metrics), ``"catre"`` (CATRE's
            corrected axis-aligned IoU) or ``"exact"`` (oriented-box intersection); the last two give IoU keys
            only. See :mod:`agpose.metrics.nocs` for which published numbers each is comparable with.
        category_set: ``"nocs"`` (default) or ``"housecat6d"`` (or a :class:`agpose.geometry.CategorySet`): the
            classes, symmetric classes, handle rule and default shift grid of the benchmark; the keys of
            ``compute()`` name its categories (:func:`curve_rows` names the rows of :meth:`compute_curves`).

    Example:
        >>> import torch
        >>> RT = torch.eye(4); RT[:3, :3] *= 0.2; RT[2, 3] = 1.0
        >>> obj = dict(labels=torch.tensor([2]), RTs=RT[None], scales=torch.full((1, 3), 3 ** -0.5))
        >>> metric = NOCSPoseMAP()
        >>> metric.update(dict(obj, scores=torch.tensor([0.9])), obj)
        >>> metric.compute()["camera/5deg2cm"]
        1.0
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    # Per-update float64 row blocks (see _append); a DDP sync may leave one concatenated Tensor (_stack_rows).
    gt_rows: list[torch.Tensor]
    pred_rows: list[torch.Tensor]

    def __init__(self, iou: str = "nocs", category_set: CategorySetLike = "nocs", **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.iou: IouMethod = check_iou_method(iou)
        self.category_set: CategorySet = resolve_category_set(category_set)
        self.add_state("gt_rows", default=[], dist_reduce_fx="cat")
        self.add_state("pred_rows", default=[], dist_reduce_fx="cat")
        self._images_seen = 0

    def update(
        self,
        preds: Mapping[str, Any] | Sequence[Mapping[str, Any]],
        target: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
    ) -> None:
        """Add images: ``preds`` / ``target`` dicts (or lists of them), or NOCS result dicts alone (no target)."""
        if target is None:
            results = [preds] if isinstance(preds, Mapping) else list(preds)
            self._append(results, class_base=1, names=None)
            return
        if isinstance(preds, Mapping):
            preds = [preds]
        if isinstance(target, Mapping):
            target = [target]
        if len(preds) != len(target):
            raise ValueError(f"preds has {len(preds)} images but target has {len(target)} (mismatched lengths)")
        results = []
        for k, (p, g) in enumerate(zip(preds, target)):
            image = f"image {self._images_seen + k}"
            for side, d, need in (("preds", p, ("labels", "scores")), ("target", g, ("labels",))):
                if not isinstance(d, Mapping):
                    raise ValueError(f"{image}: {side} must be a dict, got {type(d).__name__}")
                for key in need:
                    if key not in d:
                        raise ValueError(f"{image}: {side} has no {key}")
            gl = as_array(g["labels"]).reshape(-1)
            pl = as_array(p["labels"]).reshape(-1)
            gRT, gsc = _pose_from(g, "target", len(gl), image)
            pRT, psc = _pose_from(p, "preds", len(pl), image)
            hv = g.get("handle_visibility")
            results.append(
                dict(
                    gt_class_ids=gl,
                    gt_RTs=gRT,
                    gt_scales=gsc,
                    gt_handle_visibility=None if hv is None else as_array(hv),
                    pred_class_ids=pl,
                    pred_RTs=pRT,
                    pred_scales=psc,
                    pred_scores=as_array(p["scores"]),
                )
            )
        names = {
            "gt_class_ids": "target.labels",
            "gt_RTs": "target.RTs",
            "gt_scales": "target.scales",
            "gt_handle_visibility": "target.handle_visibility",
            "pred_class_ids": "preds.labels",
            "pred_RTs": "preds.RTs",
            "pred_scales": "preds.scales",
            "pred_scores": "preds.scores",
        }
        self._append(results, class_base=0, names=names)

    def _append(self, results: Sequence[Mapping[str, Any]], class_base: int, names: Mapping[str, str] | None) -> None:
        """Check and flatten ``results`` and add their rows, tagged with (rank, image), to the states."""
        flat = flatten_results(
            results, first_index=self._images_seen, class_base=class_base, names=names, category_set=self.category_set
        )
        image_id = (_rank() << 32) + self._images_seen
        self._images_seen += len(results)
        G, P = len(flat["gt_class_ids"]), len(flat["pred_class_ids"])
        g = np.zeros((G, _ROW))
        g[:, _G_IMG] = image_id + flat["gt_image"]
        g[:, _G_CLS] = flat["gt_class_ids"]
        g[:, _G_HV] = flat["gt_handle_visibility"]
        g[:, _G_F32] = flat["gt_RTs"].dtype == np.float32 and flat["gt_scales"].dtype == np.float32
        g[:, _RT] = flat["gt_RTs"].reshape(G, 16)
        g[:, _SC] = flat["gt_scales"]
        p = np.zeros((P, _ROW))
        p[:, _P_IMG] = image_id + flat["pred_image"]
        p[:, _P_CLS] = flat["pred_class_ids"]
        p[:, _P_SCORE] = flat["pred_scores"]
        p[:, _P_F32] = (
            flat["pred_RTs"].dtype == np.float32
            and flat["pred_scales"].dtype == np.float32
            and flat["pred_scores"].dtype == np.float32
        )
        p[:, _RT] = flat["pred_RTs"].reshape(P, 16)
        p[:, _SC] = flat["pred_scales"]
        self.gt_rows.append(torch.as_tensor(g, device=self.device))
        self.pred_rows.append(torch.as_tensor(p, device=self.device))

    def _evaluate(
        self,
        iou_thresholds: Sequence[float] = IOU_THRESHOLDS,
        degree_thresholds: Sequence[float] = DEGREE_THRESHOLDS,
        shift_thresholds: Sequence[float] | None = None,
    ) -> NOCSEvaluation:
        """:func:`nocs_evaluate` of every row added so far (synced first where torchmetrics syncs)."""
        g, p = _stack_rows(self.gt_rows), _stack_rows(self.pred_rows)
        return nocs_evaluate(
            gt_image=g[:, _G_IMG].astype(np.int64),
            gt_class_ids=g[:, _G_CLS].astype(np.int64),
            gt_RTs=_restore_dtype(g, _G_F32, _RT).reshape(-1, 4, 4),
            gt_scales=_restore_dtype(g, _G_F32, _SC),
            gt_handle_visibility=g[:, _G_HV].astype(np.int64),
            pred_image=p[:, _P_IMG].astype(np.int64),
            pred_class_ids=p[:, _P_CLS].astype(np.int64),
            pred_RTs=_restore_dtype(p, _P_F32, _RT).reshape(-1, 4, 4),
            pred_scales=_restore_dtype(p, _P_F32, _SC),
            pred_scores=_restore_dtype(p, _P_F32, _P_SCORE),
            iou=self.iou,
            category_set=self.category_set,
            iou_thresholds=iou_thresholds,
            degree_thresholds=degree_thresholds,
            shift_thresholds=shift_thresholds,
        )

    def compute(self) -> dict[str, float]:
        return to_flat_dict(self._evaluate())

    def compute_curves(
        self,
        iou_thresholds: Sequence[float] = FINE_IOU_THRESHOLDS,
        degree_thresholds: Sequence[float] = FINE_DEGREE_THRESHOLDS,
        shift_thresholds: Sequence[float] = FINE_SHIFT_THRESHOLDS,
    ) -> dict[str, torch.Tensor]:
        """AP curves over threshold grids (default: the NOCS fine grids), synced across processes.

        Returns ``iou_thresholds`` (T,), ``iou_ap`` (n+1, T), and for ``iou="nocs"`` ``degree_thresholds`` (D+1,),
        ``shift_thresholds`` (S+1,) (with the appended 360 / 100) and ``pose_ap`` (n+1, D+1, S+1); rows are the n
        categories of the category set then the mean (:func:`curve_rows`).
        """
        with self.sync_context(
            dist_sync_fn=self.dist_sync_fn, should_sync=self._to_sync, should_unsync=self._should_unsync
        ):
            ev = self._evaluate(
                iou_thresholds=iou_thresholds, degree_thresholds=degree_thresholds, shift_thresholds=shift_thresholds
            )
        out = {"iou_thresholds": torch.as_tensor(ev.iou_thresholds), "iou_ap": torch.as_tensor(ev.iou_aps[1:])}
        if ev.pose_aps is not None:
            out.update(
                degree_thresholds=torch.as_tensor(ev.degree_thresholds),
                shift_thresholds=torch.as_tensor(ev.shift_thresholds),
                pose_ap=torch.as_tensor(ev.pose_aps[1:]),
            )
        return out

    def reset(self) -> None:
        super().reset()
        self._images_seen = 0


def curve_rows(category_set: CategorySetLike = "nocs") -> tuple[str, ...]:
    """Row names of :meth:`NOCSPoseMAP.compute_curves` outputs: the set's categories, then ``mean``."""
    return tuple(resolve_category_set(category_set).categories) + ("mean",)
