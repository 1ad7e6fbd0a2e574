"""Per-image results in the NOCS / AG-Pose pickle form: one ``results_*.pkl`` dict per image.

The keys are those AG-Pose's ``test_func`` writes (``utils/solver.py``): ``gt_class_ids``, ``gt_bboxes``,
``gt_RTs``, ``gt_scales``, ``gt_handle_visibility``, ``pred_class_ids``, ``pred_bboxes``, ``pred_scores``,
``pred_RTs``, ``pred_scales`` (numpy arrays, 1-based class ids). The official ``evaluate(path)`` reads
``results*.pkl`` in sorted file-name order, so :func:`save_results` zero-pads its names to keep list order,
and writes placeholder 2D boxes when none are given (the official evaluator asserts that no ``pred_bboxes`` row
is all zeros; the boxes are otherwise unused).

:func:`load_results` reads such a folder (ours or a peer's); :func:`housecat6d_result_files` lists the pickles of
the released HouseCat6D test (``DIR/test_scene1..5/*.pkl``) in the order its ``evaluate_housecat`` reads them.
Pickles can run code when loaded; by default a restricted unpickler accepts only numpy arrays, numpy scalars and
plain containers.
"""

from __future__ import annotations

import pickle
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agpose.metrics.evaluate import GT_KEYS, PRED_KEYS

#: The keys the evaluation needs in every per-image result (``gt_handle_visibility`` defaults to ones).
REQUIRED_KEYS = GT_KEYS + PRED_KEYS

__all__ = [
    "HOUSECAT6D_TEST_SCENES",
    "RESULT_KEYS",
    "housecat6d_result_files",
    "save_results",
    "write_result",
    "load_results",
    "read_result",
]

#: The scene folders that the released ``evaluate_housecat`` reads.
HOUSECAT6D_TEST_SCENES: tuple[str, ...] = tuple(f"test_scene{i}" for i in range(1, 6))

#: Keys of one image's results, as the official code writes them.
RESULT_KEYS: tuple[str, ...] = (
    "gt_class_ids",
    "gt_bboxes",
    "gt_RTs",
    "gt_scales",
    "gt_handle_visibility",
    "pred_class_ids",
    "pred_bboxes",
    "pred_scores",
    "pred_RTs",
    "pred_scales",
)

_ALLOWED = {
    "numpy": {"ndarray", "dtype"},
    "numpy.core.multiarray": {"_reconstruct", "scalar"},
    "numpy._core.multiarray": {"_reconstruct", "scalar"},
    "numpy.core.numeric": {"_frombuffer"},
    "numpy._core.numeric": {"_frombuffer"},
    "collections": {"OrderedDict"},
    "builtins": {"dict", "list", "tuple", "set", "frozenset", "int", "float", "bool", "str", "bytes", "complex"},
}


class _SafeUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if name in _ALLOWED.get(module, ()) or (module.startswith(("numpy.dtypes", "numpy._core.dtypes"))):
            return super().find_class(module, name)
        raise pickle.UnpicklingError(
            f"refusing to load {module}.{name} from a results pickle "
            "(if you trust the file: trusted=True, or --trusted on the command line)"
        )


def _to_numpy(v: Any) -> np.ndarray:
    if hasattr(v, "detach"):  # torch tensor
        v = v.detach().cpu().numpy()
    return np.asarray(v)


def _normalise(result: Mapping[str, Any]) -> dict[str, np.ndarray]:
    out = {k: _to_numpy(v) for k, v in result.items()}
    for k in ("gt_class_ids", "gt_RTs", "gt_scales", "pred_class_ids", "pred_RTs", "pred_scales", "pred_scores"):
        if k not in out:
            raise ValueError(f"result has no {k}")
    g, p = len(out["gt_class_ids"]), len(out["pred_class_ids"])
    out.setdefault("gt_handle_visibility", np.ones(g, dtype=np.int64))
    out.setdefault("gt_bboxes", np.zeros((g, 4), dtype=np.int32))
    out.setdefault("pred_bboxes", np.tile(np.array([0, 0, 1, 1], dtype=np.int32), (p, 1)))
    return out


