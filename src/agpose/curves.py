"""Learning curves of a run: held-out metrics and the training loss against the optimiser step.

``python -m agpose.curves RUN_DIR [-o curve.png] [--metrics 10deg5cm 5deg2cm ...]`` reads the CSV log that
``logger=csv`` (or ``logger=many``) writes (``RUN_DIR/csv/version_*/metrics.csv``) and draws, against the
step, the mean over categories of each metric at every validation (``val/mean/<metric>``, in percent), the
final test values as markers at the last step, and ``train/loss`` (every ``trainer.log_every_n_steps``) on
a log scale in a second panel. It also prints the validation table (one row per validation) as markdown.
``--per-category`` draws the first metric once per category instead of the means (``val/<category>/<metric>``).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

from agpose.errors import InputError

DEFAULT_METRICS = ("IoU50", "IoU75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm")


def series_key(metric: str) -> str:
    """``"10deg5cm"`` -> ``"mean/10deg5cm"`` (the mean over categories); ``"camera/10deg5cm"`` stays as it is."""
    return metric if "/" in metric else f"mean/{metric}"


def find_csv(run_dir: str | Path) -> Path:
    """The CSV log of a run folder (the newest ``csv/version_*``), or :class:`InputError` with the fix."""
    run_dir = Path(run_dir)
    if run_dir.is_file() and run_dir.suffix == ".csv":
        return run_dir
    found = sorted(run_dir.glob("csv/version_*/metrics.csv"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise InputError(
            f"{run_dir}: no csv/version_*/metrics.csv; train with logger=csv or logger=many to log the curves"
        )
    return found[-1]


def read_log(path: str | Path) -> dict[str, list[tuple[int, float]]]:
    """Every logged series of a Lightning CSV log: name -> [(step, value)] in file order (empty cells left out)."""
    series: dict[str, list[tuple[int, float]]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            step = row.get("step")
            if not step:
                continue
            for key, value in row.items():
                if key in ("step", "epoch") or value in ("", None):
                    continue
                series.setdefault(key, []).append((int(float(step)), float(value)))
    return series


def validation_table(series: dict[str, list[tuple[int, float]]], metrics: tuple[str, ...]) -> str:
    """Markdown: one row per validation step, each metric (``"10deg5cm"`` for the mean over categories,
    ``"camera/10deg5cm"`` for one category) in percent."""
    keys = [series_key(m) for m in metrics]
    steps = sorted({s for k in keys for s, _ in series.get(f"val/{k}", [])})
    lines = ["| step | " + " | ".join(metrics) + " |", "|---|" + "---|" * len(metrics)]
    for step in steps:
        cells = []
        for k in keys:
            value = dict(series.get(f"val/{k}", [])).get(step)
            cells.append("" if value is None else f"{100 * value:.1f}")
        lines.append(f"| {step} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(
    series: dict[str, list[tuple[int, float]]], out: str | Path, metrics: tuple[str, ...], title: str = ""
) -> Path:
    """Draw the curves to ``out`` (PNG); returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax_loss) = plt.subplots(2, 1, figsize=(7, 6.5), sharex=True, height_ratios=(2.2, 1))
    for i, m in enumerate(metrics):
        color, key = f"C{i}", series_key(m)
        val = series.get(f"val/{key}", [])
        if val:
            ax.plot([s for s, _ in val], [100 * v for _, v in val], "-o", ms=3, color=color, label=m)
        test = series.get(f"test/{key}", [])
        if test:
            ax.plot([test[-1][0]], [100 * test[-1][1]], "*", ms=11, color=color)
    ax.set_ylabel("held-out, %" + ("" if any("/" in m for m in metrics) else " (mean over categories)"))
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8, ncol=2, title="lines: validation, stars: test", title_fontsize=8)
    loss = [(s, v) for s, v in series.get("train/loss", []) if math.isfinite(v) and v > 0]
    if loss:
        ax_loss.plot([s for s, _ in loss], [v for _, v in loss], color="k", lw=0.8)
        ax_loss.set_yscale("log")
    ax_loss.set_ylabel("train/loss")
    ax_loss.set_xlabel("optimiser step")
    ax_loss.grid(alpha=0.3)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m agpose.curves", description=__doc__.splitlines()[0])
    parser.add_argument("run", help="a run folder of agpose.train (with logger=csv or many), or its metrics.csv")
    parser.add_argument("-o", "--out", help="the PNG to write (default RUN/curves.png)")
    parser.add_argument("--metrics", nargs="+", default=list(DEFAULT_METRICS), help="metric names, e.g. 10deg5cm")
    parser.add_argument("--per-category", action="store_true", help="the first metric per category, not the means")
    parser.add_argument("--title", default="", help="a title for the figure")
    args = parser.parse_args(argv)
    try:
        path = find_csv(args.run)
        series = read_log(path)
        metrics = tuple(args.metrics)
        if args.per_category:
            metrics = tuple(
                sorted(
                    {
                        k.split("/")[1] + "/" + metrics[0]
                        for k in series
                        if k.startswith("val/") and k.endswith("/" + metrics[0]) and "/mean/" not in k
                    }
                )
            )
        if not any(f"val/{k}" in series or f"test/{k}" in series for k in map(series_key, metrics)):
            raise InputError(f"{path}: no validation or test values of {list(args.metrics)}; check --metrics")
        out = (
            Path(args.out) if args.out else (Path(args.run) if Path(args.run).is_dir() else path.parent) / "curves.png"
        )
        if out.exists() and not out.is_file():
            raise InputError(f"{out}: exists and is not a file; choose another -o")
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(validation_table(series, metrics))
    print(f"wrote {plot(series, out, metrics, args.title)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
