"""Receiver for the skin CAN protocol, version 1: checks, counts and stores frames.

One :class:`SkinDecoder` decodes one bus. It writes proximity readings into per-sensor arrays
that several decoders (one per bus) may share, each owning a disjoint index range, and keeps
IMU and STATUS data in per-unit arrays, all preallocated at construction.
:meth:`SkinDecoder.feed` never raises; per frame it only does list and bytes indexing, scalar
writes into those arrays and a few small int/float/tuple temporaries (no arrays, no buffers).

Checks, in order (the first failing check names the drop reason; see the spec's "What the
receiver must do with bad input"):

1. ``msg.is_error_frame`` -> ``error_frame``; ``msg.is_remote_frame`` -> ``remote``.
2. Data length: ``len(msg.data) != 8`` or ``msg.dlc != 8`` (or no usable data) -> ``dlc``.
3. Identifier space: a 29-bit extended identifier, an identifier outside 0..0x7FF or a CAN FD
   frame -> ``type``. The protocol is Classic CAN 2.0A; such a frame is not any of the
   protocol's frame types, and its CRC cannot even be evaluated (the CRC covers the two bytes
   of an 11-bit id), so it is classified before the CRC as an unknown frame.
4. CRC-8/SAE-J1850 over id low, id high and bytes 0..6 versus byte 7 -> ``crc``.
5. Reserved type (not PROX, ACCEL, GYRO or STATUS) -> ``type``.
6. Unit id not configured on this bus -> ``unit``.
7. Bank: PROX with ``3*bank >= n_sensors`` -> ``bank``; ACCEL/GYRO/STATUS with a non-zero
   bank nibble (the spec says it is 0 for those types) -> ``bank``, since that nibble is the
   bank field and its value is beyond what the frame type allows.
8. Counter, per (identifier, bank) stream: same as the last accepted value -> ``repeat``;
   otherwise accepted, and a difference other than 1 (mod 16) adds ``difference - 1`` to
   ``lost``. The first frame of a stream, or the first after the stream went stale, is accepted
   as it is. A stream is stale when its last accepted frame is more than ``stale_after`` seconds
   old; for STATUS streams (nominally 10 Hz, i.e. slower than the 60 ms default) the window is
   ``max(stale_after, 3 * 0.1 s)`` so that their counters are checked at all.

Any frame object the decoder cannot interpret at all (missing attributes, data that is not
bytes-like, a time that is not a number) is counted under ``dlc``, the malformed-frame bucket,
so that ``accepted + drops == frames`` holds for every input. A dropped frame changes no
reading and no stream state.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Sequence
from dataclasses import dataclass, fields
from enum import StrEnum
from typing import Any, Final, cast

import can
import numpy as np
import numpy.typing as npt

from drivers.skin_can.codec import (
    ACCEL_LSB,
    DIST_FAULT,
    GYRO_LSB,
    MAX_BANKS,
    MAX_SENSORS_PER_UNIT,
    MAX_UNIT_ID,
    NOMINAL_PERIOD_S,
    FrameType,
)
from drivers.skin_can.crc import CRC8_TABLE, crc8_update, id_prefix_register

__all__ = ["STATE_NEVER", "Counters", "DropReason", "SkinDecoder", "UnitSpec"]

STATE_NEVER: Final = -1
"""``status_state`` value of a unit whose STATUS frame was never accepted."""

_STATUS_WINDOW_MIN: Final = 3.0 * NOMINAL_PERIOD_S[FrameType.STATUS]
_N_IDS: Final = 0x800
_ID_PREFIX: Final[list[int]] = [id_prefix_register(i) for i in range(_N_IDS)]
_IMU: Final = struct.Struct("<hhh")
#: a frame's payload as the three little-endian words of bytes 0..5, byte 6 and byte 7
_WORDS: Final = struct.Struct("<HHHBB")


def _crc_word_table(pos: int) -> bytes:
    """Contribution to the CRC register of the word at payload bytes ``pos``, ``pos + 1``.

    CRC-8 without its initial value and final XOR is linear in the message bits, so the
    register after the 9 covered bytes (id low, id high, payload 0..6) is the XOR of each
    byte's contribution with all the others zero; two bytes at a time make one 64 KiB table.
    """
    after = 7 - pos - 2  # covered payload bytes after the word
    lo = np.array([crc8_update(0, [v, 0] + [0] * after) for v in range(256)], dtype=np.uint8)
    hi = np.array([crc8_update(0, [v] + [0] * after) for v in range(256)], dtype=np.uint8)
    w = np.arange(0x10000)
    table: bytes = (lo[w & 0xFF] ^ hi[w >> 8]).tobytes()
    return table


#: per identifier: its bytes' contribution, with the initial value and the final XOR folded in
_CRC_ID: Final[list[int]] = [crc8_update(p, [0] * 7) ^ 0xFF for p in _ID_PREFIX]
_CRC_W0: Final = _crc_word_table(0)
_CRC_W1: Final = _crc_word_table(2)
_CRC_W2: Final = _crc_word_table(4)
_STATUS: Final = struct.Struct("<BBHH")


@dataclass(frozen=True)
class UnitSpec:
    """One skin unit on a bus.

    Attributes:
        unit_id: Unit id, 0..127, unique on its bus.
        n_sensors: Number of proximity sensors, 1..48.
        first_index: Index of this unit's sensor 0 in the global (all-bus) sensor arrays.

    """

    unit_id: int
    n_sensors: int
    first_index: int

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ("unit_id", 0, MAX_UNIT_ID),
            ("n_sensors", 1, MAX_SENSORS_PER_UNIT),
            ("first_index", 0, None),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise ValueError(f"UnitSpec.{name} must be an integer, got {value!r}")
            if value < lo or (hi is not None and value > hi):
                rng = f"{lo}..{hi}" if hi is not None else f">= {lo}"
                raise ValueError(f"UnitSpec.{name} must be {rng}, got {value}")
            object.__setattr__(self, name, int(value))

    @property
    def n_banks(self) -> int:
        """Number of PROX banks the unit sends: ``ceil(n_sensors / 3)``."""
        return (self.n_sensors + 2) // 3


class DropReason(StrEnum):
    """Why a frame was dropped; values are the spec's counter names."""

    DLC = "dlc"
    CRC = "crc"
    TYPE = "type"
    UNIT = "unit"
    BANK = "bank"
    REPEAT = "repeat"
    ERROR_FRAME = "error_frame"
    REMOTE = "remote"


