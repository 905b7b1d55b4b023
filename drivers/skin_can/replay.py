"""Offline decoding of a recorded CAN log through the same decoder the daemon runs."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from drivers.skin_can.decoder import Counters, SkinDecoder, UnitSpec

__all__ = ["ReplayResult", "replay_log"]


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
            logs of several buses); others are skipped and not counted.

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
    try:
        with reader:
            for msg in reader:
                if channel is not None and msg.channel != channel:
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
