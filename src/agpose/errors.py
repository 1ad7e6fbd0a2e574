"""The errors a user can fix: bad input, reported as one line that names the file or key and the fix.

Every entry point (``agpose.train``, ``agpose.eval``, ``agpose.predict``, ``agpose.metrics``,
``agpose.data.prepare``, ``agpose.data.synthetic``, ``agpose.tables``, ``agpose.curves``) prints ``error: <message>`` and exits
with status 2 on an :class:`InputError`, without a traceback; any other exception is a bug and keeps its
traceback. Inside a Hydra multirun the job is marked failed (``metrics.json``) and the sweep goes on; it ends
with one ``error:`` line per failed job and exit status 2 (``sweep_report.SweepReport``).
"""

from __future__ import annotations

from typing import Literal, get_args

#: What to do with bad input met while running (a bad frame, a non-finite loss): stop with the error, or skip
#: it and count it; ``data.on_bad_frame``, ``data.on_bad_test_frame``, ``model.on_nonfinite_loss``.
OnBad = Literal["raise", "skip"]
ON_BAD: tuple[str, ...] = get_args(OnBad)


class InputError(ValueError):
    """Bad input: a file, a folder, a config value. The message names it and says how to fix it."""


class ConfigError(InputError):
    """A bad configuration value (the message names the key, e.g. ``kpt=0: ...``)."""


class CheckpointError(InputError):
    """A checkpoint file that is missing, unreadable, truncated or of another tool."""
