"""The job log and the console: one stream of messages, third-party noise left out.

Hydra configures logging for a job: a console handler and ``<run dir>/<train|eval>.log``. Lightning's own
messages (device summary, seed, "fit stopped"), Python warnings, the metric tables and the epoch summaries
all go through :mod:`logging`, so the job log holds what the console shows (less the live progress bar).
:func:`setup` is called first thing in the Hydra entry points (``agpose.train``, ``agpose.eval``).
Under DDP, rank 0 writes the job log; the other processes print only their warnings and errors, and write their
errors alone (see :func:`errors_only`).
"""

from __future__ import annotations

import logging
import re
import warnings
from pathlib import Path

from lightning.pytorch.utilities import rank_zero_only

#: Messages of other packages that a user of agpose cannot act on (a regex each, matched anywhere).
NOISE: tuple[str, ...] = (
    r"💡 Tip:",  # Lightning's adverts for its cloud loggers and model registry
    r"isinstance\(treespec, LeafSpec\)",  # Lightning's own use of a deprecated torch pytree API
    r"TPU available: |HPU available: |IPU available: ",  # accelerators this project never uses
    r"does not have many workers",  # the demo and the tests load in the main process on purpose
    r"The number of training batches \(\d+\) is smaller than the logging interval",  # short runs
    r"Checkpoint directory .* exists and is not empty",  # a resumed run writes into its own folder
    r"pkg_resources is deprecated",
    r"`torch\.cuda\.amp\.\w+\(args\.\.\.\)` is deprecated",
    r"You are using `torch\.load` with `weights_only=False`",
    r"Consider setting `persistent_workers=True`",
)
_NOISE = re.compile("|".join(NOISE))


class DropNoise(logging.Filter):
    """Drop the records whose message matches :data:`NOISE`."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not _NOISE.search(record.getMessage())


def setup() -> None:
    """Route Lightning's loggers and Python warnings into the handlers Hydra set up, minus the noise.

    Lightning gives its loggers a console handler of their own (and no propagation) when it is imported
    before logging is configured, so their messages missed the job log; here they propagate to the root
    logger instead, which writes to the console and to the job log.
    """
    for pattern in NOISE:  # the known third-party warnings; every other warning is still shown
        warnings.filterwarnings("ignore", message=f".*{pattern}")
    logging.captureWarnings(True)
    for name in ("lightning", "lightning.pytorch", "lightning.fabric", "torchmetrics", "py.warnings"):
        logger = logging.getLogger(name)
        for handler in list(logger.handlers):
            logger.removeHandler(handler)
        logger.propagate = True
    # a filter on a handler sees the records of every logger (one on a logger only that logger's own)
    for handler in logging.getLogger().handlers:
        if not any(isinstance(f, DropNoise) for f in handler.filters):
            handler.addFilter(DropNoise())
    # the rank, which Lightning reads from the environment on import (LOCAL_RANK of the processes it launches, RANK)
    if rank_zero_only.rank > 0:  # type: ignore[attr-defined]  # Lightning sets .rank on the decorator
        errors_only()


def errors_only() -> None:
    """Quiet a DDP process other than rank 0, whose messages repeat rank 0's: its console shows its warnings and
    errors only, and its job log file holds its errors only, opened at the first one.

    Lightning runs each process it launches as a Hydra job named ``train_ddp_process_<rank>``, whose job log Hydra
    has just created empty: it is removed, and appears again only when that process fails, holding why (what
    ``agpose.tables`` reads when a job left no metrics.json). A job log named otherwise (torchrun or srun start
    each process as a Hydra job of its own, ``train.log``) is kept, and gets this process's errors only.
    """
    root = logging.getLogger()
    for handler in list(root.handlers):
        if not isinstance(handler, logging.FileHandler):
            handler.setLevel(max(handler.level, logging.WARNING))
            continue
        root.removeHandler(handler)
        handler.close()
        path = Path(handler.baseFilename)
        if "_ddp_process_" in path.name and path.is_file() and not path.stat().st_size:
            path.unlink()
        errors = logging.FileHandler(path, delay=True)
        errors.setLevel(logging.ERROR)
        errors.setFormatter(handler.formatter)
        for noise in handler.filters:
            errors.addFilter(noise)
        root.addHandler(errors)


def to_job_log(level: int, message: str) -> None:
    """Write ``message`` to the job log files only (``train.log``), not to the console: for a message the
    console shows another way (the ``error:`` line of bad input)."""
    record = logging.getLogger("agpose").makeRecord("agpose", level, __file__, 0, message, (), None)
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler):
            handler.handle(record)
