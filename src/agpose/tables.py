"""Collect a Hydra multirun of ``agpose.train`` into the paper's tables, beside the paper's numbers.

    python -m agpose.tables SWEEP_DIR [--table table4] [--format markdown|csv] [--out DIR] [--plot]

``SWEEP_DIR`` is a Hydra multirun folder: one subfolder per job (``0/``, ``1/``, ...) holding
``.hydra/overrides.yaml``, ``.hydra/config.yaml`` and, once the job has finished, ``metrics.json``
(``{"status", "error", "dataset", "table", "metrics": {"mean/5deg2cm": 0.547, ...}, "training": {...},
"weights": {...}}``, fractions).
A single run folder (``.hydra/`` directly inside) is read as a one-job sweep.

* The table comes from ``--table``, else from ``table`` in metrics.json / ``experiment_table`` in the config,
  else from the one ablation key (``kpt``, ``K``, ``loss``, ``model/detector``, ``model/gafa``) that takes
  several values in the overrides, else from the dataset (CAMERA25 -> Table 2, REAL275 -> Table 1).
* Rows: the value of the table's key, read from the job's overrides, then Hydra's ``runtime.choices``
  (``.hydra/hydra.yaml``), then the config's top level; a job that sets none of them runs the default
  (the paper's full model, e.g. ``kpt=96``). Tables 1 and 2 have one row of ours, "AG-Pose (ours)".
  Jobs that differ only in ``seed`` are one cell: mean ± sample std (ddof=1) over the completed seeds.
  A value the paper did not run (e.g. ``kpt=48``) gets a row of its own after the paper's rows, noted
  "not in the paper".
* Failed jobs (``status: failed``) and jobs without metrics.json (reason: the last error line of the
  job's ``*.log``, else "no metrics.json") are kept, as missing cells with the reason in the ``note``
  column; the paper's rows without any job read "not run".
* Runs on synthetic data are labelled so in the title and the note, never as benchmark results.
* Smoke runs (``trainer.fast_dev_run``) and runs of fewer steps than their recipe (a budget key such as
  ``trainer.max_epochs`` on the command line, or stopped early: metrics.json's ``training``) get the status
  ``smoke`` / ``short`` instead of ``ok``, a note saying what ran, and a banner above the table.
* Every row names the weights its jobs scored (metrics.json's ``weights``: ``last, step 350``, ``best
  val/mean/5deg2cm on CAMERA25, step 300``, ``released``); a banner says when the jobs' weights were chosen in
  different ways, or when some were chosen on the frames they were scored on (``agpose.eval
  allow_test_selected=true``, marked ``*``).

Outputs: Markdown or CSV on stdout (``--format``); ``<out>/<table>.csv`` and ``<out>/<table>.md`` always,
``<out>/<table>.png`` with ``--plot`` (``--out`` defaults to SWEEP_DIR). Values are percent.

Python API::

    runs = collect_runs("multirun/2024-06-01/12-00-00")
    table = build_table(runs)            # or build_table(runs, table="table4")
    print(table.to_markdown()); open("t4.csv", "w").write(table.to_csv())
    plot_table(table, "t4.png")
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import re
import statistics
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from agpose.data.datasets import DATASETS
from agpose.paper_results import RELEASED_TABLE_IDS, TABLE_IDS, normalize_table_id, paper_table, released_results

__all__ = ["Run", "Cell", "Row", "Table", "collect_runs", "build_table", "plot_table", "infer_table", "main"]

#: How the metric keys are printed.
METRIC_LABELS = {
    "IoU50": "IoU50",
    "IoU75": "IoU75",
    "5deg2cm": "5°2cm",
    "5deg5cm": "5°5cm",
    "10deg2cm": "10°2cm",
    "10deg5cm": "10°5cm",
}


def benchmark_of(dataset: str) -> str:
    """The benchmark a run's ``data.dataset`` is reported as (its file of ``conf/data/``: ``camera_real``, trained on
    CAMERA+REAL, is ``REAL275``), or the name itself for a dataset ``conf/data/`` does not hold."""
    return DATASETS[dataset].benchmark if dataset in DATASETS else dataset


#: the ablation tables' row keys (overrides), used to infer the table of a sweep.
ABLATION_KEYS = {paper_table(t)["row_key"]: t for t in TABLE_IDS if paper_table(t)["row_key"]}
OURS_LABEL = "AG-Pose (ours)"
NOTE_WIDTH = 80  # reasons are cut to this many characters in Markdown (CSV keeps them whole)


# --------------------------------------------------------------------------------------------- reading runs
@dataclass
class Run:
    """One job of a multirun, as written by ``agpose.train``."""

    job: str  # the job folder's name ("0", "1", ...)
    path: Path
    overrides: dict[str, str]  # "kpt=16" -> {"kpt": "16"} (leading +/++/~ dropped)
    config: dict[str, Any]  # .hydra/config.yaml, as plain YAML
    choices: dict[str, str] = field(default_factory=dict)  # hydra.runtime.choices from .hydra/hydra.yaml
    status: str = "missing"  # "completed" | "failed" | "missing" (no metrics.json)
    error: str | None = None  # why it failed / is missing
    dataset: str | None = None  # synthetic, camera25, real275, camera_real
    benchmark: str | None = None  # what its test split is reported as (metrics.json, or the config's data node)
    table: str | None = None  # "table4" from metrics.json or experiment_table
    metrics: dict[str, float] = field(default_factory=dict)  # fractions, "{name}/{metric}"
    training: dict[str, Any] | None = None  # metrics.json "training": what ran (None: not recorded)
    weights: dict[str, Any] | None = None  # metrics.json "weights": the weights scored (None: not recorded)

    @property
    def ok(self) -> bool:
        return self.status == "completed"

    @property
    def budget(self) -> str | None:
        """``"smoke"`` (a ``trainer.fast_dev_run``), ``"short"`` (fewer steps than its recipe) or None (its
        recipe's full budget, or not recorded)."""
        t = self.training
        if not self.ok or not t:
            return None
        if t.get("smoke"):
            return "smoke"
        return None if t.get("as_recipe", True) else "short"

    @property
    def budget_note(self) -> str:
        """Why :attr:`budget` says so, e.g. ``smoke run: 1 step`` or ``short: trainer.max_epochs=2 (recipe
        paper), 200 of 200 steps``; empty for a run of its recipe's budget."""
        t = self.training or {}
        steps = t.get("steps")
        if self.budget == "smoke":
            return f"smoke run (trainer.fast_dev_run): {steps} step{'s' if steps != 1 else ''}"
        if self.budget == "short":
            why = ", ".join(t.get("budget_overrides") or [])
            recipe = f" (recipe {t['recipe']})" if t.get("recipe") else ""
            return f"short: {why + recipe + ', ' if why else ''}{steps} of {t.get('planned_steps')} steps"
        return ""

    @property
    def seed(self) -> str | None:
        value = self.overrides.get("seed", self.config.get("seed"))
        return None if value is None else str(value)

    def value(self, key: str, default: str | None = None) -> str | None:
        """The value of an override/config-group key: overrides, then Hydra's choices, then the config."""
        if key in self.overrides:
            return self.overrides[key]
        if self.choices.get(key) is not None:
            return str(self.choices[key])
        node: Any = self.config
        for part in key.replace("/", ".").split("."):
            if not isinstance(node, dict) or part not in node:
                return default
            node = node[part]
        return str(node) if isinstance(node, (str, int, float)) and not isinstance(node, bool) else default

    def describe(self) -> str:
        seed = f" (seed={self.seed})" if self.seed is not None else ""
        return f"job {self.job}{seed}"

    @property
    def reported_as(self) -> str | None:
        """The benchmark its test split is reported as: recorded by the run, else :func:`benchmark_of` its dataset."""
        return self.benchmark or (benchmark_of(self.dataset) if self.dataset else None)

    @property
    def selection(self) -> str:
        """How the scored weights were chosen: ``last``, ``best``, ``epoch``, ``released``, or ``unrecorded``."""
        return str((self.weights or {}).get("selection") or "unrecorded")

    @property
    def weights_text(self) -> str:
        """The scored weights in a few words, e.g. ``last, step 350`` or ``best val/mean/5deg2cm on CAMERA25,
        step 300``; ``*`` marks weights chosen on the frames they were scored on (``allow_test_selected``)."""
        w = self.weights or {}
        step = f", step {w['step']}" if w.get("step") is not None else ""
        if self.selection == "best":
            text = f"best {w.get('monitor')} on {w.get('val_split')}{step}"
        elif self.selection == "unrecorded":
            text = f"not recorded{step}"
        else:
            text = f"{self.selection}{step}"
        return text + (" *" if w.get("selected_on_scored") else "")


def _read_yaml(path: Path) -> Any:
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not valid YAML ({err})") from err


def _parse_overrides(items: Any) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = str(item).partition("=")
        if not sep:
            continue
        out[key.lstrip("+~")] = value
    return out


_LOG_PREFIX = re.compile(r"^\[[^\]]*\](\[[^\]]*\])*\s*(-\s*)?")
_ERROR_LINE = re.compile(r"error|exception|out of memory|killed|fatal", re.IGNORECASE)


def _log_reason(folder: Path) -> str:
    """The last error line of the job's Hydra log(s), else "no metrics.json"."""
    for log in sorted(folder.glob("*.log"), reverse=True):
        try:
            lines = log.read_text(encoding="utf-8", errors="replace").splitlines()
        except OSError:
            continue
        for line in reversed(lines):
            text = _LOG_PREFIX.sub("", line.strip()).strip()
            if text and _ERROR_LINE.search(text) and not text.startswith("Traceback"):
                return f"no metrics.json; {log.name}: {text}"
    return "no metrics.json"


def _read_run(folder: Path) -> Run:
    hydra = folder / ".hydra"
    config = _read_yaml(hydra / "config.yaml") or {}
    hydra_cfg = _read_yaml(hydra / "hydra.yaml") or {}
    choices = (
        ((hydra_cfg.get("hydra") or {}).get("runtime") or {}).get("choices") or {}
        if isinstance(hydra_cfg, dict)
        else {}
    )
    run = Run(
        job=folder.name,
        path=folder,
        overrides=_parse_overrides(_read_yaml(hydra / "overrides.yaml")),
        config=config if isinstance(config, dict) else {},
        choices=dict(choices),
    )
    data = run.config.get("data")
    run.dataset = data.get("dataset") if isinstance(data, dict) else None
    run.benchmark = data.get("benchmark") if isinstance(data, dict) else None
    run.table = run.config.get("experiment_table")
    mfile = folder / "metrics.json"
    if not mfile.is_file():
        run.status, run.error = "missing", _log_reason(folder)
        return run
    try:
        doc = json.loads(mfile.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        run.status, run.error = "failed", f"unreadable metrics.json ({err.msg})"
        return run
    run.status = doc.get("status") or "completed"
    if run.status != "completed":
        run.status = "failed"
        run.error = " ".join(str(doc.get("error") or "no error message").split())
    run.dataset = doc.get("dataset") or run.dataset
    run.benchmark = doc.get("benchmark") or run.benchmark
    run.table = doc.get("table") or run.table
    run.training = doc.get("training") if isinstance(doc.get("training"), dict) else None
    run.weights = doc.get("weights") if isinstance(doc.get("weights"), dict) else None
    run.metrics = {
        k: float(v)
        for k, v in (doc.get("metrics") or {}).items()
        if isinstance(v, (int, float)) and not isinstance(v, bool)
    }
    return run


def _job_order(p: Path) -> tuple[int, int | str]:
    return (0, int(p.name)) if p.name.isdigit() else (1, p.name)


def collect_runs(sweep_dir: str | Path) -> list[Run]:
    """Every job of a Hydra multirun folder (or a single run folder), in job order.

    Raises FileNotFoundError if the folder does not exist and ValueError if it is not a multirun
    (no ``multirun.yaml`` and no job folders with ``.hydra/``) or has no job yet.
    """
    root = Path(sweep_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such folder (expected a Hydra multirun folder)")
    if (root / ".hydra").is_dir():  # a single run
        return [_read_run(root)]
    jobs = sorted((p for p in root.iterdir() if p.is_dir() and (p / ".hydra").is_dir()), key=_job_order)
    if not jobs:
        if (root / "multirun.yaml").is_file():
            raise ValueError(f"{root}: a Hydra multirun without any job folder (<job>/.hydra/) yet")
        raise ValueError(
            f"{root} is not a Hydra multirun folder: no multirun.yaml and no job folders "
            f"with .hydra/ (pass the folder that `python -m agpose.train -m ...` printed)"
        )
    return [_read_run(p) for p in jobs]


# --------------------------------------------------------------------------------------------- the table
@dataclass
class Cell:
    """One metric of one row: our mean/std over seeds (percent) beside the paper's number."""

    paper: float | None
    mean: float | None = None
    std: float | None = None
    n: int = 0

    @property
    def diff(self) -> float | None:
        return None if self.mean is None or self.paper is None else self.mean - self.paper


@dataclass
class Row:
    key: str  # the config value ("16", "fps", ...) or the method name
    label: str  # the paper's row label
    cells: dict[str, Cell]
    runs: list[Run] = field(default_factory=list)
    in_paper: bool = True  # False: a value the paper did not run (e.g. kpt=48), tabulated after its rows

    @property
    def completed(self) -> list[Run]:
        return [r for r in self.runs if r.ok]

    @property
    def status(self) -> str:
        """ "ok", "partial" (some seeds failed), "failed" (no seed completed) or "not run"; "smoke" / "short"
        in place of "ok" when a completed run was a smoke run / trained fewer steps than its recipe."""
        if not self.runs:
            return "not run"
        n = len(self.completed)
        if n != len(self.runs):
            return "partial" if n else "failed"
        budgets = {r.budget for r in self.completed}
        return "smoke" if "smoke" in budgets else ("short" if "short" in budgets else "ok")

    @property
    def weights(self) -> str:
        """The weights its completed jobs scored (:attr:`Run.weights_text`), each once."""
        return "; ".join(dict.fromkeys(r.weights_text for r in self.completed))

    @property
    def note(self) -> str:
        if not self.runs:
            return "not run"
        bad = [r for r in self.runs if not r.ok]
        reasons = [f"{r.error}" if r.status == "missing" else f"failed: {r.error}" for r in bad]
        if len(self.runs) > 1:
            reasons = [f"{r.describe()} {text}" for r, text in zip(bad, reasons)]
        budget = list(dict.fromkeys(r.budget_note for r in self.completed if r.budget_note))
        if not self.in_paper:
            reasons.insert(0, "not in the paper")
        return "; ".join(budget + reasons)


@dataclass
class Table:
    """A paper table with our runs beside it; render with :meth:`to_markdown` / :meth:`to_csv`."""

    id: str  # "table4"
    caption: str
    paper_dataset: str  # "REAL275" / "CAMERA25"
    row_header: str
    row_key: str | None
    metrics: list[str]
    rows: list[Row]
    datasets: list[str]  # data.dataset of our runs (sorted, unique)
    benchmarks: list[str] = field(default_factory=list)  # what their test splits are reported as (sorted, unique)
    context: list[dict[str, Any]] = field(default_factory=list)  # tables 1/2: every paper row
    source: str = ""  # the sweep folder

    @property
    def number(self) -> str:
        """The paper's table number (``4``), or the table's name for a released-code table (``housecat6d``)."""
        return self.id.removeprefix("table")

    @property
    def synthetic(self) -> bool:
        return "synthetic" in self.datasets

    @property
    def benchmark(self) -> str:
        """The benchmark our runs evaluate on: REAL275, CAMERA25, synthetic, or the raw names."""
        names = self.benchmarks or sorted({benchmark_of(d) for d in self.datasets})
        return ", ".join(names) if names else "unknown"

    @property
    def comparable(self) -> bool:
        return self.benchmark == self.paper_dataset

    @property
    def title(self) -> str:
        if self.synthetic:
            return f"Table {self.number} on synthetic data: {self.caption} (paper: {self.paper_dataset})"
        if not self.number.isdigit():
            return f"{self.paper_dataset}: {self.caption}"
        return f"Table {self.number}: {self.caption} ({self.paper_dataset})"

    def budget_warning(self) -> str | None:
        """A banner when some runs were smoke runs or trained fewer steps than their recipe."""
        runs = [r for row in self.rows for r in row.completed]
        smoke, short = (sum(r.budget == b for r in runs) for b in ("smoke", "short"))
        if smoke:
            return (
                f"smoke run: {smoke} of {len(runs)} jobs ran trainer.fast_dev_run (a step or so); these numbers "
                "check the plumbing and say nothing about the method"
            )
        if short:
            return f"{short} of {len(runs)} jobs trained fewer steps than their recipe (see the note column)"
        return None

    def weights_warning(self) -> str | None:
        """A banner when the jobs scored weights chosen in different ways, or weights chosen on the frames they
        were scored on."""
        runs = [r for row in self.rows for r in row.completed]
        selected_on_scored = sum(bool((r.weights or {}).get("selected_on_scored")) for r in runs)
        if selected_on_scored:
            return (
                f"{selected_on_scored} of {len(runs)} jobs scored weights chosen on the frames they were scored on "
                "(allow_test_selected; marked *): not held-out numbers"
            )
        kinds = sorted({r.selection for r in runs})
        if len(kinds) > 1:
            counts = ", ".join(f"{k}: {sum(r.selection == k for r in runs)}" for k in kinds)
            return f"the jobs' weights were chosen in different ways ({counts} jobs; see the weights column)"
        return None

    def warning(self) -> str | None:
        if self.synthetic:
            return (
                f"synthetic data — not comparable with the paper's {self.paper_dataset} numbers; "
                f"the paper column is shown for orientation only"
            )
        if not self.comparable:
            return (
                f"our runs are on {self.benchmark}, the paper's table on {self.paper_dataset}: "
                f"not comparable; the paper column is shown for orientation only"
            )
        return None

    # ---------------------------------------------------------------- markdown
    def to_markdown(self, context: bool = True) -> str:
        """The table as GitHub Markdown: per metric ours (mean ± std) | paper | Δ, then runs and note.

        ``context``: for Tables 1 and 2, append the paper's rows of every method.
        """
        lines = [f"### {self.title}", ""]
        for w in (self.budget_warning(), self.weights_warning(), self.warning()):
            if w is not None:
                lines += [f"> **{w}**", ""]
        n_jobs = sum(len(r.runs) for r in self.rows)
        lines += [
            f"Sweep `{self.source}`: {n_jobs} job{'s' if n_jobs != 1 else ''} on {self.benchmark}. "
            f"Values in %; ours = mean ± std over seeds; Δ = ours − paper.",
            "",
        ]
        header = [self.row_header, "runs", "weights"]
        for m in self.metrics:
            header += [f"{METRIC_LABELS.get(m, m)} ours", "paper", "Δ"]
        header.append("note")
        lines.append(_md_row(header))
        lines.append(_md_row(["---"] * len(header)))
        for row in self.rows:
            out = [row.label, _runs_text(row), _md_escape(row.weights) or "—"]
            for m in self.metrics:
                c = row.cells[m]
                out += [_ours_text(c, row), _num(c.paper), _diff(c.diff)]
            out.append(_md_escape(_cut(row.note)))
            lines.append(_md_row(out))
        if context and self.context:
            source = f"The paper's Table {self.number}" if self.number.isdigit() else "The released code's README"
            lines += ["", f"{source} (its numbers, %):", ""]
            head = [self.row_header, "shape prior"] + [METRIC_LABELS.get(m, m) for m in self.metrics]
            lines.append(_md_row(head))
            lines.append(_md_row(["---"] * len(head)))
            for prow in self.context:
                lines.append(
                    _md_row(
                        [prow["label"], "yes" if prow.get("shape_prior") else "no"]
                        + [_num(prow["values"].get(m)) for m in self.metrics]
                    )
                )
            if self.number.isdigit():  # the released table's context is the released rows already
                lines += _released_lines(self.paper_dataset, self.metrics)
        return "\n".join(lines) + "\n"

    # ---------------------------------------------------------------- csv
    def to_csv(self) -> str:
        """One line per row: ``{metric}``, ``{metric}_std``, ``{metric}_n``, ``{metric}_paper``, ``{metric}_diff``
        (percent, 2 decimals; empty where missing), plus the status and the full note."""
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        head = [
            "table", "dataset", "paper_dataset", "comparable", self.row_key or "method", "row", "runs", "completed",
            "weights",
        ]  # fmt: skip
        for m in self.metrics:
            head += [m, f"{m}_std", f"{m}_n", f"{m}_paper", f"{m}_diff"]
        head += ["status", "note"]
        writer.writerow(head)
        for row in self.rows:
            line: list[Any] = [
                self.id,
                self.benchmark,
                self.paper_dataset,
                str(self.comparable).lower(),
                row.key,
                row.label,
                len(row.runs),
                len(row.completed),
                row.weights,
            ]
            for m in self.metrics:
                c = row.cells[m]
                line += [_csv_num(c.mean), _csv_num(c.std), c.n, _csv_num(c.paper), _csv_num(c.diff)]
            line += [row.status, row.note]
            writer.writerow(line)
        return buf.getvalue()


def _num(v: float | None) -> str:
    return "—" if v is None else f"{v:.1f}"


def _diff(v: float | None) -> str:
    if v is None:
        return "—"
    v = round(v, 1)
    return f"{v:+.1f}" if v != 0 else "+0.0"


def _csv_num(v: float | None) -> str:
    return "" if v is None else f"{v:.2f}"


def _ours_text(c: Cell, row: Row) -> str:
    if c.mean is None:
        return "not run" if not row.runs else "—"
    return f"{c.mean:.1f} ± {c.std:.1f}" if c.std is not None else f"{c.mean:.1f}"


def _runs_text(row: Row) -> str:
    n, total = len(row.completed), len(row.runs)
    return str(n) if n == total else f"{n}/{total}"


def _cut(text: str, width: int = NOTE_WIDTH) -> str:
    return text if len(text) <= width else text[: width - 1].rstrip() + "…"


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _md_row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


# --------------------------------------------------------------------------------------------- building
def infer_table(runs: Sequence[Run]) -> str:
    """The table a sweep reproduces: ``table`` of metrics.json / ``experiment_table``, else the one ablation
    key that varies over the jobs, else the dataset (CAMERA25 -> table2, REAL275 -> table1)."""
    named = {normalize_table_id(r.table) for r in runs if r.table}
    if len(named) > 1:
        raise ValueError(f"the jobs name different tables ({', '.join(sorted(named))}); pass --table")
    if named:
        return named.pop()
    varying = [key for key in ABLATION_KEYS if len({r.value(key) for r in runs if key in r.overrides}) > 1]
    if len(varying) == 1:
        return ABLATION_KEYS[varying[0]]
    if len(varying) > 1:
        raise ValueError(f"cannot infer the table: the sweep varies {', '.join(varying)}; pass --table")
    benches = {r.reported_as for r in runs}
    if benches == {"REAL275"}:
        return "table1"
    if benches == {"CAMERA25"}:
        return "table2"
    if benches == {"HouseCat6D"}:
        return "housecat6d"
    raise ValueError(
        "cannot infer the table of this sweep (no `table` in metrics.json, no experiment_table, "
        "no ablation key varied, dataset not REAL275/CAMERA25/HouseCat6D); pass --table table1..table7"
    )


def _identity(run: Run, row_key: str | None) -> tuple[tuple[str, str], ...]:
    """What defines a cell: every override except the seed (and the table's row key)."""
    return tuple(sorted((k, v) for k, v in run.overrides.items() if k not in ("seed", row_key)))


def _cell(values: list[float], paper: float | None) -> Cell:
    if not values:
        return Cell(paper=paper)
    mean = statistics.fmean(values)
    std = statistics.stdev(values) if len(values) > 1 else None
    return Cell(paper=paper, mean=mean, std=std, n=len(values))


def build_table(runs: Sequence[Run], table: str | int | None = None, source: str | Path = "") -> Table:
    """Our runs beside one of the paper's tables (``table`` inferred when None; see :func:`infer_table`).

    Raises ValueError for an unknown table, for runs on several benchmarks, and when jobs that fall in the
    same cell differ in more than their seed.
    """
    runs = list(runs)
    if not runs:
        raise ValueError("no runs to tabulate")
    tid = normalize_table_id(table) if table is not None else infer_table(runs)
    spec = paper_table(tid)
    row_key = spec["row_key"]
    if not source:
        parents = {str(r.path.parent) for r in runs}
        source = parents.pop() if len(parents) == 1 else ""

    paper_rows, groups = _group_runs(runs, spec)
    _check_groups(tid, groups, row_key)

    datasets = sorted({r.dataset for r in runs if r.dataset})
    benchmarks = sorted({str(r.reported_as) for r in runs if r.dataset})
    if len(benchmarks) > 1:
        raise ValueError(f"the sweep mixes datasets ({', '.join(datasets)}); tabulate each separately")

    rows = []
    for prow in paper_rows:
        members = sorted(groups.get(prow["key"], []), key=lambda r: _job_order(r.path))
        cells = {
            m: _cell(
                [100.0 * r.metrics[f"mean/{m}"] for r in members if r.ok and f"mean/{m}" in r.metrics],
                prow["values"].get(m),
            )
            for m in spec["metrics"]
        }
        label = OURS_LABEL if row_key is None else prow["label"]
        rows.append(Row(key=prow["key"], label=label, cells=cells, runs=members, in_paper=not prow.get("extra")))
    return Table(
        id=tid,
        caption=spec["caption"],
        paper_dataset=spec["dataset"],
        row_header=spec["row_header"],
        row_key=row_key,
        metrics=list(spec["metrics"]),
        rows=rows,
        datasets=datasets,
        benchmarks=benchmarks,
        context=spec["rows"] if row_key is None else [],
        source=str(source),
    )


def _group_runs(runs: list[Run], spec: dict) -> tuple[list[dict], dict[str, list[Run]]]:
    """The table's rows (the paper's, then values of ours only, in number order) and the runs of each row key."""
    row_key = spec["row_key"]
    if row_key is None:  # tables 1/2: every job is ours
        paper_rows = [r for r in spec["rows"] if r["key"] == spec["ours_row"]]
        groups: dict[str, list[Run]] = {paper_rows[0]["key"]: runs}
    else:
        paper_rows = spec["rows"]
        groups = {}
        known = {r["key"] for r in paper_rows}
        for run in runs:
            key = run.value(row_key, spec["default"])
            groups.setdefault(str(key), []).append(run)  # a str: tables 3-7 have a default row key
        extra = [k for k in groups if k not in known]  # values the paper did not run: rows of ours only
        extra.sort(key=lambda k: (float(k), k) if _is_number(k) else (math.inf, k))
        paper_rows = [*paper_rows, *({"key": k, "label": k, "values": {}, "extra": True} for k in extra)]
    return paper_rows, groups


def _check_groups(tid: str, groups: dict[str, list[Run]], row_key: str | None) -> None:
    """Raises ValueError when the jobs of a row differ in more than their seed."""
    for key, members in groups.items():
        ids = {_identity(r, row_key) for r in members}
        if len(ids) > 1:
            detail = "; ".join(" ".join(f"{k}={v}" for k, v in i) or "(none)" for i in sorted(ids))
            raise ValueError(
                f"{tid} row {key}: its jobs differ in more than the seed (overrides: {detail}); "
                f"tabulate them separately or pass a sweep of one setting"
            )


def _released_lines(benchmark: str, metrics: list[str]) -> list[str]:
    """The released code's README rows (ResNet and DINOv2 backbones) for the benchmark of Tables 1/2."""
    try:
        released = released_results(benchmark)
    except KeyError:
        return []
    lines = ["", f"The released code's README on {benchmark} (the extended AG-Pose, %):", ""]
    lines.append(_md_row(["backbone"] + [METRIC_LABELS.get(m, m) for m in metrics]))
    lines.append(_md_row(["---"] * (len(metrics) + 1)))
    for backbone, values in released.items():
        lines.append(_md_row([backbone] + [_num(values.get(m)) for m in metrics]))
    return lines


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# --------------------------------------------------------------------------------------------- plot
def _or_nan(value: float | None) -> float:
    return math.nan if value is None else value


def plot_table(table: Table, path: str | Path) -> Path:
    """A PNG of the table: per metric ours (error bars: std over seeds) beside the paper.

    Tables 4 and 7 (numeric keys) are lines against N_kpt / K; the others grouped bars per row.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, ax = plt.subplots(figsize=(max(7.0, 1.6 * len(table.rows) + 3.0), 4.2))
    ours_tag = "ours (synthetic)" if table.synthetic else "ours"
    numeric = table.row_key in ("kpt", "K")
    for i, m in enumerate(table.metrics):
        color = colors[i % len(colors)]
        label = METRIC_LABELS.get(m, m)
        mean = [_or_nan(r.cells[m].mean) for r in table.rows]
        std = [r.cells[m].std or 0.0 for r in table.rows]
        paper = [_or_nan(r.cells[m].paper) for r in table.rows]
        if numeric:
            x = [float(r.key) for r in table.rows]
            ax.errorbar(x, mean, yerr=std, color=color, marker="o", capsize=3, label=f"{label} {ours_tag}")
            ax.plot(x, paper, color=color, marker="s", linestyle="--", alpha=0.6, label=f"{label} paper")
        else:
            width = 0.8 / (2 * len(table.metrics))
            x = [j + (2 * i) * width - 0.4 + width / 2 for j in range(len(table.rows))]
            ax.bar(x, mean, width, yerr=std, color=color, capsize=2, label=f"{label} {ours_tag}")
            ax.bar(
                [v + width for v in x],
                paper,
                width,
                color=color,
                alpha=0.35,
                hatch="//",
                edgecolor=color,
                label=f"{label} paper",
            )
    if numeric:
        ax.set_xticks([float(r.key) for r in table.rows], [r.key for r in table.rows])
    else:
        ax.set_xticks(range(len(table.rows)), [r.label for r in table.rows])
    ax.set_xlabel(table.row_header)
    ax.set_ylabel("mAP (%)")
    ax.set_title(table.title, fontsize=9, wrap=True)
    if (w := table.warning()) is not None:
        fig.text(0.5, 0.01, w, ha="center", fontsize=7, color="tab:red")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(path, format="png", dpi=120)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------- CLI
def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m agpose.tables", description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep_dir", type=Path, help="a Hydra multirun folder (one subfolder per job)")
    parser.add_argument(
        "--table", help=f"which table ({', '.join(TABLE_IDS + RELEASED_TABLE_IDS)}); inferred when omitted"
    )
    parser.add_argument("--format", choices=("markdown", "csv"), default="markdown", help="what to print")
    parser.add_argument("--out", type=Path, help="where <table>.csv/.md/.png go (default: SWEEP_DIR)")
    parser.add_argument("--plot", action="store_true", help="also save <table>.png (needs matplotlib)")
    args = parser.parse_args(argv)
    try:
        if args.table is not None:
            normalize_table_id(args.table)  # fail before reading the sweep
        runs = collect_runs(args.sweep_dir)
        table = build_table(runs, args.table, source=args.sweep_dir)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    out = args.out or args.sweep_dir
    out.mkdir(parents=True, exist_ok=True)
    md, text_csv = table.to_markdown(), table.to_csv()
    (out / f"{table.id}.md").write_text(md, encoding="utf-8")
    (out / f"{table.id}.csv").write_text(text_csv, encoding="utf-8")
    written = [out / f"{table.id}.csv", out / f"{table.id}.md"]
    if args.plot:
        try:
            written.append(plot_table(table, out / f"{table.id}.png"))
        except ImportError:
            parser.error("--plot needs matplotlib: pip install matplotlib")
    sys.stdout.write(md if args.format == "markdown" else text_csv)
    print(f"wrote {', '.join(map(str, written))}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
