"""Encoders: byte layout per the spec, validation and saturation."""

import math
import struct
from collections.abc import Callable

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.skin_can import codec
from drivers.skin_can.codec import (
    ACCEL_LSB,
    DIST_FAULT,
    DIST_FREE,
    GYRO_LSB,
    FrameType,
    UnitState,
    accel_message,
    encode_accel,
    encode_gyro,
    encode_prox,
    encode_status,
    gyro_message,
    make_id,
    make_message,
    prox_message,
    seal,
    split_id,
    status_message,
)
from tests.drivers.oracle import bitwise_crc8


def crc_ok(aid: int, data: bytes) -> bool:
    return bitwise_crc8(bytes((aid & 0xFF, aid >> 8)) + data[:7]) == data[7]


def test_constants_match_the_spec() -> None:
    assert (FrameType.PROX, FrameType.ACCEL, FrameType.GYRO, FrameType.STATUS) == (1, 4, 5, 6)
    assert (DIST_FREE, DIST_FAULT) == (0xFFFF, 0xFFFE)
    assert ACCEL_LSB == 1e-3
    assert GYRO_LSB == 1e-3
    assert (UnitState.OK, UnitState.STARTING, UnitState.FAULT) == (0, 1, 2)
    assert (codec.STATE_OK, codec.STATE_STARTING, codec.STATE_FAULT) == (0, 1, 2)


@given(st.integers(0, 15), st.integers(0, 127))
def test_make_id_and_split_id_round_trip(ftype: int, unit: int) -> None:
    aid = make_id(ftype, unit)
    assert aid == (ftype << 7) | unit
    assert 0 <= aid <= 0x7FF
    assert split_id(aid) == (ftype, unit)


def test_id_examples() -> None:
    assert make_id(FrameType.PROX, 0) == 0x080
    assert make_id(FrameType.PROX, 5) == 0x085
    assert make_id(FrameType.ACCEL, 127) == 0x27F
    assert make_id(FrameType.STATUS, 1) == 0x301
    assert split_id(0x7FF) == (15, 127)


def test_prox_layout() -> None:
    data = encode_prox(5, 2, 9, [1000, DIST_FREE, DIST_FAULT])
    assert len(data) == 8
    assert isinstance(data, bytes)
    assert struct.unpack_from("<HHH", data) == (1000, 0xFFFF, 0xFFFE)
    assert data[6] == (2 << 4) | 9
    assert crc_ok(0x085, data)


def test_accel_layout_and_rounding() -> None:
    data = encode_accel(3, 15, [9.81, -0.0004, -0.0006])
    assert struct.unpack_from("<hhh", data) == (9810, 0, -1)
    assert data[6] == 0x0F
    assert crc_ok(make_id(FrameType.ACCEL, 3), data)


def test_gyro_layout() -> None:
    data = encode_gyro(127, 0, [0.001, -1.0, 3.2])
    assert struct.unpack_from("<hhh", data) == (1, -1000, 3200)
    assert data[6] == 0
    assert crc_ok(make_id(FrameType.GYRO, 127), data)


def test_imu_saturates_to_int16() -> None:
    data = encode_accel(0, 0, [1e6, -1e6, math.inf])
    assert struct.unpack_from("<hhh", data) == (32767, -32768, 32767)
    data = encode_gyro(0, 0, [32.7675, -32.768, -math.inf])
    assert struct.unpack_from("<hhh", data) == (32767, -32768, -32768)


def test_status_layout() -> None:
    data = encode_status(7, 4, UnitState.FAULT, 12, 0x0203, 0xA005)
    assert struct.unpack_from("<BBHH", data) == (2, 12, 0x0203, 0xA005)
    assert data[6] == 4
    assert crc_ok(make_id(FrameType.STATUS, 7), data)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: encode_prox(128, 0, 0, [0, 0, 0]), r"unit_id must be in 0\.\.127, got 128"),
        (lambda: encode_prox(-1, 0, 0, [0, 0, 0]), r"unit_id .* got -1"),
        (lambda: encode_prox(0, 16, 0, [0, 0, 0]), r"bank must be in 0\.\.15, got 16"),
        (lambda: encode_prox(0, 0, 16, [0, 0, 0]), r"counter must be in 0\.\.15, got 16"),
        (lambda: encode_prox(0, 0, 0, [0, 0]), r"distances_mm must have exactly 3 values, got 2"),
        (lambda: encode_prox(0, 0, 0, [0, 0, 0x10000]), r"distances_mm\[2\] .* got 65536"),
        (lambda: encode_prox(0, 0, 0, [0, 1.5, 0]), r"distances_mm\[1\] must be an integer"),  # type: ignore[list-item]
        (lambda: encode_prox(0, 0, True, [0, 0, 0]), r"counter must be an integer"),
        (lambda: encode_accel(0, 0, [0.0, math.nan, 0.0]), r"xyz_mps2\[y\] is NaN"),
        (lambda: encode_accel(0, 0, [0.0, 0.0]), r"xyz_mps2 must have exactly 3 values"),
        (lambda: encode_gyro(0, -1, [0.0, 0.0, 0.0]), r"counter .* got -1"),
        (lambda: encode_gyro(0, 0, ["a", 0.0, 0.0]), r"xyz_radps\[x\] must be a number"),  # type: ignore[list-item]
        (lambda: encode_status(0, 0, 3, 1, 0, 0), r"state must be 0 \(ok\), 1 \(starting\)"),
        (lambda: encode_status(0, 0, 0, 256, 0, 0), r"sensor_count .* got 256"),
        (lambda: encode_status(0, 0, 0, 1, 0x10000, 0), r"firmware_version .* got 65536"),
        (lambda: encode_status(0, 0, 0, 1, 0, -1), r"fault_flags .* got -1"),
        (lambda: make_id(16, 0), r"ftype must be in 0\.\.15, got 16"),
        (lambda: split_id(0x800), r"arbitration_id must be in 0\.\.2047, got 2048"),
        (lambda: seal(0x80, b"\x00" * 6), r"payload must be 7 bytes"),
        (lambda: make_message(0x80, b"\x00" * 9), r"at most 8 bytes"),
    ],
)
def test_encoders_reject_bad_arguments_naming_them(call: Callable[[], object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()


def test_numpy_integers_are_accepted() -> None:
    np = pytest.importorskip("numpy")
    assert encode_prox(np.int64(1), np.uint8(0), np.int32(3), np.array([1, 2, 3])) == encode_prox(
        1, 0, 3, [1, 2, 3]
    )


def test_messages_are_classic_11_bit_dlc_8() -> None:
    msgs = [
        prox_message(1, 0, 0, [1, 2, 3], timestamp=12.5),
        accel_message(1, 0, [0.0, 0.0, 9.81]),
        gyro_message(1, 0, [0.0, 0.0, 0.1]),
        status_message(1, 0, 0, 9, 1, 0),
    ]
    for msg, ftype in zip(msgs, (1, 4, 5, 6), strict=True):
        assert isinstance(msg, can.Message)
        assert msg.is_extended_id is False
        assert msg.is_remote_frame is False
        assert msg.is_fd is False
        assert msg.dlc == 8
        assert len(msg.data) == 8
        assert msg.arbitration_id == (ftype << 7) | 1
        assert crc_ok(msg.arbitration_id, bytes(msg.data))
    assert msgs[0].timestamp == 12.5
    assert bytes(msgs[0].data) == encode_prox(1, 0, 0, [1, 2, 3])
