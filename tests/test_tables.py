"""agpose.tables on small fake multirun folders: exact Markdown/CSV written out by hand, seeds, failures, inference, plot, bad input."""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import pytest
import yaml

from agpose import tables
from agpose.paper_results import TABLE_IDS, paper_table, paper_value
from agpose.tables import build_table, collect_runs, plot_table

METRICS4 = ("5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm")
METRICS6 = ("IoU50", "IoU75") + METRICS4


def write_job(
    root: Path,
    num: int,
    overrides: list[str],
    *,
    dataset: str = "real275",
    table: str | None = None,
    metrics: dict[str, float] | None = None,
    error: str | None = None,
    no_json: bool = False,
    log: str | None = None,
    experiment_table: str | None = None,
    training: dict | None = None,
    weights: dict | None = None,
    benchmark: str | None = None,
) -> Path:
    job = root / str(num)
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    over = dict(o.lstrip("+").split("=", 1) for o in overrides)
    config = {
        "kpt": int(over.get("kpt", 96)),
        "K": int(over.get("K", 16)),
        "seed": int(over.get("seed", 0)),
        "task_name": "train",
        "data": {"dataset": dataset},
    }
    if experiment_table:
        config["experiment_table"] = experiment_table
    (job / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
    if log is not None:
        (job / "train.log").write_text(log)
    if not no_json:
        doc = {
            "status": "failed" if error else "completed",
            "error": error,
            "dataset": dataset,
            "table": table,
            "metrics": {} if error else {f"mean/{k}": v for k, v in (metrics or {}).items()},
        }
        if training is not None:
            doc["training"] = training
        if not error:
            doc["weights"] = LAST if weights is None else weights
        if benchmark is not None:
            doc["benchmark"] = benchmark
        (job / "metrics.json").write_text(json.dumps(doc))
    return job


#: metrics.json's ``weights`` of a training run's test (agpose.train.tested_weights): its final weights.
LAST = {"checkpoint": "checkpoints/last.ckpt", "selection": "last", "step": 120000, "epoch": 29, "epoch_complete": True}


def m4(a: float, b: float, c: float, d: float) -> dict[str, float]:
    return dict(zip(METRICS4, (a, b, c, d)))


@pytest.fixture
def kpt_sweep(tmp_path: Path) -> Path:
    """Table 4 on REAL275: kpt=16 with two seeds, 32 failed, 64 without metrics.json, 96 one seed, 128 never run."""
    root = tmp_path / "sweep"
    root.mkdir()
    (root / "multirun.yaml").write_text("hydra:\n  mode: MULTIRUN\n")
    write_job(root, 0, ["kpt=16", "seed=0"], table="table4", metrics=m4(0.48, 0.55, 0.70, 0.80))
    write_job(root, 1, ["kpt=16", "seed=1"], table="table4", metrics=m4(0.50, 0.56, 0.68, 0.81))
    write_job(root, 2, ["kpt=32", "seed=0"], table="table4", error="CUDA out of memory")
    write_job(
        root,
        3,
        ["kpt=64", "seed=0"],
        no_json=True,
        log="[2024-06-01 10:00:00,000][agpose.train][INFO] - start\n"
        "Traceback (most recent call last):\n"
        "[2024-06-01 10:00:01,000][agpose.train][ERROR] - RuntimeError: NaN loss at step 12\n",
    )
    write_job(root, 4, ["kpt=96", "seed=0"], table="table4", metrics=m4(0.547, 0.617, 0.75, 0.83))
    return root


EXPECTED_MD = """### Table 4: Ablation studies on the number of keypoints (REAL275)

Sweep `{src}`: 5 jobs on REAL275. Values in %; ours = mean ± std over seeds; Δ = ours − paper.

| N_kpt | runs | weights | 5°2cm ours | paper | Δ | 5°5cm ours | paper | Δ | 10°2cm ours | paper | Δ | 10°5cm ours | paper | Δ | note |
| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
| 16 | 2 | last, step 120000 | 49.0 ± 1.4 | 47.9 | +1.1 | 55.5 ± 0.7 | 55.1 | +0.4 | 69.0 ± 1.4 | 68.8 | +0.2 | 80.5 ± 0.7 | 79.8 | +0.7 |  |
| 32 | 0/1 | — | — | 48.8 | — | — | 55.7 | — | — | 73.1 | — | — | 82.9 | — | failed: CUDA out of memory |
| 64 | 0/1 | — | — | 51.0 | — | — | 57.2 | — | — | 72.8 | — | — | 82.0 | — | no metrics.json; train.log: RuntimeError: NaN loss at step 12 |
| 96 | 1 | last, step 120000 | 54.7 | 54.7 | +0.0 | 61.7 | 61.7 | +0.0 | 75.0 | 74.7 | +0.3 | 83.0 | 83.1 | -0.1 |  |
| 128 | 0 | — | not run | 52.8 | — | not run | 59.9 | — | not run | 74.3 | — | not run | 83.7 | — | not run |
"""

EXPECTED_CSV = """table,dataset,paper_dataset,comparable,kpt,row,runs,completed,weights,\
5deg2cm,5deg2cm_std,5deg2cm_n,5deg2cm_paper,5deg2cm_diff,5deg5cm,5deg5cm_std,5deg5cm_n,5deg5cm_paper,5deg5cm_diff,\
10deg2cm,10deg2cm_std,10deg2cm_n,10deg2cm_paper,10deg2cm_diff,10deg5cm,10deg5cm_std,10deg5cm_n,10deg5cm_paper,10deg5cm_diff,\
status,note
table4,REAL275,REAL275,true,16,16,2,2,"last, step 120000",49.00,1.41,2,47.90,1.10,55.50,0.71,2,55.10,0.40,69.00,1.41,2,68.80,0.20,80.50,0.71,2,79.80,0.70,ok,
table4,REAL275,REAL275,true,32,32,1,0,,,,0,48.80,,,,0,55.70,,,,0,73.10,,,,0,82.90,,failed,failed: CUDA out of memory
table4,REAL275,REAL275,true,64,64,1,0,,,,0,51.00,,,,0,57.20,,,,0,72.80,,,,0,82.00,,failed,no metrics.json; train.log: RuntimeError: NaN loss at step 12
table4,REAL275,REAL275,true,96,96,1,1,"last, step 120000",54.70,,1,54.70,0.00,61.70,,1,61.70,0.00,75.00,,1,74.70,0.30,83.00,,1,83.10,-0.10,ok,
table4,REAL275,REAL275,true,128,128,0,0,,,,0,52.80,,,,0,59.90,,,,0,74.30,,,,0,83.70,,not run,not run
"""


# The expected tables below are written out by hand: "ours" from the jobs' metrics in each test, "paper" from
# the paper's Tables 2 and 6 (../shared/paper/agpose-cvpr2024.tex) and from the released code's README
# (Leeiieeo/AG-Pose), Δ = ours − paper rounded to 0.1.
EXPECTED_TABLE6_SYNTHETIC_MD = """### Table 6 on synthetic data: Ablation study on two-stage feature aggregation (paper: REAL275)

> **synthetic data — not comparable with the paper's REAL275 numbers; the paper column is shown for orientation only**

Sweep `{src}`: 3 jobs on synthetic. Values in %; ours = mean ± std over seeds; Δ = ours − paper.

| Setting | runs | weights | 5°2cm ours | paper | Δ | 5°5cm ours | paper | Δ | 10°2cm ours | paper | Δ | 10°5cm ours | paper | Δ | note |
| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
| Full | 1 | last, step 120000 | 30.0 | 54.7 | -24.7 | 30.0 | 61.7 | -31.7 | 30.0 | 74.7 | -44.7 | 30.0 | 83.1 | -53.1 |  |
| w/o GAFA | 1 | last, step 120000 | 20.0 | 47.1 | -27.1 | 20.0 | 55.3 | -35.3 | 20.0 | 70.2 | -50.2 | 20.0 | 80.9 | -60.9 |  |
| w/o Local | 0 | — | not run | 49.0 | — | not run | 57.8 | — | not run | 71.2 | — | not run | 82.2 | — | not run |
| w/o Global | 0 | — | not run | 50.1 | — | not run | 55.8 | — | not run | 74.5 | — | not run | 82.7 | — | not run |
| w/ vanilla attn | 1 | last, step 120000 | 25.0 | 53.0 | -28.0 | 25.0 | 61.0 | -36.0 | 25.0 | 72.2 | -47.2 | 25.0 | 82.1 | -57.1 |  |
"""

EXPECTED_TABLE2_MD = """### Table 2: Quantitative comparisons with state-of-the-art methods on the CAMERA25 dataset (CAMERA25)

Sweep `{src}`: 2 jobs on CAMERA25. Values in %; ours = mean ± std over seeds; Δ = ours − paper.

| Method | runs | weights | IoU50 ours | paper | Δ | IoU75 ours | paper | Δ | 5°2cm ours | paper | Δ | 5°5cm ours | paper | Δ | 10°2cm ours | paper | Δ | 10°5cm ours | paper | Δ | note |
| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
| AG-Pose (ours) | 2 | last, step 120000 | 93.5 ± 0.7 | 93.8 | -0.3 | 90.5 ± 0.7 | 91.3 | -0.8 | 77.5 ± 0.7 | 77.8 | -0.3 | 82.5 ± 0.7 | 82.8 | -0.3 | 85.5 ± 0.7 | 85.5 | +0.0 | 91.5 ± 0.7 | 91.6 | -0.1 |  |

The paper's Table 2 (its numbers, %):

| Method | shape prior | IoU50 | IoU75 | 5°2cm | 5°5cm | 10°2cm | 10°5cm |
| --- | --- | --- | --- | --- | --- | --- | --- |
| NOCS | no | 83.9 | 69.5 | 32.3 | 40.9 | 48.2 | 64.4 |
| DualPoseNet | no | 92.4 | 86.4 | 64.7 | 70.7 | 77.2 | 84.7 |
| GPV-Pose | no | 93.4 | 88.3 | 72.1 | 79.1 | — | 89.0 |
| Query6DoF | no | 91.9 | 88.1 | 78.0 | 83.1 | 83.9 | 90.0 |
| SPD | yes | 93.2 | 83.1 | 54.3 | 59.0 | 73.3 | 81.5 |
| SGPA | yes | 93.2 | 88.1 | 70.7 | 74.5 | 82.7 | 88.4 |
| SAR-Net | yes | 86.8 | 79.0 | 66.7 | 70.9 | 75.3 | 80.3 |
| RBP-Pose | yes | 93.1 | 89.0 | 73.5 | 79.6 | 82.1 | 89.5 |
| AG-Pose | no | 93.8 | 91.3 | 77.8 | 82.8 | 85.5 | 91.6 |

The released code's README on CAMERA25 (the extended AG-Pose, %):

| backbone | IoU50 | IoU75 | 5°2cm | 5°5cm | 10°2cm | 10°5cm |
| --- | --- | --- | --- | --- | --- | --- |
| resnet | 94.1 | 91.7 | 77.1 | 82.0 | 85.5 | 91.6 |
| dino | 94.2 | 92.5 | 79.5 | 83.7 | 87.1 | 92.6 |
"""

EXPECTED_HOUSECAT6D_MD = """### HouseCat6D: the released code's results on HouseCat6D (its README; not in the CVPR paper)

Sweep `{src}`: 1 job on HouseCat6D. Values in %; ours = mean ± std over seeds; Δ = ours − paper.

| Method | runs | weights | IoU25 ours | paper | Δ | IoU50 ours | paper | Δ | IoU75 ours | paper | Δ | 5°2cm ours | paper | Δ | 5°5cm ours | paper | Δ | 10°2cm ours | paper | Δ | 10°5cm ours | paper | Δ | note |
| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
| AG-Pose (ours) | 1 | last, step 120000 | 90.0 | 88.1 | +1.9 | 80.0 | 76.9 | +3.1 | 50.0 | 53.0 | -3.0 | 20.0 | 21.3 | -1.3 | 25.0 | 22.1 | +2.9 | 50.0 | 51.3 | -1.3 | 55.0 | 54.3 | +0.7 |  |

The released code's README (its numbers, %):

| Method | shape prior | IoU25 | IoU50 | IoU75 | 5°2cm | 5°5cm | 10°2cm | 10°5cm |
| --- | --- | --- | --- | --- | --- | --- | --- | --- |
| AG-Pose, PSP-ResNet-18 (ImageNet start) | no | 82.4 | 66.0 | 40.5 | 11.5 | 12.6 | 37.4 | 42.5 |
| AG-Pose, frozen DINOv2 ViT-S/14 | no | 88.1 | 76.9 | 53.0 | 21.3 | 22.1 | 51.3 | 54.3 |
"""


def test_markdown_and_csv_exact(kpt_sweep: Path) -> None:
    runs = collect_runs(kpt_sweep)
    assert [r.job for r in runs] == ["0", "1", "2", "3", "4"]
    assert [r.status for r in runs] == ["completed", "completed", "failed", "missing", "completed"]
    table = build_table(runs)
    assert table.id == "table4" and table.comparable and not table.synthetic
    assert table.to_markdown() == EXPECTED_MD.format(src=kpt_sweep)
    assert table.to_csv() == EXPECTED_CSV


def test_std_over_seeds_is_sample_std(kpt_sweep: Path) -> None:
    row = build_table(collect_runs(kpt_sweep)).rows[0]
    cell = row.cells["5deg2cm"]
    assert cell.n == 2 and cell.mean == pytest.approx(49.0)
    assert cell.std == pytest.approx(statistics.stdev([48.0, 50.0]))
    assert cell.diff == pytest.approx(49.0 - 47.9)
    assert [r.status for r in build_table(collect_runs(kpt_sweep)).rows] == ["ok", "failed", "failed", "ok", "not run"]


def test_partial_seeds_keep_the_completed_ones_and_name_the_failed(tmp_path: Path) -> None:
    write_job(tmp_path, 0, ["K=8", "seed=0"], metrics=m4(0.5, 0.6, 0.7, 0.8))
    write_job(tmp_path, 1, ["K=8", "seed=1"], error="Killed\n(out of memory)")
    table = build_table(collect_runs(tmp_path), "7")
    row = table.rows[0]
    assert (row.label, row.status, row.cells["5deg2cm"].mean, row.cells["5deg2cm"].std) == (
        "K=8",
        "partial",
        50.0,
        None,
    )
    assert row.note == "job 1 (seed=1) failed: Killed (out of memory)"
    assert "| K=8 | 1/2 | last, step 120000 | 50.0 | 49.9 | +0.1 |" in table.to_markdown()
    assert [r.status for r in table.rows[1:]] == ["not run"] * 3


def training(smoke: bool = False, steps: int = 120000, planned: int | None = 120000, budget=()) -> dict:
    """metrics.json's ``training`` record as agpose.runner.training_record writes it."""
    as_recipe = not smoke and not budget and planned is not None and steps >= planned
    return {"recipe": "paper", "smoke": smoke, "steps": steps, "planned_steps": None if smoke else planned,
            "budget_overrides": list(budget), "as_recipe": as_recipe}  # fmt: skip


def test_smoke_and_short_runs_are_marked_where_the_numbers_are(tmp_path: Path) -> None:
    """A smoke run (trainer.fast_dev_run) and a run of fewer steps than its recipe never read ``ok``: their
    rows say ``smoke`` / ``short`` with what ran, in Markdown and CSV, under a banner."""
    write_job(tmp_path, 0, ["kpt=16"], metrics=m4(0.1, 0.1, 0.1, 0.1), training=training(smoke=True, steps=1))
    write_job(tmp_path, 1, ["kpt=32"], metrics=m4(0.2, 0.2, 0.2, 0.2), training=training())
    short = training(steps=8000, planned=8000, budget=["trainer.max_epochs=2"])
    write_job(tmp_path, 2, ["kpt=64"], metrics=m4(0.3, 0.3, 0.3, 0.3), training=short)
    write_job(tmp_path, 3, ["kpt=96"], metrics=m4(0.4, 0.4, 0.4, 0.4), training=training(steps=500))
    write_job(tmp_path, 4, ["kpt=128"], metrics=m4(0.4, 0.4, 0.4, 0.4))  # no record (an older run): as before
    table = build_table(collect_runs(tmp_path), "4")
    rows = {r.key: r for r in table.rows}
    assert [rows[k].status for k in ("16", "32", "64", "96", "128")] == ["smoke", "ok", "short", "short", "ok"]
    assert rows["16"].note == "smoke run (trainer.fast_dev_run): 1 step"
    assert rows["64"].note == "short: trainer.max_epochs=2 (recipe paper), 8000 of 8000 steps"
    assert rows["96"].note == "short: 500 of 120000 steps"
    md = table.to_markdown()
    assert (
        "> **smoke run: 1 of 5 jobs ran trainer.fast_dev_run" in md and "smoke run (trainer.fast_dev_run): 1 step" in md
    )
    assert ",smoke,smoke run (trainer.fast_dev_run): 1 step" in table.to_csv()
    (tmp_path / "0" / "metrics.json").unlink()
    (tmp_path / "0" / ".hydra" / "overrides.yaml").write_text("[kpt=16]")
    assert "jobs trained fewer steps than their recipe" in build_table(collect_runs(tmp_path), "4").to_markdown()


def test_synthetic_label(tmp_path: Path) -> None:
    for i, (gafa, v) in enumerate([("full", 0.3), ("none", 0.2), ("vanilla", 0.25)]):
        write_job(
            tmp_path,
            i,
            [f"model/gafa={gafa}", "data=synthetic"],
            dataset="synthetic",
            table="table6",
            metrics=m4(v, v, v, v),
        )
    table = build_table(collect_runs(tmp_path))
    assert table.synthetic and not table.comparable
    assert table.to_markdown() == EXPECTED_TABLE6_SYNTHETIC_MD.format(src=tmp_path)
    assert (
        table.to_csv()
        .splitlines()[1]
        .startswith('table6,synthetic,REAL275,false,full,Full,1,1,"last, step 120000",30.00,')
    )


def test_table_inference(tmp_path: Path) -> None:
    # experiment_table in the config (no table in metrics.json)
    a = tmp_path / "a"
    write_job(a, 0, ["loss=div"], experiment_table="table5", metrics=m4(0.4, 0.5, 0.6, 0.7))
    assert tables.infer_table(collect_runs(a)) == "table5"
    # the one ablation key that varies; label mapping iakd/fps and the paper's row order (FPS first)
    b = tmp_path / "b"
    write_job(b, 0, ["model/detector=iakd"], metrics=m4(0.5, 0.6, 0.7, 0.8))
    write_job(b, 1, ["model/detector=fps"], metrics=m4(0.4, 0.5, 0.6, 0.7))
    t3 = build_table(collect_runs(b))
    assert t3.id == "table3" and [(r.label, r.cells["5deg2cm"].mean) for r in t3.rows] == [
        ("FPS", 40.0),
        ("IAKD", 50.0),
    ]
    # by dataset: CAMERA25 -> table 2, one row "AG-Pose (ours)" beside the paper's AG-Pose, other methods for context
    c = tmp_path / "c"
    full = dict(zip(METRICS6, (0.93, 0.9, 0.77, 0.82, 0.85, 0.91)))
    write_job(c, 0, ["seed=0"], dataset="camera25", metrics=full)
    write_job(c, 1, ["seed=1"], dataset="camera25", metrics={k: v + 0.01 for k, v in full.items()})
    t2 = build_table(collect_runs(c))
    assert t2.id == "table2" and [r.label for r in t2.rows] == ["AG-Pose (ours)"]
    # ... and the paper's other methods and the released code's README rows (both backbones) for context
    assert t2.to_markdown() == EXPECTED_TABLE2_MD.format(src=c)
    # camera_real is evaluated on REAL275 -> table 1; --table wins over the inference
    d = tmp_path / "d"
    write_job(d, 0, [], dataset="camera_real", metrics=full)
    assert tables.infer_table(collect_runs(d)) == "table1"
    assert build_table(collect_runs(d), table="Table 4").rows[3].cells["5deg2cm"].mean == pytest.approx(77.0)
    # a job that sets no row key runs the default (the full model) -> kpt=96
    assert [r.status for r in build_table(collect_runs(d), table="table4").rows][3] == "ok"


def test_inference_errors(tmp_path: Path) -> None:
    write_job(tmp_path, 0, ["kpt=16", "K=8"], metrics=m4(0.5, 0.6, 0.7, 0.8))
    write_job(tmp_path, 1, ["kpt=32", "K=16"], metrics=m4(0.5, 0.6, 0.7, 0.8))
    with pytest.raises(ValueError, match="varies kpt, K; pass --table"):
        build_table(collect_runs(tmp_path))
    # naming the table settles it: the kpt rows of Table 4
    assert build_table(collect_runs(tmp_path), "table4").rows[0].cells["5deg2cm"].mean == pytest.approx(50.0)
    syn = tmp_path.parent / (tmp_path.name + "_syn")
    write_job(syn, 0, [], dataset="synthetic", metrics=m4(0.5, 0.6, 0.7, 0.8))
    with pytest.raises(ValueError, match="cannot infer the table"):
        build_table(collect_runs(syn))


def test_cell_of_jobs_differing_in_more_than_seed_is_refused(tmp_path: Path) -> None:
    write_job(tmp_path, 0, ["kpt=16", "seed=0", "trainer.max_epochs=10"], metrics=m4(0.5, 0.6, 0.7, 0.8))
    write_job(tmp_path, 1, ["kpt=16", "seed=1", "trainer.max_epochs=20"], metrics=m4(0.5, 0.6, 0.7, 0.8))
    with pytest.raises(ValueError, match="differ in more than the seed"):
        build_table(collect_runs(tmp_path), "table4")


def test_plot_is_png(kpt_sweep: Path, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    out = plot_table(build_table(collect_runs(kpt_sweep)), tmp_path / "plots" / "t4.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    write_job(tmp_path / "bars", 0, ["loss=div"], dataset="synthetic", metrics=m4(0.4, 0.5, 0.6, 0.7))
    out = plot_table(build_table(collect_runs(tmp_path / "bars"), "table5"), tmp_path / "t5.png")
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_cli(kpt_sweep: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("matplotlib")
    out = tmp_path / "out"
    assert tables.main([str(kpt_sweep), "--format", "csv", "--out", str(out), "--plot"]) == 0
    assert capsys.readouterr().out == EXPECTED_CSV
    assert (out / "table4.csv").read_text() == EXPECTED_CSV
    assert (out / "table4.md").read_text() == EXPECTED_MD.format(src=kpt_sweep)
    assert (out / "table4.png").read_bytes()[:4] == b"\x89PNG"
    assert tables.main([str(kpt_sweep)]) == 0  # default: Markdown on stdout, files in SWEEP_DIR
    assert capsys.readouterr().out == EXPECTED_MD.format(src=kpt_sweep)
    assert (kpt_sweep / "table4.csv").is_file()


def test_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plain = tmp_path / "not_a_sweep"
    (plain / "sub").mkdir(parents=True)
    with pytest.raises(ValueError, match=f"{plain} is not a Hydra multirun folder"):
        collect_runs(plain)
    with pytest.raises(FileNotFoundError, match="no such folder"):
        collect_runs(tmp_path / "nope")
    empty = tmp_path / "empty_multirun"
    empty.mkdir()
    (empty / "multirun.yaml").write_text("hydra: {}\n")
    with pytest.raises(ValueError, match="without any job folder"):
        collect_runs(empty)
    with pytest.raises(SystemExit) as exc:
        tables.main([str(plain)])
    assert exc.value.code == 2 and f"{plain} is not a Hydra multirun folder" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        tables.main([str(plain), "--table", "table9"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "unknown table 'table9'; choose one of table1, table2" in err


def test_values_the_paper_did_not_run_get_rows_of_their_own(tmp_path: Path) -> None:
    write_job(tmp_path / "k", 0, ["kpt=200"], metrics=m4(0.1, 0.2, 0.3, 0.4))
    write_job(tmp_path / "k", 1, ["kpt=48"], metrics=m4(0.5, 0.6, 0.7, 0.8))
    write_job(tmp_path / "k", 2, ["kpt=16"], metrics=m4(0.5, 0.6, 0.7, 0.8))
    table = build_table(collect_runs(tmp_path / "k"), "table4")
    assert [r.key for r in table.rows] == ["16", "32", "64", "96", "128", "48", "200"]
    extra = table.rows[5]
    assert not extra.in_paper and extra.note == "not in the paper" and extra.status == "ok"
    assert extra.cells["5deg2cm"].mean == pytest.approx(50.0) and extra.cells["5deg2cm"].paper is None
    assert table.rows[0].in_paper and table.rows[0].note == ""
    assert "| 48 |" in table.to_markdown() and "not in the paper" in table.to_csv()


def test_row_key_from_hydra_choices(tmp_path: Path) -> None:
    job = write_job(tmp_path, 0, ["experiment=ablate_gafa"], table="table6", metrics=m4(0.5, 0.6, 0.7, 0.8))
    (job / ".hydra" / "hydra.yaml").write_text(
        yaml.safe_dump({"hydra": {"runtime": {"choices": {"model/gafa": "local"}}}})
    )
    rows = build_table(collect_runs(tmp_path)).rows
    assert [r.label for r in rows if r.runs] == ["w/o Global"]


def test_single_run_folder_is_one_job(tmp_path: Path) -> None:
    job = write_job(
        tmp_path,
        0,
        ["experiment=real275"],
        dataset="camera_real",
        table="table1",
        metrics=dict(zip(METRICS6, (0.837, 0.795, 0.547, 0.617, 0.747, 0.831))),
    )
    t1 = build_table(collect_runs(job))
    assert t1.id == "table1" and t1.rows[0].cells["IoU75"].diff == pytest.approx(0.0)


def test_paper_results_data() -> None:
    assert paper_value("table4", "128", "10deg5cm") == 83.7
    assert paper_value("table1", "GPV-Pose", "IoU50") is None
    for tid in TABLE_IDS:
        spec = paper_table(tid)
        for row in spec["rows"]:
            assert set(row["values"]) == set(spec["metrics"]), (tid, row["key"])
    # the full model is the same in the REAL275 ablations and Table 1
    full = paper_table("table1")["rows"][-1]["values"]
    for tid in ("table3", "table4", "table5", "table6", "table7"):
        spec = paper_table(tid)
        default = next(r for r in spec["rows"] if r["key"] == spec["default"])
        assert default["values"] == {m: full[m] for m in METRICS4}, tid


def test_housecat6d_run_beside_the_released_readme(tmp_path: Path) -> None:
    """A HouseCat6D run is tabulated beside the released code's README (DINOv2 row), with both backbones'
    rows for context; the expected Markdown is written out here."""
    values = dict(zip(("IoU25", *METRICS6), (0.9, 0.8, 0.5, 0.2, 0.25, 0.5, 0.55)))
    write_job(tmp_path, 0, [], dataset="housecat6d", metrics=values)
    table = build_table(collect_runs(tmp_path))
    assert table.id == "housecat6d" and table.title == (
        "HouseCat6D: the released code's results on HouseCat6D (its README; not in the CVPR paper)"
    )
    assert table.to_markdown() == EXPECTED_HOUSECAT6D_MD.format(src=tmp_path)


def test_every_row_names_its_weights_and_mixed_selections_are_flagged(tmp_path: Path) -> None:
    """The weights column names each row's weights (metrics.json ``weights``); a table whose jobs scored weights
    chosen in different ways says so above the table, and weights chosen on the scored frames are starred."""
    best = {"checkpoint": "checkpoints/best.ckpt", "selection": "best", "step": 300, "epoch": 5,
            "monitor": "val/mean/5deg2cm", "val_split": "CAMERA25"}  # fmt: skip
    write_job(tmp_path, 0, ["kpt=16"], metrics=m4(0.1, 0.1, 0.1, 0.1))
    write_job(tmp_path, 1, ["kpt=32"], metrics=m4(0.2, 0.2, 0.2, 0.2), weights=best)
    write_job(tmp_path, 2, ["kpt=64"], metrics=m4(0.3, 0.3, 0.3, 0.3), weights={"selection": "released"})
    table = build_table(collect_runs(tmp_path), "4")
    rows = {r.key: r for r in table.rows}
    assert [rows[k].weights for k in ("16", "32", "64")] == [
        "last, step 120000", "best val/mean/5deg2cm on CAMERA25, step 300", "released",
    ]  # fmt: skip
    md = table.to_markdown()
    assert "> **the jobs' weights were chosen in different ways (best: 1, last: 1, released: 1 jobs" in md
    assert "| 32 | 1 | best val/mean/5deg2cm on CAMERA25, step 300 | 20.0 |" in md
    assert ',"best val/mean/5deg2cm on CAMERA25, step 300",20.00,' in table.to_csv()

    same = tmp_path / "same"
    write_job(same, 0, ["kpt=16"], metrics=m4(0.1, 0.1, 0.1, 0.1))
    write_job(same, 1, ["kpt=32"], metrics=m4(0.2, 0.2, 0.2, 0.2))
    assert build_table(collect_runs(same), "4").weights_warning() is None

    starred = tmp_path / "starred"
    write_job(starred, 0, ["kpt=16"], metrics=m4(0.1, 0.1, 0.1, 0.1), weights={**best, "selected_on_scored": True})
    table = build_table(collect_runs(starred), "4")
    assert table.rows[0].weights.endswith(" *")
    assert "1 of 1 jobs scored weights chosen on the frames they were scored on" in table.to_markdown()

    older = tmp_path / "older"  # a metrics.json from before the record
    write_job(older, 0, ["kpt=16"], metrics=m4(0.1, 0.1, 0.1, 0.1))
    doc = json.loads((older / "0" / "metrics.json").read_text())
    del doc["weights"]
    (older / "0" / "metrics.json").write_text(json.dumps(doc))
    assert build_table(collect_runs(older), "4").rows[0].weights == "not recorded"


def test_a_dataset_of_its_own_is_reported_as_its_benchmark(tmp_path: Path) -> None:
    """A run of a dataset that conf/data/ of this checkout does not hold is reported as the benchmark its
    metrics.json records (a user's conf/data/camera_to_real.yaml: REAL275), and compared with the paper."""
    write_job(tmp_path, 0, ["kpt=16"], dataset="camera_to_real", benchmark="REAL275", metrics=m4(0.1, 0.1, 0.1, 0.1))
    table = build_table(collect_runs(tmp_path), "4")
    assert table.benchmark == "REAL275" and table.comparable and not table.synthetic
    older = (
        tmp_path / "older"
    )  # no record, and no file of conf/data/ of that name (the guide adds camera_to_real): the name
    write_job(older, 0, ["kpt=16"], dataset="lab_scenes_2019", metrics=m4(0.1, 0.1, 0.1, 0.1))
    assert build_table(collect_runs(older), "4").benchmark == "lab_scenes_2019"
