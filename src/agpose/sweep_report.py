"""The end of a Hydra multirun: :class:`SweepReport` (``conf/hydra/default.yaml``) prints its folder, one ``error:``
line per failed job, and exits with status 2 (bad input) or 1."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig


class SweepReport(Callback):
    """Hydra callback of a multirun (``conf/hydra/default.yaml``), run by the process that launched it:
    prints the sweep folder at start and at end, then one ``error:`` line per failed job (its folder and
    the error of its metrics.json) and exits with status 2 if every failed job failed on bad input, else 1 (as
    a single run would). It reads the job folders, whatever the launcher."""

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        print(f"sweep folder: {config.hydra.sweep.dir}", flush=True)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep = Path(str(config.hydra.sweep.dir))
        failed = failed_jobs(sweep, f"{config.hydra.job.name}.log")
        jobs = len(sweep_jobs(sweep))
        print(
            f"sweep folder: {sweep} ({jobs} jobs, {jobs - len(failed)} completed, {len(failed)} failed; "
            f"its table: python -m agpose.tables {sweep})",
            flush=True,
        )
        for folder, error, _ in failed:
            print(f"error: job {folder.name} ({folder}): {error}", file=sys.stderr, flush=True)
        if failed:
            raise SystemExit(2 if all(kind == "input" for _, _, kind in failed) else 1)


def sweep_jobs(sweep: Path) -> list[tuple[Path, float]]:
    """The job folders of the sweep last run in ``sweep``, in job order, and the time it started: those whose
    ``.hydra/overrides.yaml`` is no older than its ``multirun.yaml`` (folders left by an earlier sweep into
    the same folder are not counted)."""
    marker = sweep / "multirun.yaml"
    start = marker.stat().st_mtime - 1 if marker.is_file() else 0.0
    jobs = [p for p in sweep.iterdir() if _mtime(p / ".hydra" / "overrides.yaml") >= start]
    jobs.sort(key=lambda p: (not p.name.isdigit(), int(p.name) if p.name.isdigit() else 0, p.name))
    return [(p, start) for p in jobs]


def _mtime(path: Path) -> float:
    return path.stat().st_mtime if path.is_file() else -1.0


def failed_jobs(sweep: Path, log_name: str) -> list[tuple[Path, str, str]]:
    """The failed jobs of a sweep folder, their errors and the kind (``input``: bad input; ``exception``: any
    other): status failed in metrics.json, or no metrics.json written by this sweep (an ``exception``)."""
    failed = []
    for folder, start in sweep_jobs(sweep):
        path = folder / "metrics.json"
        if _mtime(path) < start:
            failed.append(
                (folder, f"no metrics.json: the job stopped before its end (see {folder / log_name})", "exception")
            )
            continue
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            failed.append((folder, f"{path} is not readable ({err})", "exception"))
            continue
        if record.get("status") != "completed":
            error = str(record.get("error") or f"status {record.get('status')}")
            failed.append((folder, error, str(record.get("error_kind", "exception"))))
    return failed
