"""Logging for every command: one console format on stderr, syslog priorities under systemd.

:func:`configure` runs once at CLI start. Lines read ``LEVEL name: message``. When stderr is
the journal (``$JOURNAL_STREAM`` names stderr's ``device:inode``, as systemd sets it for a
service), each line starts with ``<N>``, the syslog priority journald parses (debug 7, info 6,
warning 4, error 3, critical 2), so ``journalctl -p warning`` filters them.

The level applies to skind's own packages (``skind``, ``hal``, ``drivers``); other libraries
log at warning and above. The loop thread logs only rare events (a fault, a limiter error);
a record below the level is dropped before it is formatted.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Mapping
from typing import TextIO

from skind.errors import SkindError

__all__ = ["ENV_VAR", "LEVELS", "configure", "journal_stream", "priority"]

#: the level names accepted by ``--log-level`` and ``$SKIND_LOG_LEVEL``
LEVELS: dict[str, int] = {
    "debug": logging.DEBUG,
    "info": logging.INFO,
    "warning": logging.WARNING,
    "error": logging.ERROR,
}
#: environment variable read when ``--log-level`` is not given
ENV_VAR = "SKIND_LOG_LEVEL"
DEFAULT_LEVEL = "info"
#: loggers that take the chosen level
PACKAGES = ("skind", "hal", "drivers")
FORMAT = "%(levelname)s %(name)s: %(message)s"


def priority(levelno: int) -> int:
    """Syslog priority of a logging level: critical 2, error 3, warning 4, info 6, debug 7."""
    if levelno >= logging.CRITICAL:
        return 2
    if levelno >= logging.ERROR:
        return 3
    if levelno >= logging.WARNING:
        return 4
    if levelno >= logging.INFO:
        return 6
    return 7


class JournalFormatter(logging.Formatter):
    """``FORMAT`` with ``<N>`` before every line, so a traceback keeps its record's priority."""

    def format(self, record: logging.LogRecord) -> str:
        """The record formatted, each line prefixed with its syslog priority."""
        prefix = f"<{priority(record.levelno)}>"
        return prefix + super().format(record).replace("\n", "\n" + prefix)


class StderrHandler(logging.StreamHandler[TextIO]):
    """Writes to the ``sys.stderr`` of the moment (a test or a caller may replace it)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    def emit(self, record: logging.LogRecord) -> None:
        """Emit on the current ``sys.stderr``."""
        self.stream = sys.stderr
        super().emit(record)


def journal_stream(environ: Mapping[str, str], stream: TextIO) -> bool:
    """True when ``stream`` is the journal: ``$JOURNAL_STREAM`` is its ``device:inode``.

    systemd sets the variable for a service whose stderr goes to journald; a child whose
    stderr was redirected inherits it, hence the check against the stream itself.
    """
    value = environ.get("JOURNAL_STREAM", "")
    dev, sep, ino = value.partition(":")
    if not sep or not dev.isdigit() or not ino.isdigit():
        return False
    try:
        st = os.fstat(stream.fileno())
    except (AttributeError, OSError, ValueError):  # no file descriptor behind the stream
        return False
    return st.st_dev == int(dev) and st.st_ino == int(ino)


def resolve_level(flag: str | None, environ: Mapping[str, str]) -> str:
    """The level name: ``--log-level``, else ``$SKIND_LOG_LEVEL``, else ``info``.

    Raises:
        SkindError: the environment variable names no level.

    """
    if flag is not None:
        return flag
    value = environ.get(ENV_VAR, "").strip().lower()
    if not value:
        return DEFAULT_LEVEL
    if value not in LEVELS:
        raise SkindError(f"{ENV_VAR}={environ[ENV_VAR]!r}: expected one of {', '.join(LEVELS)}")
    return value


def configure(flag: str | None = None, environ: Mapping[str, str] | None = None) -> int:
    """Install the one stderr handler on the root logger; return the level chosen.

    Calling it again replaces the handler it installed before (tests run several commands in
    one process).
    """
    env = os.environ if environ is None else environ
    level = LEVELS[resolve_level(flag, env)]
    handler = StderrHandler()
    journal = journal_stream(env, sys.stderr)
    handler.setFormatter(JournalFormatter(FORMAT) if journal else logging.Formatter(FORMAT))
    root = logging.getLogger()
    for old in [h for h in root.handlers if isinstance(h, StderrHandler)]:
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(max(level, logging.WARNING))
    for name in PACKAGES:
        logging.getLogger(name).setLevel(level)
    return level
