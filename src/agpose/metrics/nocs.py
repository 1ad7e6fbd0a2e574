"""NOCS pose mAP (REAL275 / CAMERA25) as a torchmetrics ``Metric``, and :func:`evaluate_results`.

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

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypedDict

import numpy as np
import torch
from numpy.typing import NDArray
from torchmetrics import Metric

from agpose.geometry import CategorySet
from agpose.metrics.boxes import IouMethod, check_iou_method
from agpose.metrics.categories import CategorySetLike, resolve_category_set
from agpose.metrics.functional import (
    DEGREE_THRESHOLDS,
    IOU_THRESHOLDS,
    NOCSEvaluation,
    nocs_evaluate,
    to_flat_dict,
)

__all__ = [
    "NOCSPoseMAP",
    "evaluate_results",
    "evaluate_results_full",
    "flatten_results",
    "FlatResults",
    "curve_rows",
    "GT_KEYS",
    "PRED_KEYS",
    "FINE_IOU_THRESHOLDS",
    "FINE_DEGREE_THRESHOLDS",
    "FINE_SHIFT_THRESHOLDS",
]

#: The fine grids of the NOCS curves: IoU 0.00..1.00 step 0.01, 0..60 degrees step 1, 0..15 cm step 0.5
#: (the evaluator appends 360 degrees and 100 cm).
FINE_IOU_THRESHOLDS: tuple[float, ...] = tuple(round(0.01 * i, 2) for i in range(101))
FINE_DEGREE_THRESHOLDS: tuple[float, ...] = tuple(float(d) for d in range(61))
FINE_SHIFT_THRESHOLDS: tuple[float, ...] = tuple(0.5 * i for i in range(31))

GT_KEYS = ("gt_class_ids", "gt_RTs", "gt_scales")
PRED_KEYS = ("pred_class_ids", "pred_RTs", "pred_scales", "pred_scores")
RIGID_ATOL = 1e-3


# --------------------------------------------------------------------------------------------------
# Input checks and flattening
# --------------------------------------------------------------------------------------------------


class FlatResults(TypedDict):
    """Per-image results flattened into rows (:func:`flatten_results`): G GT rows, P prediction rows."""

    gt_class_ids: NDArray[np.int64]  # (G,) 1-based
    gt_RTs: NDArray[np.number]  # (G, 4, 4)
    gt_scales: NDArray[np.number]  # (G, 3)
    gt_handle_visibility: NDArray[np.int64]  # (G,)
    pred_class_ids: NDArray[np.int64]  # (P,) 1-based
    pred_RTs: NDArray[np.number]  # (P, 4, 4)
    pred_scales: NDArray[np.number]  # (P, 3)
    pred_scores: NDArray[np.number]  # (P,)
    gt_image: NDArray[np.int64]  # (G,) index of the image of each row
    pred_image: NDArray[np.int64]  # (P,)


@dataclass(frozen=True)
class _Labels:
    """How error messages name the fields (``names``: key -> name) and the images (``image_label``)."""

    names: Mapping[str, str]
    image_label: str
    first_index: int

    def field(self, key: str) -> str:
        return self.names.get(key, key)

    def image(self, i: int) -> str:
        return self.image_label.format(i=i + self.first_index, local=i)


def _as_array(value: Any) -> NDArray[Any]:
    if isinstance(value, torch.Tensor):
        array: NDArray[Any] = value.detach().cpu().numpy()
        return array
    return np.asarray(value)


def _shaped(arr: NDArray[Any], n: int, tail: tuple[int, ...], field: str, image: str, count_field: str) -> NDArray[Any]:
    """``arr`` as ``(n, *tail)``, or a ValueError naming ``field``, the image and ``count_field`` (the count's source)."""
    if arr.size == 0 and n == 0:
        return arr.reshape((0,) + tail)
    if arr.ndim != 1 + len(tail) or arr.shape[1:] != tail:
        want = f"({n}, {', '.join(map(str, tail))})" if tail else f"({n},)"
        raise ValueError(f"{image}: {field} has shape {tuple(arr.shape)}, expected {want}")
    if len(arr) != n:
        raise ValueError(f"{image}: {field} has {len(arr)} rows but {count_field} has {n} (mismatched lengths)")
    return arr


def _id_column(results: Sequence[Mapping[str, Any]], key: str, labels: _Labels) -> list[NDArray[Any]]:
    """The class ids of every image, each flattened to ``(n_i,)``."""
    out = []
    for i, r in enumerate(results):
        v = r[key]
        if v is None:
            raise ValueError(f"{labels.image(i)}: {labels.field(key)} is None")
        a = v if type(v) is np.ndarray else _as_array(v)
        out.append(a.reshape(-1))
    return out


def _column(
    values: Sequence[Any],
    tail: tuple[int, ...],
    counts: Sequence[int],
    field: str,
    count_field: str,
    label: Callable[[int], str],
) -> list[NDArray[Any]]:
    """One field of every image as arrays ``(counts[i], *tail)``, shape-checked (fast path: cheap Python)."""
    out = []
    for i, v in enumerate(values):
        a = v if type(v) is np.ndarray else _as_array(v)
        if a.shape[1:] != tail or a.ndim != 1 + len(tail) or len(a) != counts[i]:
            a = _shaped(a, counts[i], tail, field, label(i), count_field)
        out.append(a)
    return out


def _check_structure(results: Sequence[Mapping[str, Any]], labels: _Labels) -> None:
    """Each result is a mapping with every required key."""
    for i, res in enumerate(results):
        if not isinstance(res, Mapping):
            raise ValueError(f"{labels.image(i)}: expected a dict of arrays, got {type(res).__name__}")
        missing = [k for k in GT_KEYS + PRED_KEYS if k not in res]
        if missing:
            raise ValueError(f"{labels.image(i)}: missing {labels.field(missing[0])}")


def _gather_columns(
    results: Sequence[Mapping[str, Any]], labels: _Labels
) -> tuple[dict[str, list[NDArray[Any]]], list[int], list[int]]:
    """The per-image arrays of every field, shape-checked, and the GT and prediction counts of each image."""
    cols = {key: _id_column(results, key, labels) for key in ("gt_class_ids", "pred_class_ids")}
    n_gt = [len(a) for a in cols["gt_class_ids"]]
    n_pred = [len(a) for a in cols["pred_class_ids"]]
    for side, counts in (("gt", n_gt), ("pred", n_pred)):
        count_field = labels.field(f"{side}_class_ids")
        for key, tail in ((f"{side}_RTs", (4, 4)), (f"{side}_scales", (3,))):
            cols[key] = _column([r[key] for r in results], tail, counts, labels.field(key), count_field, labels.image)
    visibility = [r.get("gt_handle_visibility") for r in results]
    cols["gt_handle_visibility"] = _column(
        [np.ones(n, dtype=np.int64) if v is None else v for v, n in zip(visibility, n_gt)],
        (),
        n_gt,
        labels.field("gt_handle_visibility"),
        labels.field("gt_class_ids"),
        labels.image,
    )
    cols["pred_scores"] = _column(
        [r["pred_scores"] for r in results],
        (),
        n_pred,
        labels.field("pred_scores"),
        labels.field("pred_class_ids"),
        labels.image,
    )
    return cols, n_gt, n_pred


def _check_pred_boxes(results: Sequence[Mapping[str, Any]], n_pred: list[int], labels: _Labels) -> None:
    """The optional ``pred_bboxes`` ``(P_i, 4)``: right shape, and no all-zero row (the reference asserts)."""
    with_boxes = [i for i, res in enumerate(results) if res.get("pred_bboxes") is not None]
    if not with_boxes:
        return

    def image(k: int) -> str:
        return labels.image(with_boxes[k])

    boxes = _column(
        [results[i]["pred_bboxes"] for i in with_boxes],
        (4,),
        [n_pred[i] for i in with_boxes],
        labels.field("pred_bboxes"),
        labels.field("pred_class_ids"),
        image,
    )
    allb = np.concatenate([b.reshape(-1, 4) for b in boxes])
    zero = np.flatnonzero(np.all(allb == 0, axis=1))
    if len(zero):
        counts = np.array([len(b) for b in boxes])
        k = int(np.searchsorted(np.cumsum(counts), zero[0], side="right"))
        j = int(zero[0] - (np.cumsum(counts)[k] - counts[k]))
        raise ValueError(f"{image(k)}: {labels.field('pred_bboxes')}[{j}] is all zeros (the reference asserts on it)")


def _cat(parts: list[NDArray[Any]], tail: tuple[int, ...], dtype: type[np.generic] | None = None) -> NDArray[Any]:
    """The per-image arrays of one field as rows ``(N, *tail)`` (float64 zeros, or ``dtype``, without images)."""
    if not parts:
        return np.zeros((0,) + tail, dtype=dtype or np.float64)
    out = np.concatenate(parts)
    return out if dtype is None else out.astype(dtype)


def _concatenate(cols: dict[str, list[NDArray[Any]]], n_gt: list[int], n_pred: list[int]) -> FlatResults:
    """Rows of all images, with the index of each row's image."""
    return FlatResults(
        gt_class_ids=_cat(cols["gt_class_ids"], (), np.int64),
        gt_RTs=_cat(cols["gt_RTs"], (4, 4)),
        gt_scales=_cat(cols["gt_scales"], (3,)),
        gt_handle_visibility=_cat(cols["gt_handle_visibility"], (), np.int64),
        pred_class_ids=_cat(cols["pred_class_ids"], (), np.int64),
        pred_RTs=_cat(cols["pred_RTs"], (4, 4)),
        pred_scales=_cat(cols["pred_scales"], (3,)),
        pred_scores=_cat(cols["pred_scores"], ()),
        gt_image=np.repeat(np.arange(len(n_gt)), np.asarray(n_gt, dtype=np.int64)),
        pred_image=np.repeat(np.arange(len(n_pred)), np.asarray(n_pred, dtype=np.int64)),
    )


def _first_bad(
    bad: NDArray[np.bool_],
    image_of_row: NDArray[np.int64],
    row_in_image: NDArray[np.int64],
    describe: Callable[[int, int, int], str],
) -> None:
    """A ValueError ``describe(image, row in image, row)`` for the first ``bad`` row ``(N,)``, if any."""
    if bad.any():
        r = int(np.flatnonzero(bad)[0])
        raise ValueError(describe(int(image_of_row[r]), int(row_in_image[r]), r))


def _check_transforms(
    RTs: NDArray[np.number],
    field: str,
    img: NDArray[np.int64],
    row: NDArray[np.int64],
    label: Callable[[int], str],
) -> None:
    """RTs ``(N, 4, 4)``: finite, last row exactly ``0, 0, 0, 1``, 3x3 block ``s*R`` with ``s > 0``."""
    flat = RTs.reshape(len(RTs), 16)
    _first_bad(
        ~np.isfinite(flat).all(axis=1),
        img,
        row,
        lambda i, j, r: f"{label(i)}: {field}[{j}] is not finite (NaN or inf pose)",
    )
    last = RTs[:, 3, :]
    _first_bad(
        ~np.all(last == np.array([0, 0, 0, 1], dtype=RTs.dtype), axis=1),
        img,
        row,
        lambda i, j, r: f"{label(i)}: {field}[{j}] last row is {RTs[r, 3].tolist()}, must be exactly [0, 0, 0, 1]",
    )
    M = RTs[:, :3, :3].astype(np.float64)
    gram = np.matmul(np.swapaxes(M, -1, -2), M)
    s2 = np.trace(gram, axis1=-2, axis2=-1) / 3
    with np.errstate(invalid="ignore", divide="ignore"):
        dev = np.abs(gram / s2[:, None, None] - np.eye(3)).max(axis=(-2, -1))
    bad = ~(dev <= RIGID_ATOL) | ~(np.linalg.det(M) > 0)
    _first_bad(
        bad,
        img,
        row,
        lambda i, j, r: (
            f"{label(i)}: {field}[{j}] 3x3 block is not s*R (a rotation times one positive scale): "
            f"max |M^T M / s^2 - I| = {dev[r]:.3g}, det = {np.linalg.det(M[r]):.3g}"
        ),
    )


def _check_rows(
    side: str,
    cls: NDArray[np.int64],
    RTs: NDArray[np.number],
    scales: NDArray[np.number],
    img: NDArray[np.int64],
    counts: list[int],
    classes: tuple[int, int],
    labels: _Labels,
    scores: NDArray[np.number] | None = None,
) -> None:
    """Values of the rows of one side (``gt`` or ``pred``): class ids ``(N,)`` in ``classes`` (lowest, highest),
    RTs ``(N, 4, 4)``, scales ``(N, 3)`` finite and positive, scores ``(N,)`` finite; ``img`` ``(N,)`` the image
    of each row."""
    n = np.asarray(counts, dtype=np.int64)
    row = np.arange(len(img)) - np.repeat(np.cumsum(n) - n, n)
    label = labels.image
    lo, hi = classes
    _first_bad(
        (cls < lo) | (cls > hi),
        img,
        row,
        lambda i, j, r: f"{label(i)}: {labels.field(side + '_class_ids')}[{j}] = {cls[r]} is out of range {lo}..{hi}",
    )
    _check_transforms(RTs, labels.field(f"{side}_RTs"), img, row, label)
    _first_bad(
        ~(np.isfinite(scales).all(axis=1) & (scales > 0).all(axis=1)),
        img,
        row,
        lambda i, j, r: (
            f"{label(i)}: {labels.field(side + '_scales')}[{j}] = {scales[r].tolist()} must be finite and > 0"
        ),
    )
    if scores is not None:
        _first_bad(
            ~np.isfinite(scores),
            img,
            row,
            lambda i, j, r: f"{label(i)}: {labels.field('pred_scores')}[{j}] is not finite",
        )


def flatten_results(
    results: Sequence[Mapping[str, Any]],
    *,
    first_index: int = 0,
    class_base: int = 1,
    names: Mapping[str, str] | None = None,
    image_label: str = "image {i}",
    category_set: CategorySetLike = "nocs",
) -> FlatResults:
    """Check per-image NOCS result dicts and flatten them into rows for :func:`nocs_evaluate`.

    Each dict has ``gt_class_ids`` (G,), ``gt_RTs`` (G,4,4), ``gt_scales`` (G,3), optional
    ``gt_handle_visibility`` (G,) (ones when missing, as ``evaluate()``), ``pred_class_ids`` (P,),
    ``pred_RTs`` (P,4,4), ``pred_scales`` (P,3), ``pred_scores`` (P,), optional ``pred_bboxes`` (P,4).
    Class ids are 1-based (NOCS: 1 bottle ... 6 mug; HouseCat6D, ``category_set="housecat6d"``: 1 box ... 10
    tube) unless ``class_base`` says otherwise.

    Raises:
        ValueError: naming the field and the image index, for mismatched lengths or shapes, class ids out of
            range, non-finite poses/scales/scores, a last RT row other than exactly 0,0,0,1 (where the
            reference calls ``exit()``), a 3x3 block that is not s*R with one positive scale, non-positive
            scales, or an all-zero ``pred_bboxes`` row (where the reference asserts).
    """
    labels = _Labels(dict(names or {}), image_label, first_index)
    classes = (class_base, class_base + len(resolve_category_set(category_set).categories) - 1)
    _check_structure(results, labels)
    cols, n_gt, n_pred = _gather_columns(results, labels)
    _check_pred_boxes(results, n_pred, labels)
    out = _concatenate(cols, n_gt, n_pred)
    _check_rows("gt", out["gt_class_ids"], out["gt_RTs"], out["gt_scales"], out["gt_image"], n_gt, classes, labels)
    out["gt_class_ids"] = out["gt_class_ids"] - class_base + 1
    pred_rows = out["pred_class_ids"], out["pred_RTs"], out["pred_scales"], out["pred_image"]
    _check_rows("pred", *pred_rows, n_pred, classes, labels, scores=out["pred_scores"])
    out["pred_class_ids"] = out["pred_class_ids"] - class_base + 1
    return out


# --------------------------------------------------------------------------------------------------
# Functional entry points
# --------------------------------------------------------------------------------------------------


def evaluate_results_full(
    results: Sequence[Mapping[str, Any]],
    iou: str = "nocs",
    *,
    category_set: CategorySetLike = "nocs",
    iou_thresholds: Sequence[float] = IOU_THRESHOLDS,
    degree_thresholds: Sequence[float] = DEGREE_THRESHOLDS,
    shift_thresholds: Sequence[float] | None = None,
    details: bool = False,
) -> NOCSEvaluation:
    """:func:`evaluate_results` with the raw AP arrays (any threshold grids, e.g. the fine ``FINE_*`` ones;
    ``shift_thresholds`` None is the benchmark's grid)."""
    method = check_iou_method(iou)
    cs = resolve_category_set(category_set)
    flat = flatten_results(results, category_set=cs)
    return nocs_evaluate(
        **flat,
        iou=method,
        category_set=cs,
        iou_thresholds=iou_thresholds,
        degree_thresholds=degree_thresholds,
        shift_thresholds=shift_thresholds,
        details=details,
    )


def evaluate_results(
    results: Sequence[Mapping[str, Any]], iou: str = "nocs", *, category_set: CategorySetLike = "nocs"
) -> dict[str, float]:
    """Score per-image NOCS result dicts (the keys the official ``test_func`` writes) with the official protocol.

    Args:
        results: one dict per image, in evaluation order, with numpy arrays ``gt_class_ids``, ``gt_RTs``,
            ``gt_scales``, ``gt_handle_visibility``, ``pred_class_ids``, ``pred_RTs``, ``pred_scales``,
            ``pred_scores`` (class ids 1-based). See :func:`flatten_results` for the checks.
        iou: ``"nocs"`` (legacy, the paper tables), ``"catre"`` or ``"exact"`` (IoU keys only); see the module
            docstring.
        category_set: ``"nocs"`` (default) or ``"housecat6d"`` (its ten classes, as ``evaluate_housecat``
            scores them; ``gt_handle_visibility`` is then ignored), or a :class:`agpose.geometry.CategorySet`.
    Returns:
        ``{"{name}/{metric}": fraction}``; e.g. ``out["mean/10deg5cm"]``.

    Example:
        >>> import numpy as np
        >>> RT = np.eye(4); RT[:3, :3] *= 0.2; RT[2, 3] = 1.0
        >>> img = dict(gt_class_ids=np.array([3]), gt_RTs=RT[None], gt_scales=np.full((1, 3), 3 ** -0.5),
        ...            gt_handle_visibility=np.ones(1), pred_class_ids=np.array([3]),
        ...            pred_RTs=RT[None].astype(np.float32), pred_scales=np.full((1, 3), 3 ** -0.5, np.float32),
        ...            pred_scores=np.array([0.9], np.float32))
        >>> evaluate_results([img])["camera/IoU75"]
        1.0
    """
    return to_flat_dict(evaluate_results_full(results, iou, category_set=category_set))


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
        RT = _as_array(d["RTs"])
        if "scales" not in d:
            raise ValueError(f"{image}: {side} has RTs but no scales")
        return RT, _as_array(d["scales"])
    if "R" not in d or "t" not in d:
        raise ValueError(f"{image}: {side} needs RTs + scales, or R + t + (s + scales | sizes)")
    R = _shaped(_as_array(d["R"]), n, (3, 3), f"{side}.R", image, f"{side}.labels")
    t = _shaped(_as_array(d["t"]), n, (3,), f"{side}.t", image, f"{side}.labels")
    if "sizes" in d:
        size = _shaped(_as_array(d["sizes"]), n, (3,), f"{side}.sizes", image, f"{side}.labels")
        s = np.linalg.norm(size, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            scales = size / s[:, None]
    else:
        if "s" not in d or "scales" not in d:
            raise ValueError(f"{image}: {side} with R + t needs s + scales, or sizes")
        s = _as_array(d["s"]).reshape(-1)
        scales = _as_array(d["scales"])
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
            gl = _as_array(g["labels"]).reshape(-1)
            pl = _as_array(p["labels"]).reshape(-1)
            gRT, gsc = _pose_from(g, "target", len(gl), image)
            pRT, psc = _pose_from(p, "preds", len(pl), image)
            hv = g.get("handle_visibility")
            results.append(
                dict(
                    gt_class_ids=gl,
                    gt_RTs=gRT,
                    gt_scales=gsc,
                    gt_handle_visibility=None if hv is None else _as_array(hv),
                    pred_class_ids=pl,
                    pred_RTs=pRT,
                    pred_scales=psc,
                    pred_scores=_as_array(p["scores"]),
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
