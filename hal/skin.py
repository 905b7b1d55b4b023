"""The skin source: the daemon's receive side of the skin's CAN buses.

:class:`SkinSource` opens one python-can bus per configured skin bus, decodes each with its own
:class:`~drivers.skin_can.decoder.SkinDecoder` into one pair of shared per-sensor arrays
(``raw_mm``: raw distance codes, ``t_rx``: receive times on the loop clock) and, once per cycle,
drains every bus without blocking. It knows nothing of geometry: turning codes into points is
the localizer's job (skind), and it never raises into the loop.

Draining reads every bus through python-can's public API only: ``bus.recv(timeout=0)`` until
it finds nothing (:meth:`~drivers.skin_can.reader.BusReader.drain`), so one ``recv`` per frame
plus one final, empty ``recv`` per bus and cycle, bounded by ``max_frames_per_poll``.

This module also re-exports the driver types the rest of skind needs (``UnitSpec``,
``Counters``, ``replay_log``, ...), so that skind reaches the CAN driver only through the HAL.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import cast

import can
import numpy as np
from numpy.typing import NDArray

from drivers.skin_can import (
    DIST_FAULT,
    DIST_FREE,
    DIST_MAX_MM,
    BusReader,
    Counters,
    ReplayResult,
    SkinDecoder,
    UnitSpec,
    replay_log,
)
from hal.errors import HardwareInitError
from hal.types import FloatArray

__all__ = [
    "DIST_FAULT",
    "DIST_FREE",
    "DIST_MAX_MM",
    "BusFactory",
    "Counters",
    "ReplayResult",
    "SkinBusSpec",
    "SkinSource",
    "UnitSpec",
    "open_bus",
    "replay_log",
]

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SkinBusSpec:
    """One skin bus in plain types (built by skind from its layout).

    Attributes:
        name: the bus's name in the layout (for diagnostics).
        interface: python-can interface (``virtual``, ``socketcan``, ...).
        channel: python-can channel.
        bitrate: bit rate (bit/s); passed to interfaces that configure it.
        units: the units on this bus with their global sensor index ranges.

    """

    name: str
    interface: str
    channel: str
    bitrate: int
    units: tuple[UnitSpec, ...]


BusFactory = Callable[[SkinBusSpec], can.BusABC]
"""Opens the python-can bus of a :class:`SkinBusSpec` (raises ``can.CanError``/``OSError``)."""


def open_bus(spec: SkinBusSpec) -> can.BusABC:
    """Open ``spec``'s bus with python-can (the default :data:`BusFactory`)."""
    return can.Bus(channel=spec.channel, interface=spec.interface, bitrate=spec.bitrate)


