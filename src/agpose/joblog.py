"""The job log and the console: one stream of messages, third-party noise left out.

Hydra configures logging for a job: a console handler and ``<run dir>/<train|eval>.log``. Lightning's own
messages (device summary, seed, "fit stopped"), Python warnings, the metric tables and the epoch summaries
all go through :mod:`logging`, so the job log holds what the console shows (less the live progress bar).
:func:`setup` is called first thing in the Hydra entry points (``agpose.train``, ``agpose.eval``).
"""

from __future__ import annotations

import logging
import re
import warnings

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


def to_job_log(level: int, message: str) -> None:
    """Write ``message`` to the job log files only (``train.log``), not to the console: for a message the
    console shows another way (the ``error:`` line of bad input)."""
    record = logging.getLogger("agpose").makeRecord("agpose", level, __file__, 0, message, (), None)
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler):
            handler.handle(record)
