"""The dict-level API of the NOCS metric: :func:`evaluate_results` scores per-image NOCS result dicts (the keys
the official ``test_func`` writes) with the official protocol, after :func:`flatten_results` has checked them
(every check names the image and the field); beside :mod:`agpose.metrics.functional` (the arrays' level) and
:class:`agpose.metrics.nocs.NOCSPoseMAP` (the torchmetrics ``Metric``, which reads its inputs with the same
checks). ``iou`` and ``category_set`` as the Metric's (:mod:`agpose.metrics.nocs`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypedDict

import numpy as np
import torch
from numpy.typing import NDArray

from agpose.metrics.boxes import check_iou_method
from agpose.metrics.categories import CategorySetLike, resolve_category_set
from agpose.metrics.functional import (
    DEGREE_THRESHOLDS,
    IOU_THRESHOLDS,
    NOCSEvaluation,
    nocs_evaluate,
    to_flat_dict,
)

__all__ = [
    "evaluate_results",
    "evaluate_results_full",
    "flatten_results",
    "as_array",
    "FlatResults",
    "GT_KEYS",
    "PRED_KEYS",
]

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


def as_array(value: Any) -> NDArray[Any]:
    if isinstance(value, torch.Tensor):
        array: NDArray[Any] = value.detach().cpu().numpy()
        return array
    return np.asarray(value)


def shaped(arr: NDArray[Any], n: int, tail: tuple[int, ...], field: str, image: str, count_field: str) -> NDArray[Any]:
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
        a = v if type(v) is np.ndarray else as_array(v)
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
        a = v if type(v) is np.ndarray else as_array(v)
        if a.shape[1:] != tail or a.ndim != 1 + len(tail) or len(a) != counts[i]:
            a = shaped(a, counts[i], tail, field, label(i), count_field)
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