class SkinSource:
    """Receives every skin bus into shared per-sensor arrays; ``poll`` never raises.

    Template method: :meth:`poll` owns the receive time (``now``, the loop clock) and the
    staleness bookkeeping; subclasses (a scripted source in tests, another transport) override
    only :meth:`_drain`.

    Attributes:
        buses: the bus specs, in order.
        n_sensors: length of the per-sensor arrays (all buses).
        stale_after: a reading older than this (s) is stale.
        raw_mm: ``uint16 (n_sensors,)``: last accepted distance code per sensor (mm,
            ``DIST_FREE``, ``DIST_FAULT``); ``DIST_FAULT`` before the first frame.
        t_rx: ``float64 (n_sensors,)``: loop time (s) the code was received, ``-inf`` never.
        stale_mask: ``bool (n_sensors,)``: readings older than ``stale_after`` at the last
            poll's ``now``, or never received (computed when read, into one preallocated
            array: off the hot path).
        n_stale: ``stale_mask``'s count (computed when read).
        last_rx: ``float64 (n_buses,)``: loop time (s) a frame was last read on each bus.
        decoders: one decoder per bus (same order as ``buses``).
        poll_errors: exceptions caught inside :meth:`poll` (the loop never sees them).
        last_error: text of the most recent such exception, or None.

    """

    def __init__(
        self,
        buses: Sequence[SkinBusSpec],
        n_sensors: int,
        stale_after: float = 0.060,
        max_frames_per_poll: int = 512,
        bus_factory: BusFactory = open_bus,
    ) -> None:
        """Validate the buses and allocate the arrays; no bus is opened before :meth:`open`.

        Raises:
            ValueError: a unit configuration is invalid (from the decoder, naming it).

        """
        self.buses = tuple(buses)
        self.n_sensors = int(n_sensors)
        self.stale_after = float(stale_after)
        self.max_frames_per_poll = int(max_frames_per_poll)
        self._factory = bus_factory
        self.raw_mm: NDArray[np.uint16] = np.full(self.n_sensors, DIST_FAULT, dtype=np.uint16)
        self.t_rx: FloatArray = np.full(self.n_sensors, -np.inf)
        self.decoders = [
            SkinDecoder(b.units, self.n_sensors, self.stale_after, self.raw_mm, self.t_rx)
            for b in self.buses
        ]
        self._unit_row: dict[tuple[int, int], tuple[SkinDecoder, int]] = {}
        for bi, dec in enumerate(self.decoders):
            for uid, row in dec.unit_index.items():
                self._unit_row[(bi, uid)] = (dec, row)
        self._stale_mask = np.ones(self.n_sensors, dtype=bool)
        self._now = math.nan  # before the first poll: every reading is stale
        self._age = np.empty(self.n_sensors)
        self.last_rx = np.full(len(self.buses), -np.inf)
        self._last_rx_mv = cast("memoryview[float]", self.last_rx.data)
        self.readers: list[BusReader] = []
        self.poll_errors = 0
        self.last_error: str | None = None
        self._closed = False

    # -- lifecycle ---------------------------------------------------------------------------
    def open(self) -> None:
        """Open every bus.

        Raises:
            HardwareInitError: a bus cannot be opened (the message names it); buses already
                opened are closed again.

        """
        if self.readers:
            return
        for spec, dec in zip(self.buses, self.decoders, strict=True):
            try:
                bus = self._factory(spec)
            except Exception as exc:  # can.CanError, OSError, ImportError of an interface
                self.close()
                raise HardwareInitError(
                    f"skin bus {spec.name!r} ({spec.interface} channel {spec.channel!r}) cannot "
                    f"be opened: {type(exc).__name__}: {exc}"
                ) from exc
            self.readers.append(BusReader(bus, dec))
        self._closed = False

    def close(self) -> None:
        """Shut every bus down; safe to call twice."""
        for r in self.readers:
            r.close()
        self.readers = []
        self._closed = True

    def __enter__(self) -> SkinSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the cycle ---------------------------------------------------------------------------
    def poll(self, now: float) -> int:
        """Drain every bus, stamping frames with ``now`` (s); the staleness refers to ``now``.

        Args:
            now: the loop clock (s); with a SIM clock, simulated time.

        Returns:
            Frames read this call (accepted or dropped), 0 after an internal error.

        """
        self._now = now
        try:
            return self._drain(now)
        except Exception as exc:  # never into the loop
            self.poll_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return 0

    def _drain(self, now: float) -> int:
        """Read what arrived on every bus into the decoders (the hook); return frames read."""
        total = 0
        limit = self.max_frames_per_poll
        last_rx = self._last_rx_mv
        for i, r in enumerate(self.readers):
            k = r.drain(now, limit)
            if k:
                last_rx[i] = now
                total += k
        return total

    @property
    def stale_mask(self) -> NDArray[np.bool_]:
        """``bool (n_sensors,)``: readings older than ``stale_after`` at the last poll's time."""
        np.subtract(self._now, self.t_rx, out=self._age)
        # NaN ages (a NaN clock) are stale too: "not fresh", as the localizer reads them
        np.less_equal(self._age, self.stale_after, out=self._stale_mask)
        np.logical_not(self._stale_mask, out=self._stale_mask)
        return self._stale_mask

    @property
    def n_stale(self) -> int:
        """Readings older than ``stale_after`` at the last poll's time, or never received."""
        return int(np.count_nonzero(self.stale_mask))

    # -- queries (off the hot path) ----------------------------------------------------------
    def counters(self) -> Counters:
        """Return the spec's counters summed over every bus (a new object)."""
        total = Counters()
        for d in self.decoders:
            total.add(d.counters)
        return total

    def bus_counters(self) -> dict[str, dict[str, int]]:
        """Return the spec's counters per bus name."""
        pairs = zip(self.buses, self.decoders, strict=True)
        return {b.name: d.counters.as_dict() for b, d in pairs}

    def bus_errors(self) -> int:
        """Exceptions raised by the interfaces' ``recv`` (not frames), over every bus."""
        return sum(r.bus_errors for r in self.readers)

    def quiet_buses(self, now: float) -> list[str]:
        """Names of the buses on which no frame was read for more than ``stale_after``."""
        return [
            b.name
            for i, b in enumerate(self.buses)
            if now - float(self.last_rx[i]) > self.stale_after
        ]

    def imu(self, bus: int, unit_id: int) -> tuple[FloatArray, FloatArray, float]:
        """Latest IMU sample of a unit, in the unit's frame.

        Args:
            bus: index of the unit's bus in :attr:`buses`.
            unit_id: the unit's id on that bus.

        Returns:
            ``(accel (3,) m/s^2, gyro (3,) rad/s, t)``: views into the decoder's arrays (NaN
            before the first frame) and the loop time (s) of the newest of the two, or -inf.

        Raises:
            KeyError: no such unit.

        """
        dec, row = self._unit_row[(bus, unit_id)]
        return dec.imu_accel[row], dec.imu_gyro[row], float(dec.imu_t[row])

    def status(self, bus: int, unit_id: int) -> tuple[int, int, float]:
        """Latest STATUS of a unit: ``(state, fault_flags, t)`` (state -1 before any)."""
        dec, row = self._unit_row[(bus, unit_id)]
        return int(dec.status_state[row]), int(dec.status_faults[row]), float(dec.status_t[row])