def write_result(path: str | Path, result: Mapping[str, Any]) -> Path:
    """Write one image's result dict (arrays or tensors) as a NOCS results pickle."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump(_normalise(result), f, protocol=pickle.HIGHEST_PROTOCOL)
    return path


def save_results(
    directory: str | Path, results: Sequence[Mapping[str, Any]], names: Iterable[str] | None = None
) -> list[Path]:
    """Write ``results_<name>.pkl`` per image into ``directory`` (names default to zero-padded indices).

    The official evaluator (and :func:`load_results`) read the files in sorted name order; with explicit
    ``names`` (e.g. ``"scene_1_0000"``) that order is theirs.
    """
    directory = Path(directory)
    names = list(names) if names is not None else [f"{i:06d}" for i in range(len(results))]
    if len(names) != len(results):
        raise ValueError(f"{len(names)} names for {len(results)} results")
    return [write_result(directory / f"results_{n}.pkl", r) for n, r in zip(names, results)]


def read_result(path: str | Path, trusted: bool = False) -> Any:
    """Load one results pickle (a dict, or a list of dicts as some tools write)."""
    with open(path, "rb") as f:
        try:
            return pickle.load(f) if trusted else _SafeUnpickler(f).load()
        except pickle.UnpicklingError as err:
            if "refusing" in str(err):  # the restricted unpickler's own refusal names the type and the fix
                raise pickle.UnpicklingError(f"{path}: {err}") from None
            raise ValueError(
                f"{path}: not a readable pickle ({err}); re-write it, or remove it from the folder"
            ) from None
        except (EOFError, ValueError, TypeError, AttributeError, IndexError) as err:
            raise ValueError(
                f"{path}: not a readable pickle ({type(err).__name__}: {err}; truncated?); re-write it, or remove "
                "it from the folder"
            ) from None


def load_results(source: str | Path | Sequence[str | Path], trusted: bool = False) -> list[dict[str, np.ndarray]]:
    """Read ``results*.pkl`` of a folder in sorted path order (or the given files), as ``evaluate()`` does.

    A file holding a list contributes all its dicts; a missing ``gt_handle_visibility`` becomes ones.
    """
    if isinstance(source, (str, Path)) and Path(source).is_dir():
        files = sorted(str(p) for p in Path(source).glob("results*.pkl"))
        if not files:
            raise FileNotFoundError(f"no results*.pkl in {source}")
    elif isinstance(source, (str, Path)):
        files = [str(source)]
    else:
        files = [str(p) for p in source]
    out: list[dict[str, np.ndarray]] = []
    for fn in files:
        obj = read_result(fn, trusted=trusted)
        items = obj if isinstance(obj, list) else [obj]
        for item in items:
            if not isinstance(item, Mapping):
                raise ValueError(f"{fn}: expected a dict or a list of dicts, got {type(item).__name__}")
            item = dict(item)
            missing = [k for k in REQUIRED_KEYS if k not in item]
            if missing:
                raise ValueError(
                    f"{fn}: not a NOCS result, it lacks {', '.join(missing)}; each results*.pkl holds the "
                    f"per-image dict of the NOCS / AG-Pose test scripts ({', '.join(REQUIRED_KEYS)}, ...): "
                    "convert the other tool's output to it (README, 'The NOCS metric')"
                )
            if "gt_handle_visibility" not in item:
                item["gt_handle_visibility"] = np.ones_like(np.asarray(item["gt_class_ids"]))
            out.append(item)
    return out


def housecat6d_result_files(directory: str | Path) -> list[Path]:
    """The pickles of the released HouseCat6D test in ``directory``, as ``evaluate_housecat`` lists them:
    ``test_scene1..5/*.pkl`` (its ``test_func`` names them after the frame, ``000000.pkl``), sorted by full path.
    Empty when there are none. Give the list to :func:`load_results`."""
    files = [p for scene in HOUSECAT6D_TEST_SCENES for p in Path(directory, scene).glob("*.pkl")]
    return [Path(f) for f in sorted(str(p) for p in files)]
