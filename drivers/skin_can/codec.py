"""Pure encoders for the skin CAN protocol, version 1 (see the spec, ``skin-can.md``).

Frame layout (Classic CAN 2.0A, 11-bit identifier, DLC 8, little-endian integers)::

    id     = (type << 7) | unit_id            type: 4 bits, unit_id: 0..127
    byte 0..5  type-specific payload
    byte 6     bank << 4 | counter            bank 0..15 (PROX only, else 0), counter 0..15
    byte 7     CRC-8/SAE-J1850 over id low byte, id high byte, bytes 0..6

These functions are for emulators, tools and tests; they validate every argument and raise
:class:`ValueError` naming the bad argument and value. The receive path
(:class:`drivers.skin_can.decoder.SkinDecoder`) never calls them.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Sequence
from enum import IntEnum
from typing import Any, Final, TypeVar

import can

from drivers.skin_can.crc import frame_crc

__all__ = [
    "ACCEL_LSB",
    "DIST_FAULT",
    "DIST_FREE",
    "DIST_MAX_MM",
    "GYRO_LSB",
    "MAX_BANKS",
    "MAX_SENSORS_PER_UNIT",
    "MAX_UNIT_ID",
    "NOMINAL_PERIOD_S",
    "STATE_FAULT",
    "STATE_OK",
    "STATE_STARTING",
    "FrameType",
    "UnitState",
    "accel_message",
    "encode_accel",
    "encode_gyro",
    "encode_prox",
    "encode_status",
    "gyro_message",
    "make_id",
    "make_message",
    "prox_message",
    "seal",
    "split_id",
    "status_message",
]


class FrameType(IntEnum):
    """The 4-bit frame type in bits 7..10 of the identifier; all other values are reserved."""

    PROX = 0x1
    ACCEL = 0x4
    GYRO = 0x5
    STATUS = 0x6


class UnitState(IntEnum):
    """STATUS byte 0."""

    OK = 0
    STARTING = 1
    FAULT = 2


STATE_OK: Final = UnitState.OK
STATE_STARTING: Final = UnitState.STARTING
STATE_FAULT: Final = UnitState.FAULT

DIST_FREE: Final = 0xFFFF
"""Distance code: no target within the sensor's range (free space up to its maximum range)."""
DIST_FAULT: Final = 0xFFFE
"""Distance code: sensor fault, reading unknown; also the filler of slots past the last sensor."""
DIST_MAX_MM: Final = 0xFFFD
"""Largest measured distance, mm."""

ACCEL_LSB: Final = 1e-3
"""Accelerometer LSB, m/s^2."""
GYRO_LSB: Final = 1e-3
"""Gyroscope LSB, rad/s."""

MAX_UNIT_ID: Final = 127
MAX_SENSORS_PER_UNIT: Final = 48
MAX_BANKS: Final = 16

NOMINAL_PERIOD_S: Final[dict[FrameType, float]] = {
    FrameType.PROX: 0.020,
    FrameType.ACCEL: 0.010,
    FrameType.GYRO: 0.010,
    FrameType.STATUS: 0.100,
}
"""Nominal sending period per frame type (per bank for PROX), s."""

_T = TypeVar("_T")
_INT16_MIN: Final = -0x8000
_INT16_MAX: Final = 0x7FFF
_PROX: Final = struct.Struct("<HHHB")
_IMU: Final = struct.Struct("<hhhB")
_STATUS: Final = struct.Struct("<BBHHB")


def _check_int(name: str, value: Any, lo: int, hi: int) -> int:
    """Return ``value`` as an int in ``lo..hi`` or raise ValueError naming ``name``."""
    try:
        if isinstance(value, bool):  # an int subclass, but never a sensible field value
            raise TypeError
        v = operator.index(value)  # int, IntEnum, numpy integers
    except TypeError:
        raise ValueError(f"{name} must be an integer in {lo}..{hi}, got {value!r}") from None
    if not lo <= v <= hi:
        raise ValueError(f"{name} must be in {lo}..{hi}, got {v}")
    return v


def make_id(ftype: int, unit_id: int) -> int:
    """Return the identifier of a frame: ``(type << 7) | unit_id``.

    Args:
        ftype: Frame type, 0..15 (reserved values allowed so tests can build them).
        unit_id: Skin unit id, 0..127.

    Returns:
        The 11-bit identifier.

    Raises:
        ValueError: If an argument is out of range.

    """
    ftype = _check_int("ftype", ftype, 0, 15)
    unit_id = _check_int("unit_id", unit_id, 0, MAX_UNIT_ID)
    return (ftype << 7) | unit_id


