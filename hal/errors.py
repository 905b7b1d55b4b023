"""The error root of skind and its HAL, and the HAL's errors by phase.

The root lives here because hal never imports skind; :mod:`skind.errors` re-exports it, so one
``except SkindError`` catches both the HAL's errors and skind's own.
"""

from __future__ import annotations


class SkindError(Exception):
    """Root of every error skind and its HAL raise on purpose."""


class HalError(SkindError):
    """Root of the errors a HAL backend raises outside the cycle."""


class HardwareInitError(HalError):
    """A backend could not be configured or activated (the message names backend and cause)."""


class HardwareOperationError(HalError):
    """A backend failed while running (inside the loop this is a status, not an exception)."""


class HardwareTimeoutError(HardwareOperationError, TimeoutError):
    """A backend did not answer in time."""


class UnknownBackendError(HalError, KeyError):
    """No backend of that name is registered; the message lists the known ones."""

    def __init__(self, name: str, known: list[str]) -> None:
        self.backend = name
        self.known = known
        super().__init__(f"unknown HAL backend {name!r}; known backends: {', '.join(known)}")

    def __str__(self) -> str:
        return str(self.args[0])
