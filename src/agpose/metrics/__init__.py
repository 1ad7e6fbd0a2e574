"""Evaluation metrics: the NOCS pose mAP (REAL275 / CAMERA25) and its results files.

``NOCSPoseMAP`` (torchmetrics) and ``evaluate_results`` (per-image NOCS result dicts) give the same flat dict
``{"{category|mean}/{metric}": fraction}``; ``save_results`` / ``load_results`` write and read the official
``results_*.pkl`` form; ``python -m agpose.metrics DIR`` scores a folder of them.
"""

from agpose.metrics.evaluate import evaluate_results, evaluate_results_full, flatten_results
from agpose.metrics.nocs import NOCSPoseMAP
from agpose.metrics.results import load_results, read_result, save_results, write_result

__all__ = [
    "NOCSPoseMAP",
    "evaluate_results",
    "evaluate_results_full",
    "flatten_results",
    "load_results",
    "read_result",
    "save_results",
    "write_result",
]