def split_id(arbitration_id: int) -> tuple[int, int]:
    """Split an 11-bit identifier into ``(type, unit_id)``.

    Args:
        arbitration_id: 11-bit identifier, 0..0x7FF.

    Returns:
        ``(type, unit_id)`` as plain ints (``type`` may be a reserved value).

    Raises:
        ValueError: If ``arbitration_id`` is not an 11-bit identifier.

    """
    arbitration_id = _check_int("arbitration_id", arbitration_id, 0, 0x7FF)
    return arbitration_id >> 7, arbitration_id & 0x7F


def seal(arbitration_id: int, payload: bytes | bytearray) -> bytes:
    """Complete a frame: append the CRC byte to payload bytes 0..6.

    Args:
        arbitration_id: 11-bit identifier, 0..0x7FF.
        payload: Exactly 7 bytes (bytes 0..6, byte 6 holding bank and counter).

    Returns:
        The 8 data bytes.

    Raises:
        ValueError: If the identifier is out of range or ``payload`` is not 7 bytes long.

    """
    arbitration_id = _check_int("arbitration_id", arbitration_id, 0, 0x7FF)
    if len(payload) != 7:
        raise ValueError(f"payload must be 7 bytes (bytes 0..6), got {len(payload)}")
    return bytes(payload) + bytes((frame_crc(arbitration_id, payload),))


def _check_triplet(name: str, values: Sequence[_T]) -> Sequence[_T]:
    try:
        n = len(values)
    except TypeError:
        raise ValueError(f"{name} must be a sequence of 3 values, got {values!r}") from None
    if n != 3:
        raise ValueError(f"{name} must have exactly 3 values, got {n}: {values!r}")
    return values


def _quantise(name: str, values: Sequence[float], lsb: float) -> tuple[int, int, int]:
    out: list[int] = []
    for axis, value in zip("xyz", _check_triplet(name, values), strict=True):
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name}[{axis}] must be a number, got {value!r}") from None
        if math.isnan(x):
            raise ValueError(f"{name}[{axis}] is NaN")
        q = x / lsb
        if q >= _INT16_MAX:
            out.append(_INT16_MAX)
        elif q <= _INT16_MIN:
            out.append(_INT16_MIN)
        else:
            out.append(round(q))
    return out[0], out[1], out[2]


def encode_prox(unit_id: int, bank: int, counter: int, distances_mm: Sequence[int]) -> bytes:
    """Encode the data bytes of a PROX frame.

    Args:
        unit_id: Skin unit id, 0..127.
        bank: Bank 0..15; the frame carries sensors ``3*bank .. 3*bank+2``.
        counter: Frame counter 0..15 of this (identifier, bank) stream.
        distances_mm: Three distance codes, each 0..0xFFFF: mm (0..0xFFFD), ``DIST_FREE`` or
            ``DIST_FAULT`` (also for slots past the unit's last sensor).

    Returns:
        The 8 data bytes.

    Raises:
        ValueError: If an argument is out of range.

    """
    aid = make_id(FrameType.PROX, unit_id)
    bank = _check_int("bank", bank, 0, MAX_BANKS - 1)
    counter = _check_int("counter", counter, 0, 15)
    d = _check_triplet("distances_mm", distances_mm)
    d0, d1, d2 = (_check_int(f"distances_mm[{i}]", v, 0, 0xFFFF) for i, v in enumerate(d))
    return seal(aid, _PROX.pack(d0, d1, d2, (bank << 4) | counter))


def _encode_imu(
    ftype: FrameType, name: str, unit_id: int, counter: int, xyz: Sequence[float], lsb: float
) -> bytes:
    aid = make_id(ftype, unit_id)
    counter = _check_int("counter", counter, 0, 15)
    x, y, z = _quantise(name, xyz, lsb)
    return seal(aid, _IMU.pack(x, y, z, counter))


def encode_accel(unit_id: int, counter: int, xyz_mps2: Sequence[float]) -> bytes:
    """Encode the data bytes of an ACCEL frame.

    Args:
        unit_id: Skin unit id, 0..127.
        counter: Frame counter 0..15.
        xyz_mps2: Acceleration x, y, z in the unit frame, m/s^2. Rounded to ``ACCEL_LSB``
            and saturated to the int16 range (about +-32.77 m/s^2); NaN is rejected.

    Returns:
        The 8 data bytes.

    Raises:
        ValueError: If an argument is out of range or NaN.

    """
    return _encode_imu(FrameType.ACCEL, "xyz_mps2", unit_id, counter, xyz_mps2, ACCEL_LSB)


