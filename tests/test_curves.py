"""agpose.curves: the learning curve of a run from its CSV log."""

from __future__ import annotations

from pathlib import Path

from PIL import Image

from agpose import curves


def write_log(run: Path) -> Path:
    """A Lightning-style CSV log: train/loss every 10 steps, validations at steps 19 and 39, a test at 40."""
    path = run / "csv" / "version_0" / "metrics.csv"
    path.parent.mkdir(parents=True)
    rows = ["epoch,step,train/loss,val/mean/10deg5cm,val/mean/IoU50,test/mean/10deg5cm"]
    for step in range(9, 40, 10):
        rows.append(f"0,{step},{10.0 / (step + 1):.4f},,,")
    rows += ["0,19,,0.125,0.5,", "1,39,,0.25,0.625,", "1,40,,,,0.3"]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_curve_table_and_png(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    write_log(run)
    series = curves.read_log(curves.find_csv(run))
    assert series["val/mean/10deg5cm"] == [(19, 0.125), (39, 0.25)]
    assert [s for s, _ in series["train/loss"]] == [9, 19, 29, 39]
    assert curves.main([str(run), "--metrics", "IoU50", "10deg5cm"]) == 0
    out = capsys.readouterr().out
    assert "| 19 | 50.0 | 12.5 |" in out and "| 39 | 62.5 | 25.0 |" in out
    with Image.open(run / "curves.png") as im:
        assert im.size[0] > 400 and im.size[1] > 400


def test_curve_errors_name_the_fix(tmp_path: Path, capsys) -> None:
    assert curves.main([str(tmp_path)]) == 2
    assert "logger=csv" in capsys.readouterr().err
    write_log(tmp_path / "run")
    assert curves.main([str(tmp_path / "run"), "--metrics", "nosuch"]) == 2
    assert "--metrics" in capsys.readouterr().err
    assert not (tmp_path / "run" / "curves.png").exists()
