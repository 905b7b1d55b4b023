"""Offline decoding of a recorded CAN log through the same decoder the daemon runs."""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from drivers.skin_can.decoder import Counters, SkinDecoder, UnitSpec

__all__ = ["ReplayResult", "candump_error_channels", "replay_log"]

#: SocketCAN's error-frame flags in a candump identifier (linux/can.h, linux/can/error.h)
_CAN_ERR_FLAG = 0x20000000
_CAN_ERR_BUSERROR = 0x00000080


@dataclass(frozen=True)
class ReplayResult:
    """Outcome of :func:`replay_log`.

    Attributes:
        counters: The spec's counters over the whole log.
        sensors_seen: Configured sensors that got at least one reading.
        units_seen: Configured units that had at least one frame accepted.

    """

    counters: Counters
    sensors_seen: int
    units_seen: int

    def to_json(self) -> dict[str, Any]:
        """Return the spec's JSON object ``{"counters": {...}, "sensors_seen", "units_seen"}``."""
        return {
            "counters": self.counters.as_dict(),
            "sensors_seen": self.sensors_seen,
            "units_seen": self.units_seen,
        }


def candump_error_channels(path: Path) -> deque[str | int]:
    """The channels of a candump log's error-frame lines, in file order.

    python-can's candump reader yields error frames without their channel (``channel=None``),
    although each line names it (``(t) skin0 20000080#...``). Replaying one bus of a multi-bus log
    filters by channel, so those frames would be neither decoded nor counted. This reads the
    channel back from the lines that reader turns into error frames: the identifier has
    ``CAN_ERR_FLAG`` and ``CAN_ERR_BUSERROR`` set, with or without data after ``#``. A channel of
    digits is an int, as python-can gives it. Lines it cannot parse are left to python-can.
    """
    out: deque[str | int] = deque()
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            parts = line.split()
            if len(parts) < 3 or "#" not in parts[2]:
                continue
            try:
                can_id = int(parts[2].split("#", 1)[0], 16)
            except ValueError:
                continue
            if can_id & _CAN_ERR_FLAG and can_id & _CAN_ERR_BUSERROR:
                ch = parts[1]
                out.append(int(ch) if ch.isdigit() else ch)
    return out


def replay_log(
    path: str | Path,
    units: Sequence[UnitSpec],
    stale_after: float = 0.060,
    channel: object = None,
) -> ReplayResult:
    """Decode a recorded bus log and return its counters.

    Any format ``can.LogReader`` reads (chosen by suffix: .asc, .blf, .log (candump), .trc,
    .csv, ...). Each frame is fed with its own timestamp, s. Note that ASC keeps only
    millisecond precision.

    Args:
        path: The log file.
        units: The units on the recorded bus.
        stale_after: Staleness window, s (as for the daemon).
        channel: If not None, only frames whose ``msg.channel`` equals this are decoded (for
            logs of several buses); others are skipped and not counted. The error frames of a
            candump log count on the channel their line names (:func:`candump_error_channels`).

    Returns:
        The counters and the number of sensors and units seen.

    Raises:
        FileNotFoundError: If ``path`` does not exist or is not a file.
        ValueError: If the file's format is not supported or it cannot be parsed, or the unit
            configuration is invalid.

    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"CAN log not found: {p}")
    if not p.is_file():
        raise FileNotFoundError(f"CAN log is not a regular file: {p}")
    specs = tuple(units)
    n_total = max((u.first_index + u.n_sensors for u in specs), default=0)
    decoder = SkinDecoder(specs, n_total, stale_after=stale_after)
    feed = decoder.feed
    try:
        reader = can.LogReader(p)
    except OSError:
        raise
    except Exception as exc:  # unknown suffix (ValueError), bad header (e.g. BLFParseError)
        raise ValueError(f"cannot read CAN log {p}: {type(exc).__name__}: {exc}") from exc
    error_channels = (
        candump_error_channels(p)
        if channel is not None and isinstance(reader, can.CanutilsLogReader)
        else deque()
    )
    try:
        with reader:
            for msg in reader:
                ch = msg.channel
                if ch is None and msg.is_error_frame and error_channels:
                    ch = error_channels.popleft()
                if channel is not None and ch != channel:
                    continue
                feed(msg, msg.timestamp)
    except OSError:
        raise
    except Exception as exc:
        raise ValueError(f"cannot parse CAN log {p}: {type(exc).__name__}: {exc}") from exc
    return ReplayResult(
        counters=decoder.counters.copy(),
        sensors_seen=decoder.sensors_seen(),
        units_seen=decoder.units_seen(),
    )
