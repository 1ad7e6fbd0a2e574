"""NOCS results pickles (write / read, the official key set), the CLI, and the docstring examples."""

from __future__ import annotations

import doctest
import json
import pickle
import subprocess
import sys

import numpy as np
import pytest

import agpose.metrics.nocs
from agpose.metrics import evaluate_results, load_results, save_results
from agpose.metrics.__main__ import main
from agpose.metrics.results import RESULT_KEYS
from test_metrics_reference import OWN, load_inputs


def test_roundtrip_and_keys(tmp_path) -> None:
    res = load_inputs(OWN / "edges")
    for r in res:
        r.pop("pred_bboxes")
    paths = save_results(tmp_path, res)
    assert [p.name for p in paths][:2] == ["results_000000.pkl", "results_000001.pkl"]
    back = load_results(tmp_path)
    assert len(back) == len(res)
    for a, b in zip(res, back):
        assert set(b) == set(RESULT_KEYS)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
            assert a[k].dtype == b[k].dtype
        assert len(b["pred_bboxes"]) == len(b["pred_class_ids"]) and not np.any(np.all(b["pred_bboxes"] == 0, axis=1))
    assert evaluate_results(back) == pytest.approx(evaluate_results(res), nan_ok=True)


def test_peer_folder_list_pickle_and_missing_visibility(tmp_path) -> None:
    res = load_inputs(OWN / "single_image")
    r = dict(res[0])
    r.pop("gt_handle_visibility")
    with open(tmp_path / "results_a.pkl", "wb") as f:
        pickle.dump([r, r], f)  # a list of dicts in one file
    (tmp_path / "other.pkl").write_bytes(b"ignored: not results*.pkl")
    back = load_results(tmp_path)
    assert len(back) == 2 and np.all(back[0]["gt_handle_visibility"] == 1)


def test_unsafe_pickle_refused(tmp_path) -> None:
    class Evil:
        def __reduce__(self):
            return (print, ("owned",))

    with open(tmp_path / "results_x.pkl", "wb") as f:
        pickle.dump({"gt_class_ids": Evil()}, f)
    with pytest.raises(pickle.UnpicklingError, match="refusing"):
        load_results(tmp_path)


def test_cli(tmp_path, capsys) -> None:
    res = load_inputs(OWN / "medium")
    save_results(tmp_path / "run", res)
    assert main([str(tmp_path / "run"), "--json", str(tmp_path / "m.json")]) == 0
    text = capsys.readouterr().out
    want = evaluate_results(res)
    assert "mean" in text and "10deg5cm" in text and f"{100 * want['mean/10deg5cm']:.1f}" in text
    saved = json.loads((tmp_path / "m.json").read_text())
    assert saved == pytest.approx(want)
    assert main([str(tmp_path / "run"), "--iou", "all", "--json", str(tmp_path / "all.json")]) == 0
    both = json.loads((tmp_path / "all.json").read_text())
    assert set(both) == {"nocs", "catre", "exact"} and "mean/5deg2cm" not in both["catre"]
    assert main([str(tmp_path / "missing")]) == 2


def test_cli_module_entry(tmp_path) -> None:
    save_results(tmp_path, load_inputs(OWN / "single_image"))
    out = subprocess.run(
        [sys.executable, "-m", "agpose.metrics", str(tmp_path), "--iou", "catre"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "IoU50" in out and "mug" in out


def test_docstring_examples() -> None:
    failed, _ = doctest.testmod(agpose.metrics.nocs, raise_on_error=False)
    assert failed == 0
