"""``python benchmarks/gpu.py --dry-run``: the GPU benchmark's code on the CPU at tiny sizes, so that the script
works the first time a GPU appears (issue 26)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from script_modules import load_script

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "gpu.py"


@pytest.mark.slow
def test_the_dry_run_measures_every_part(tmp_path: Path) -> None:
    """Every part runs and reports its rows: the training settings of both released experiments and the paper
    preset, the point operations inside the step, the loader, inference and the short run's loss curve."""
    out = tmp_path / "report"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--dry-run", "--out", str(out)], capture_output=True, text=True, cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    parts = {p["part"]: p for p in report["parts"]}
    assert list(parts) == ["machine", "train_official", "train_paper", "point_ops", "data_loader", "inference",
                           "run_200_steps"]  # fmt: skip
    assert all(p["status"] == "ok" for p in parts.values()), {k: p["status"] for k, p in parts.items()}
    rows = {(r["experiment"], r["setting"]): r for r in parts["train_official"]["rows"]}
    settings = ["float32", "tf32", "bf16-mixed", "bf16-mixed+compile"]
    assert set(rows) == {(e, s) for e in ("official_resnet", "official_dino") for s in settings}
    for row in rows.values():
        assert (
            row["step_s"] > 0
            and row["memory_gib"] > 0
            and row["recipe_120k_h"] == pytest.approx(row["step_s"] * 120_000 / 3600)
        )
    assert {r["setting"] for r in parts["train_paper"]["rows"]} == {"float32", "tf32", "bf16-mixed"}
    ops = {r["op"]: r for r in parts["point_ops"]["rows"]}
    assert set(ops) == {"farthest_point_sample", "ball_query_multi", "three_nn", "knn"}
    assert all(0 < r["share_of_step"] < 1 and r["calls_per_step"] >= 1 for r in ops.values())
    assert parts["data_loader"]["rows"][0]["samples_per_s"] > 0
    assert parts["inference"]["rows"][0]["frames_per_s"] > 0
    run = parts["run_200_steps"]["rows"][0]
    assert run["steps"] == 4 and len(parts["run_200_steps"]["curve"]) >= 4
    text = (out / "report.md").read_text()
    assert text in proc.stdout  # what it prints is what it writes
    for part in parts:
        assert f"## {part}: ok" in text and f"## {part}: ok" in proc.stdout


def test_without_a_gpu_it_says_to_use_the_dry_run(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, str(SCRIPT)], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2 and "error: no CUDA GPU visible" in proc.stderr and "--dry-run" in proc.stderr


def test_a_report_is_never_written_over(tmp_path: Path) -> None:
    (tmp_path / "kept.txt").write_text("a user's file")
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--dry-run", "--out", str(tmp_path)], capture_output=True, text=True
    )
    assert proc.returncode == 2 and "is not empty" in proc.stderr
    assert (tmp_path / "kept.txt").read_text() == "a user's file"


def test_a_part_that_hangs_is_stopped_at_its_limit_and_the_next_part_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The timeout path of the benchmark's child: a part past its limit is interrupted (SIGALRM), reported as
    timed out with the rows it had finished, and the parts after it run."""
    import time

    gpu = load_script(SCRIPT, "agpose_benchmark_gpu")

    def part_hang(ctx: dict) -> dict:
        ctx["rows"].append({"setting": "first", "step_s": 0.1})  # a row finished before the hang
        time.sleep(60)
        raise AssertionError("not interrupted")

    def part_quick(ctx: dict) -> dict:
        return {"rows": [{"value": 1}]}

    monkeypatch.setattr(gpu, "part_hang", part_hang, raising=False)
    monkeypatch.setattr(gpu, "part_quick", part_quick, raising=False)
    monkeypatch.setitem(gpu.LIMITS, "hang", (60, 1))
    monkeypatch.setitem(gpu.LIMITS, "quick", (60, 5))
    results = tmp_path / "results.jsonl"
    start = time.perf_counter()
    gpu.run_parts(["hang", "quick"], {"dry": True}, results)
    assert time.perf_counter() - start < 20
    records = [json.loads(line) for line in results.read_text().splitlines()]
    assert [r["part"] for r in records] == ["hang", "hang", "quick", "quick"]  # started, result; started, result
    hang, quick = records[1], records[3]
    assert hang["status"] == "timed out after 1 s (1 rows done)"
    assert hang["rows"] == [{"setting": "first", "step_s": 0.1}]
    assert quick["status"] == "ok" and quick["rows"] == [{"value": 1}]
