"""``python -m agpose.metrics``: the folders it finds (a run's results/test), its footnote, its errors."""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from agpose.metrics import evaluate_results, save_results
from agpose.metrics.__main__ import main
from test_metrics_reference import OWN, load_inputs

LEGACY_NOTE = "IoU = nocs: the legacy NOCS / AG-Pose 3D IoU of the paper tables (lenient"


def metrics_cli(*args: str | Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agpose.metrics", *map(str, args)], capture_output=True, text=True)


def test_results_folder_of_a_run_scores_test(tmp_path: Path) -> None:
    """Training writes RUN/results/{test,val}/results_*.pkl: given RUN/results, test/ is scored and val/ named."""
    res = load_inputs(OWN / "medium")
    save_results(tmp_path / "results" / "test", res)
    save_results(tmp_path / "results" / "val", load_inputs(OWN / "single_image"))
    proc = metrics_cli(tmp_path / "results")
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert f"scoring {tmp_path / 'results' / 'test'}" in out
    assert f"{tmp_path / 'results' / 'val'} has results too" in out
    assert f"{len(res)} images, IoU = nocs" in out
    assert f"{100 * evaluate_results(res)['mean/IoU50']:.1f}" in out
    assert LEGACY_NOTE in out and "--iou catre" in out


def test_run_folder_and_val_only(tmp_path: Path, capsys) -> None:
    save_results(tmp_path / "results" / "val", load_inputs(OWN / "single_image"))
    assert main([str(tmp_path)]) == 0  # RUN: its results/val (there is no results/test)
    out = capsys.readouterr().out
    assert f"scoring {tmp_path / 'results' / 'val'}" in out and "has results too" not in out
    assert "1 images, IoU = nocs" in out


def test_footnote_names_the_iou(tmp_path: Path, capsys) -> None:
    save_results(tmp_path, load_inputs(OWN / "single_image"))
    assert main([str(tmp_path), "--iou", "catre"]) == 0
    out = capsys.readouterr().out
    assert "IoU = catre: CATRE's corrected IoU" in out and LEGACY_NOTE not in out and "scoring" not in out
    assert main([str(tmp_path), "--iou", "all"]) == 0
    out = capsys.readouterr().out
    assert all(f"IoU = {m}:" in out for m in ("nocs", "catre", "exact")) and LEGACY_NOTE in out


def test_no_results_is_an_error_on_stderr(tmp_path: Path) -> None:
    (tmp_path / "results" / "other").mkdir(parents=True)
    proc = metrics_cli(tmp_path / "results")
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.startswith("error: ") and len(proc.stderr.strip().splitlines()) == 1
    assert f"no results*.pkl in {tmp_path / 'results'}" in proc.stderr
    assert "its subfolders: other" in proc.stderr and "RUN/results/test/" in proc.stderr


@pytest.mark.parametrize("case", ["missing", "unreadable"])
def test_other_errors_on_stderr(case: str, tmp_path: Path, capsys) -> None:
    path = tmp_path / "missing"
    if case == "unreadable":
        path = tmp_path / "results_0.pkl"
        path.write_bytes(pickle.dumps({"gt_class_ids": 1})[:-3])  # truncated
    assert main([str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.startswith(f"error: {path}")