@dataclass(slots=True)
class Counters:
    """The spec's receive counters (all counts of frames, except ``lost``).

    Attributes:
        frames: Every frame fed to the decoder.
        accepted: Frames accepted.
        lost: Frames missing according to counter gaps (not frames seen).
        dlc: Dropped: DLC or data length other than 8 (or a malformed frame object).
        crc: Dropped: CRC mismatch.
        type: Dropped: reserved type, extended/out-of-range identifier or CAN FD frame.
        unit: Dropped: unit id not configured on this bus.
        bank: Dropped: bank beyond the unit's sensors, or non-zero bank in a non-PROX frame.
        repeat: Dropped: same counter as the last accepted frame of its stream.
        error_frame: Dropped: CAN error frame.
        remote: Dropped: remote frame.

    """

    frames: int = 0
    accepted: int = 0
    lost: int = 0
    dlc: int = 0
    crc: int = 0
    type: int = 0
    unit: int = 0
    bank: int = 0
    repeat: int = 0
    error_frame: int = 0
    remote: int = 0

    def as_dict(self) -> dict[str, int]:
        """Counters as ``{name: value}`` in the spec's order."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def add(self, other: Counters) -> None:
        """Add ``other`` into this object, field by field (to sum several buses)."""
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))

    def copy(self) -> Counters:
        """Return an independent copy (a snapshot)."""
        return Counters(**self.as_dict())

    @property
    def dropped(self) -> int:
        """Sum of all drop counters; ``accepted + dropped == frames`` always holds."""
        return (
            self.dlc
            + self.crc
            + self.type
            + self.unit
            + self.bank
            + self.repeat
            + self.error_frame
            + self.remote
        )


def _coerce_data(data: Any) -> bytes | None:
    """Bytes of a non-bytes ``msg.data`` (memoryview, list of ints, ...), or None if unusable."""
    if data is None or isinstance(data, str):
        return None
    try:
        return bytes(data)
    except (TypeError, ValueError, OverflowError):
        return None


def _coerce_id(msg: can.Message) -> int:
    """Return the 11-bit id of an unusual message, or -1 if it is not a Classic 2.0A id."""
    if msg.is_extended_id or msg.is_fd:
        return -1
    aid: Any = msg.arbitration_id
    if isinstance(aid, bool):
        return -1
    try:
        value = operator.index(aid)
    except TypeError:
        return -1
    return value if 0 <= value < _N_IDS else -1


def _check_array(
    name: str, arr: np.ndarray | None, dtype: type[np.generic], n: int
) -> np.ndarray | None:
    if arr is None:
        return None
    if not isinstance(arr, np.ndarray):
        raise ValueError(f"{name} must be a numpy array, got {type(arr).__name__}")
    if arr.dtype != dtype or arr.shape != (n,):
        raise ValueError(
            f"{name} must have dtype {np.dtype(dtype).name} and shape ({n},), "
            f"got dtype {arr.dtype.name} and shape {arr.shape}"
        )
    if not arr.flags.writeable:
        raise ValueError(f"{name} must be writeable")
    return arr


class SkinDecoder:
    """Decodes one bus's frames into shared per-sensor arrays.

    Attributes:
        units: The configured units, in the order of the per-unit array rows.
        n_total_sensors: Length of the per-sensor arrays (all buses).
        stale_after: Stream staleness window for the counter check, s (see module docs); the
            same value the consumer uses for reading validity.
        counters: The spec's counters for this bus.
        raw_mm: ``uint16 (n_total_sensors,)``: last accepted raw distance code per sensor: mm,
            ``DIST_FREE`` (0xFFFF) or ``DIST_FAULT`` (0xFFFE). Initialised to ``DIST_FAULT`` in
            this decoder's index ranges.
        t_rx: ``float64 (n_total_sensors,)``: receive time of the frame that carried each
            reading, s; ``-inf`` when never received. Initialised in this decoder's ranges.
        unit_index: ``unit_id -> row`` in the per-unit arrays.
        imu_accel: ``float64 (n_units, 3)``: acceleration in the unit frame, m/s^2; NaN until
            the first ACCEL frame.
        imu_gyro: ``float64 (n_units, 3)``: angular rate in the unit frame, rad/s; NaN until the
            first GYRO frame.
        imu_accel_t: ``float64 (n_units,)``: receive time of the last ACCEL frame, s, or -inf.
        imu_gyro_t: ``float64 (n_units,)``: receive time of the last GYRO frame, s, or -inf.
        imu_t: ``float64 (n_units,)``: receive time of the last ACCEL or GYRO frame, s, or -inf.
        status_state: ``int16 (n_units,)``: STATUS byte 0 (0 ok, 1 starting, 2 fault, other
            values stored as received), ``STATE_NEVER`` (-1) before the first STATUS frame.
        status_sensor_count: ``uint8 (n_units,)``: sensor count the unit reports.
        status_fw: ``uint16 (n_units,)``: firmware version.
        status_faults: ``uint16 (n_units,)``: fault flags.
        status_t: ``float64 (n_units,)``: receive time of the last STATUS frame, s, or -inf.

    """

    def __init__(
        self,
        units: Sequence[UnitSpec],
        n_total_sensors: int,
        stale_after: float = 0.060,
        raw_mm: np.ndarray | None = None,
        t_rx: np.ndarray | None = None,
    ) -> None:
        """Create a decoder.

        Args:
            units: The units on this bus (unique unit ids, disjoint sensor index ranges).
            n_total_sensors: Length of the global per-sensor arrays.
            stale_after: Staleness window, s (> 0); default 3 PROX periods.
            raw_mm: Shared ``uint16 (n_total_sensors,)`` array, or None to allocate one.
            t_rx: Shared ``float64 (n_total_sensors,)`` array, or None to allocate one.

        Raises:
            ValueError: If the configuration or an array is invalid, naming what is wrong.

        """
        if isinstance(n_total_sensors, bool) or not isinstance(n_total_sensors, int | np.integer):
            raise ValueError(f"n_total_sensors must be an integer, got {n_total_sensors!r}")
        n_total = int(n_total_sensors)
        if n_total < 0:
            raise ValueError(f"n_total_sensors must be >= 0, got {n_total}")
        try:
            stale = float(stale_after)
        except (TypeError, ValueError):
            raise ValueError(
                f"stale_after must be a number of seconds, got {stale_after!r}"
            ) from None
        if not (math.isfinite(stale) and stale > 0.0):
            raise ValueError(f"stale_after must be finite and > 0 s, got {stale_after!r}")

        specs = tuple(units)
        by_id: dict[int, int] = {}
        taken: list[tuple[int, int, int]] = []
        for row, u in enumerate(specs):
            if not isinstance(u, UnitSpec):
                raise ValueError(f"units[{row}] must be a UnitSpec, got {u!r}")
            if u.unit_id in by_id:
                raise ValueError(f"unit_id {u.unit_id} is configured twice on this bus")
            end = u.first_index + u.n_sensors
            if end > n_total:
                raise ValueError(
                    f"unit {u.unit_id}: sensors {u.first_index}..{end - 1} exceed "
                    f"n_total_sensors={n_total}"
                )
            for other_id, lo, hi in taken:
                if u.first_index < hi and lo < end:
                    raise ValueError(
                        f"unit {u.unit_id}: sensor range {u.first_index}..{end - 1} overlaps "
                        f"unit {other_id}'s range {lo}..{hi - 1}"
                    )
            taken.append((u.unit_id, u.first_index, end))
            by_id[u.unit_id] = row

        raw = _check_array("raw_mm", raw_mm, np.uint16, n_total)
        trx = _check_array("t_rx", t_rx, np.float64, n_total)
        self.raw_mm: npt.NDArray[np.uint16] = (
            raw if raw is not None else np.full(n_total, DIST_FAULT, dtype=np.uint16)
        )
        self.t_rx: npt.NDArray[np.float64] = (
            trx if trx is not None else np.full(n_total, -np.inf, dtype=np.float64)
        )
        for u in specs:
            self.raw_mm[u.first_index : u.first_index + u.n_sensors] = DIST_FAULT
            self.t_rx[u.first_index : u.first_index + u.n_sensors] = -np.inf

        self.units: tuple[UnitSpec, ...] = specs
        self.n_total_sensors: int = n_total
        self.stale_after: float = stale
        self.counters: Counters = Counters()
        self.unit_index: dict[int, int] = by_id

        n_units = len(specs)
        self.imu_accel: npt.NDArray[np.float64] = np.full((n_units, 3), np.nan)
        self.imu_gyro: npt.NDArray[np.float64] = np.full((n_units, 3), np.nan)
        self.imu_accel_t: npt.NDArray[np.float64] = np.full(n_units, -np.inf)
        self.imu_gyro_t: npt.NDArray[np.float64] = np.full(n_units, -np.inf)
        self.imu_t: npt.NDArray[np.float64] = np.full(n_units, -np.inf)
        self.status_state: npt.NDArray[np.int16] = np.full(n_units, STATE_NEVER, np.int16)
        self.status_sensor_count: npt.NDArray[np.uint8] = np.zeros(n_units, np.uint8)
        self.status_fw: npt.NDArray[np.uint16] = np.zeros(n_units, np.uint16)
        self.status_faults: npt.NDArray[np.uint16] = np.zeros(n_units, np.uint16)
        self.status_t: npt.NDArray[np.float64] = np.full(n_units, -np.inf)

        # Flat views of the (n_units, 3) IMU arrays: scalar writes without temporary objects.
        self._accel_flat: npt.NDArray[np.float64] = self.imu_accel.reshape(-1)
        self._gyro_flat: npt.NDArray[np.float64] = self.imu_gyro.reshape(-1)
        # Hot-path lookup tables (plain lists: fastest indexing from Python).
        self._status_window = max(stale, _STATUS_WINDOW_MIN)
        self._row: list[int] = [-1] * (MAX_UNIT_ID + 1)
        # PROX, keyed by unit_id << 4 | bank: first global index, and valid slots (1..3; 0 = a
        # bank beyond the unit's sensors, -1 = a unit not configured on this bus).
        self._prox_base: list[int] = [0] * ((MAX_UNIT_ID + 1) * MAX_BANKS)
        self._prox_n: list[int] = [-1] * ((MAX_UNIT_ID + 1) * MAX_BANKS)
        # (stream key, valid slots) of every configured bank, and every stream key per unit
        # (for sensors_seen / units_seen: a stream has had a frame accepted once its last
        # counter is set)
        self._prox_keys: list[tuple[int, int]] = []
        self._unit_keys: list[list[int]] = []
        for row, u in enumerate(specs):
            self._row[u.unit_id] = row
            keys: list[int] = []
            for bank in range(MAX_BANKS):
                ukey = (u.unit_id << 4) | bank
                self._prox_n[ukey] = 0
                if bank < u.n_banks:
                    self._prox_base[ukey] = u.first_index + 3 * bank
                    n_slots = min(3, u.n_sensors - 3 * bank)
                    self._prox_n[ukey] = n_slots
                    key = ((int(FrameType.PROX) << 7 | u.unit_id) << 4) | bank
                    self._prox_keys.append((key, n_slots))
                    keys.append(key)
            for ftype in (FrameType.ACCEL, FrameType.GYRO, FrameType.STATUS):
                keys.append((int(ftype) << 7 | u.unit_id) << 4)
            self._unit_keys.append(keys)
        # Counter streams, keyed by arbitration_id << 4 | bank: last accepted counter (-1 =
        # none yet) and its receive time.
        self._last_ctr: list[int] = [-1] * (_N_IDS * MAX_BANKS)
        self._last_t: list[float] = [-math.inf] * (_N_IDS * MAX_BANKS)
        # Flat memoryviews of the per-sensor arrays: item stores cost a third of numpy's.
        self._raw_mv = self.raw_mm.data
        self._t_mv = cast("memoryview[float]", self.t_rx.data)

    def feed(self, msg: can.Message, t: float) -> bool:
        """Check one frame and, if accepted, store its contents.

        Never raises, for any input. Every call increments ``counters.frames`` and exactly one
        of ``counters.accepted`` or a drop counter.

        Args:
            msg: The received frame.
            t: Receive time, s (the loop clock, or the message timestamp for replay).

        Returns:
            True if the frame was accepted.

        """
        c = self.counters
        c.frames += 1
        try:
            if t.__class__ is not float:
                t = float(t)
            if msg.is_error_frame:
                c.error_frame += 1
                return False
            if msg.is_remote_frame:
                c.remote += 1
                return False
            data: Any = msg.data
            if data.__class__ is not bytearray and data.__class__ is not bytes:
                data = _coerce_data(data)
                if data is None:
                    c.dlc += 1
                    return False
            if len(data) != 8 or msg.dlc != 8:
                c.dlc += 1
                return False
            aid = msg.arbitration_id
            if (
                aid.__class__ is not int
                or aid >= _N_IDS
                or aid < 0
                or msg.is_extended_id
                or msg.is_fd
            ):
                aid = _coerce_id(msg)
                if aid < 0:
                    c.type += 1
                    return False

            w0, w1, w2, b6, b7 = _WORDS.unpack_from(data)
            if _CRC_ID[aid] ^ _CRC_W0[w0] ^ _CRC_W1[w1] ^ _CRC_W2[w2] ^ CRC8_TABLE[b6] != b7:
                c.crc += 1
                return False

            ftype = aid >> 7
            unit = aid & 0x7F
            if ftype == 1:  # PROX
                bank = b6 >> 4
                ukey = (unit << 4) | bank
                n = self._prox_n[ukey]
                if n <= 0:
                    if n:
                        c.unit += 1
                    else:
                        c.bank += 1
                    return False
                key = (aid << 4) | bank
                ctr = b6 & 0xF
                last = self._last_ctr[key]
                if last >= 0 and t - self._last_t[key] <= self.stale_after:
                    diff = (ctr - last) & 0xF
                    if diff == 0:
                        c.repeat += 1
                        return False
                    if diff != 1:
                        c.lost += diff - 1
                self._last_ctr[key] = ctr
                self._last_t[key] = t
                base = self._prox_base[ukey]
                raw = self._raw_mv
                trx = self._t_mv
                raw[base] = w0
                trx[base] = t
                if n > 1:
                    raw[base + 1] = w1
                    trx[base + 1] = t
                    if n > 2:
                        raw[base + 2] = w2
                        trx[base + 2] = t
                c.accepted += 1
                return True

            if ftype != 4 and ftype != 5 and ftype != 6:
                c.type += 1
                return False
            row = self._row[unit]
            if row < 0:
                c.unit += 1
                return False
            if b6 & 0xF0:
                c.bank += 1
                return False
            key = aid << 4
            ctr = b6 & 0xF
            last = self._last_ctr[key]
            window = self._status_window if ftype == 6 else self.stale_after
            if last >= 0 and t - self._last_t[key] <= window:
                diff = (ctr - last) & 0xF
                if diff == 0:
                    c.repeat += 1
                    return False
                if diff != 1:
                    c.lost += diff - 1
            self._last_ctr[key] = ctr
            self._last_t[key] = t
            if ftype == 6:
                state, count, fw, faults = _STATUS.unpack_from(data)
                self.status_state[row] = state
                self.status_sensor_count[row] = count
                self.status_fw[row] = fw
                self.status_faults[row] = faults
                self.status_t[row] = t
            else:
                x, y, z = _IMU.unpack_from(data)
                i = 3 * row
                if ftype == 4:
                    flat = self._accel_flat
                    flat[i] = x * ACCEL_LSB
                    flat[i + 1] = y * ACCEL_LSB
                    flat[i + 2] = z * ACCEL_LSB
                    self.imu_accel_t[row] = t
                else:
                    flat = self._gyro_flat
                    flat[i] = x * GYRO_LSB
                    flat[i + 1] = y * GYRO_LSB
                    flat[i + 2] = z * GYRO_LSB
                    self.imu_gyro_t[row] = t
                self.imu_t[row] = t
            c.accepted += 1
            return True
        except Exception:
            # Only reachable before any state change: a frame object that cannot be read.
            c.dlc += 1
            return False

    def units_seen(self) -> int:
        """Count the configured units that had at least one frame accepted."""
        last = self._last_ctr
        return sum(1 for keys in self._unit_keys if any(last[k] >= 0 for k in keys))

    def sensors_seen(self) -> int:
        """Count the configured sensors that ever got a reading (padding slots excluded).

        A sensor counts once any PROX frame carrying its slot was accepted, whatever the
        value (mm, free or fault).
        """
        last = self._last_ctr
        return sum(n for key, n in self._prox_keys if last[key] >= 0)
