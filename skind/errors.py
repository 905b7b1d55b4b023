"""The skind error hierarchy: exceptions by phase, each carrying the data that explains it.

The root, :class:`SkindError`, is defined in :mod:`hal.errors` (hal cannot import skind) so that
the HAL's errors derive from it too.
"""

from __future__ import annotations

from pathlib import Path

from hal.errors import (
    HalError,
    HardwareInitError,
    HardwareOperationError,
    HardwareTimeoutError,
    SkindError,
)

__all__ = [
    "ConfigError",
    "GoalError",
    "HalError",
    "HardwareInitError",
    "HardwareOperationError",
    "HardwareTimeoutError",
    "SkindError",
    "SolverError",
]


class ConfigError(SkindError, ValueError):
    """A configuration file (or value) is invalid.

    Attributes:
        path: the file that holds the bad value (None for values built in code).
        key: dotted key of the bad value, e.g. ``loop.rate_hz``.
        problem: what is wrong and what was expected.
    """

    def __init__(self, path: Path | str | None, key: str, problem: str) -> None:
        self.path = None if path is None else str(path)
        self.key = key
        self.problem = problem
        where = f"{self.path}: " if self.path else ""
        super().__init__(f"{where}{key}: {problem}")


class GoalError(SkindError, ValueError):
    """A goal request was refused; the message is sent back to the client."""


class SolverError(SkindError):
    """A QP solve failed; carries the solver status text."""

    def __init__(self, status: str, detail: str = "") -> None:
        self.status = status
        super().__init__(f"QP solve failed: {status}{': ' + detail if detail else ''}")