def encode_gyro(unit_id: int, counter: int, xyz_radps: Sequence[float]) -> bytes:
    """Encode the data bytes of a GYRO frame.

    Args:
        unit_id: Skin unit id, 0..127.
        counter: Frame counter 0..15.
        xyz_radps: Angular rate x, y, z in the unit frame, rad/s. Rounded to ``GYRO_LSB`` and
            saturated to the int16 range (about +-32.77 rad/s); NaN is rejected.

    Returns:
        The 8 data bytes.

    Raises:
        ValueError: If an argument is out of range or NaN.

    """
    return _encode_imu(FrameType.GYRO, "xyz_radps", unit_id, counter, xyz_radps, GYRO_LSB)


def encode_status(
    unit_id: int,
    counter: int,
    state: int,
    sensor_count: int,
    firmware_version: int,
    fault_flags: int,
) -> bytes:
    """Encode the data bytes of a STATUS frame.

    Args:
        unit_id: Skin unit id, 0..127.
        counter: Frame counter 0..15.
        state: ``UnitState`` code: 0 ok, 1 starting, 2 fault.
        sensor_count: Number of proximity sensors the unit reports, 0..255.
        firmware_version: Firmware version, uint16.
        fault_flags: Fault bit field, uint16.

    Returns:
        The 8 data bytes.

    Raises:
        ValueError: If an argument is out of range.

    """
    aid = make_id(FrameType.STATUS, unit_id)
    counter = _check_int("counter", counter, 0, 15)
    state = _check_int("state", state, 0, 0xFF)
    if state not in UnitState._value2member_map_:
        raise ValueError(f"state must be 0 (ok), 1 (starting) or 2 (fault), got {state}")
    sensor_count = _check_int("sensor_count", sensor_count, 0, 0xFF)
    firmware_version = _check_int("firmware_version", firmware_version, 0, 0xFFFF)
    fault_flags = _check_int("fault_flags", fault_flags, 0, 0xFFFF)
    return seal(aid, _STATUS.pack(state, sensor_count, firmware_version, fault_flags, counter))


def make_message(
    arbitration_id: int, data: bytes | bytearray, timestamp: float = 0.0
) -> can.Message:
    """Wrap data bytes into a Classic CAN 2.0A ``can.Message`` (11-bit id, DLC = len(data)).

    Args:
        arbitration_id: 11-bit identifier, 0..0x7FF.
        data: Data bytes (8 for a valid skin frame; other lengths allowed for tests).
        timestamp: Message timestamp, s.

    Returns:
        The message.

    Raises:
        ValueError: If the identifier is out of range or ``data`` is longer than 8 bytes.

    """
    arbitration_id = _check_int("arbitration_id", arbitration_id, 0, 0x7FF)
    if len(data) > 8:
        raise ValueError(f"data must be at most 8 bytes for Classic CAN, got {len(data)}")
    return can.Message(
        timestamp=timestamp,
        arbitration_id=arbitration_id,
        is_extended_id=False,
        dlc=len(data),
        data=bytearray(data),
    )


def prox_message(
    unit_id: int, bank: int, counter: int, distances_mm: Sequence[int], timestamp: float = 0.0
) -> can.Message:
    """Build a PROX ``can.Message``; arguments as :func:`encode_prox`, timestamp in s."""
    data = encode_prox(unit_id, bank, counter, distances_mm)
    return make_message(make_id(FrameType.PROX, unit_id), data, timestamp)


def accel_message(
    unit_id: int, counter: int, xyz_mps2: Sequence[float], timestamp: float = 0.0
) -> can.Message:
    """Build an ACCEL ``can.Message``; arguments as :func:`encode_accel`, timestamp in s."""
    data = encode_accel(unit_id, counter, xyz_mps2)
    return make_message(make_id(FrameType.ACCEL, unit_id), data, timestamp)


def gyro_message(
    unit_id: int, counter: int, xyz_radps: Sequence[float], timestamp: float = 0.0
) -> can.Message:
    """Build a GYRO ``can.Message``; arguments as :func:`encode_gyro`, timestamp in s."""
    data = encode_gyro(unit_id, counter, xyz_radps)
    return make_message(make_id(FrameType.GYRO, unit_id), data, timestamp)


def status_message(
    unit_id: int,
    counter: int,
    state: int,
    sensor_count: int,
    firmware_version: int,
    fault_flags: int,
    timestamp: float = 0.0,
) -> can.Message:
    """Build a STATUS ``can.Message``; arguments as :func:`encode_status`, time in s."""
    data = encode_status(unit_id, counter, state, sensor_count, firmware_version, fault_flags)
    return make_message(make_id(FrameType.STATUS, unit_id), data, timestamp)
