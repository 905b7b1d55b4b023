"""SkinDecoder against the spec: hand-built frames, drop reasons, counters, properties."""

from __future__ import annotations

import math
import struct
from dataclasses import fields
from typing import Any

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.skin_can import (
    DIST_FAULT,
    DIST_FREE,
    STATE_NEVER,
    Counters,
    DropReason,
    SkinDecoder,
    UnitSpec,
    accel_message,
    encode_prox,
    gyro_message,
    prox_message,
    status_message,
)
from tests.drivers.oracle import bitwise_crc8

# --- independent helpers, written from the spec only -------------------------------------


def hand_frame(ftype: int, unit: int, payload6: bytes, bank: int, counter: int) -> can.Message:
    aid = (ftype << 7) | unit
    body = payload6 + bytes(((bank << 4) | counter,))
    crc = bitwise_crc8(bytes((aid & 0xFF, (aid >> 8) & 0xFF)) + body)
    return can.Message(arbitration_id=aid, is_extended_id=False, data=body + bytes((crc,)))


def hand_prox(unit: int, bank: int, counter: int, d: tuple[int, int, int]) -> can.Message:
    return hand_frame(0x1, unit, struct.pack("<HHH", *d), bank, counter)


UNITS = (
    UnitSpec(unit_id=3, n_sensors=7, first_index=10),  # banks 0..2, bank 2 has 1 sensor
    UnitSpec(unit_id=0, n_sensors=3, first_index=0),  # bank 0 only
    UnitSpec(unit_id=127, n_sensors=48, first_index=20),  # banks 0..15
)
N_TOTAL = 70


def make_decoder(**kw: Any) -> SkinDecoder:
    return SkinDecoder(UNITS, N_TOTAL, **kw)


def check_invariant(c: Counters) -> None:
    drops = c.dlc + c.crc + c.type + c.unit + c.bank + c.repeat + c.error_frame + c.remote
    assert c.accepted + drops == c.frames
    assert c.dropped == drops


def snapshot(dec: SkinDecoder) -> list[np.ndarray]:
    return [
        a.copy()
        for a in (
            dec.raw_mm,
            dec.t_rx,
            dec.imu_accel,
            dec.imu_gyro,
            dec.imu_t,
            dec.status_state,
            dec.status_sensor_count,
            dec.status_fw,
            dec.status_faults,
            dec.status_t,
        )
    ]


def assert_unchanged(before: list[np.ndarray], dec: SkinDecoder) -> None:
    for a, b in zip(before, snapshot(dec), strict=True):
        np.testing.assert_array_equal(a, b)


# --- hand-built frames ---------------------------------------------------------------------


def test_hand_built_prox_frame_decodes_to_its_distances() -> None:
    dec = make_decoder()
    # unit 3, bank 1 -> sensors 3, 4, 5 of the unit -> global 13, 14, 15
    assert dec.feed(hand_prox(3, 1, 0, (250, DIST_FREE, DIST_FAULT)), 1.0) is True
    assert dec.raw_mm[13:16].tolist() == [250, 0xFFFF, 0xFFFE]
    assert dec.t_rx[13:16].tolist() == [1.0, 1.0, 1.0]
    assert dec.t_rx[10] == -math.inf
    assert dec.counters.accepted == 1
    assert dec.counters.frames == 1


def test_hand_built_frame_with_explicit_bytes() -> None:
    # unit 0 PROX: id 0x080; distances 0x0102, 0x0304, 0x0506; bank 0, counter 7
    body = bytes([0x02, 0x01, 0x04, 0x03, 0x06, 0x05, 0x07])
    crc = bitwise_crc8(bytes([0x80, 0x00]) + body)
    msg = can.Message(arbitration_id=0x080, is_extended_id=False, data=body + bytes([crc]))
    dec = make_decoder()
    assert dec.feed(msg, 0.5)
    assert dec.raw_mm[0:3].tolist() == [0x0102, 0x0304, 0x0506]


def test_hand_built_imu_and_status_frames() -> None:
    dec = make_decoder()
    row = dec.unit_index[127]
    assert dec.feed(hand_frame(0x4, 127, struct.pack("<hhh", 1000, -9810, 32767), 0, 0), 2.0)
    assert dec.feed(hand_frame(0x5, 127, struct.pack("<hhh", -1, 0, -32768), 0, 0), 2.5)
    assert dec.feed(hand_frame(0x6, 127, struct.pack("<BBHH", 1, 48, 0x0102, 0x8001), 0, 0), 3.0)
    np.testing.assert_allclose(dec.imu_accel[row], [1.0, -9.81, 32.767])
    np.testing.assert_allclose(dec.imu_gyro[row], [-0.001, 0.0, -32.768])
    assert dec.imu_accel_t[row] == 2.0
    assert dec.imu_gyro_t[row] == 2.5
    assert dec.imu_t[row] == 2.5
    assert dec.status_state[row] == 1
    assert dec.status_sensor_count[row] == 48
    assert dec.status_fw[row] == 0x0102
    assert dec.status_faults[row] == 0x8001
    assert dec.status_t[row] == 3.0
    other = dec.unit_index[3]
    assert dec.status_state[other] == STATE_NEVER
    assert dec.imu_t[other] == -math.inf
    assert np.isnan(dec.imu_accel[other]).all()


def test_padding_slots_are_ignored_not_written() -> None:
    raw = np.full(N_TOTAL, 1234, dtype=np.uint16)
    t_rx = np.full(N_TOTAL, 5.0)
    dec = SkinDecoder(UNITS, N_TOTAL, raw_mm=raw, t_rx=t_rx)
    assert raw[16] == DIST_FAULT  # own range initialised to "fault / never"
    assert raw[17] == 1234 and t_rx[17] == 5.0  # index 17..19 belong to nobody here
    # unit 3 bank 2 carries sensor 6 (global 16) and two padding slots
    assert dec.feed(hand_prox(3, 2, 0, (77, DIST_FAULT, DIST_FAULT)), 1.0)
    assert raw[16] == 77 and t_rx[16] == 1.0
    assert raw[17:20].tolist() == [1234, 1234, 1234]
    assert t_rx[17:20].tolist() == [5.0, 5.0, 5.0]
    # padding content is ignored whatever it carries
    assert dec.feed(hand_prox(3, 2, 1, (78, 1, 2)), 1.01)
    assert raw[16] == 78 and raw[17] == 1234


def test_shared_arrays_between_decoders_for_two_buses() -> None:
    raw = np.zeros(8, dtype=np.uint16)
    t_rx = np.zeros(8)
    a = SkinDecoder([UnitSpec(1, 4, 0)], 8, raw_mm=raw, t_rx=t_rx)
    b = SkinDecoder([UnitSpec(1, 4, 4)], 8, raw_mm=raw, t_rx=t_rx)  # same unit id, other bus
    assert a.raw_mm is raw and b.t_rx is t_rx
    assert a.feed(prox_message(1, 0, 0, [1, 2, 3]), 0.1)
    assert b.feed(prox_message(1, 1, 0, [9, 8, 7]), 0.2)
    assert raw.tolist() == [1, 2, 3, DIST_FAULT, 0xFFFE, 0xFFFE, 0xFFFE, 9]
    assert t_rx[3] == -math.inf and t_rx[7] == 0.2


# --- drop reasons and their order -----------------------------------------------------------


def good() -> can.Message:
    return prox_message(3, 0, 0, [1, 2, 3])


def with_data(msg: can.Message, data: bytes) -> can.Message:
    msg.data = bytearray(data)
    msg.dlc = len(data)
    return msg


def flipped(msg: can.Message, byte: int, bit: int) -> can.Message:
    msg.data[byte] ^= 1 << bit
    return msg


def flag(msg: can.Message, name: str) -> can.Message:
    setattr(msg, name, True)
    return msg


CASES: list[tuple[str, can.Message, DropReason]] = [
    (
        "error frame",
        can.Message(is_error_frame=True, arbitration_id=0x20000004),
        DropReason.ERROR_FRAME,
    ),
    ("error flag on a valid frame", flag(good(), "is_error_frame"), DropReason.ERROR_FRAME),
    ("remote flag on a valid frame", flag(good(), "is_remote_frame"), DropReason.REMOTE),
    (
        "remote",
        can.Message(arbitration_id=0x83, is_extended_id=False, is_remote_frame=True, dlc=8),
        DropReason.REMOTE,
    ),
    ("dlc 6", with_data(good(), bytes(6)), DropReason.DLC),
    ("dlc 0", with_data(good(), b""), DropReason.DLC),
    (
        "dlc field 6, 8 bytes",
        can.Message(
            arbitration_id=0x83,
            is_extended_id=False,
            dlc=6,
            data=bytes(prox_message(3, 0, 0, [1, 2, 3]).data),
        ),
        DropReason.DLC,
    ),
    ("extended id", flag(good(), "is_extended_id"), DropReason.TYPE),
    ("fd frame", flag(good(), "is_fd"), DropReason.TYPE),
    (
        "id above 0x7ff",
        can.Message(arbitration_id=0x883, is_extended_id=False, data=bytes(good().data)),
        DropReason.TYPE,
    ),
    (
        "huge id",
        can.Message(arbitration_id=1 << 80, is_extended_id=False, data=bytes(8)),
        DropReason.TYPE,
    ),
    (
        "negative id",
        can.Message(arbitration_id=-1, is_extended_id=False, data=bytes(8)),
        DropReason.TYPE,
    ),
    ("bad crc", flipped(good(), 7, 0), DropReason.CRC),
    ("bad crc payload", flipped(good(), 2, 5), DropReason.CRC),
    ("reserved type 0", hand_frame(0x0, 3, bytes(6), 0, 0), DropReason.TYPE),
    ("reserved type 2", hand_frame(0x2, 3, bytes(6), 0, 0), DropReason.TYPE),
    ("reserved type 15", hand_frame(0xF, 127, bytes(6), 0, 0), DropReason.TYPE),
    ("reserved type, unknown unit", hand_frame(0x7, 50, bytes(6), 0, 0), DropReason.TYPE),
    ("unknown unit", prox_message(50, 0, 0, [1, 2, 3]), DropReason.UNIT),
    ("unknown unit status", status_message(1, 0, 0, 3, 1, 0), DropReason.UNIT),
    ("unknown unit, bad bank", prox_message(50, 15, 0, [1, 2, 3]), DropReason.UNIT),
    ("bank beyond sensors", prox_message(3, 3, 0, [1, 2, 3]), DropReason.BANK),
    ("bank beyond 1-bank unit", prox_message(0, 1, 0, [1, 2, 3]), DropReason.BANK),
    (
        "bad bank and bad crc: crc first",
        flipped(prox_message(3, 3, 0, [1, 2, 3]), 0, 0),
        DropReason.CRC,
    ),
    (
        "unknown unit and bad crc: crc first",
        flipped(prox_message(50, 0, 0, [1, 2, 3]), 1, 1),
        DropReason.CRC,
    ),
    (
        "reserved type and bad crc: crc first",
        flipped(hand_frame(0x2, 3, bytes(6), 0, 0), 7, 7),
        DropReason.CRC,
    ),
    ("accel with bank nibble", hand_frame(0x4, 3, bytes(6), 1, 0), DropReason.BANK),
    ("status with bank nibble", hand_frame(0x6, 127, bytes(6), 15, 0), DropReason.BANK),
]


@pytest.mark.parametrize(("name", "msg", "reason"), CASES, ids=[c[0] for c in CASES])
def test_each_bad_frame_is_dropped_under_its_reason(
    name: str, msg: can.Message, reason: DropReason
) -> None:
    dec = make_decoder()
    before = snapshot(dec)
    assert dec.feed(msg, 1.0) is False
    counts = dec.counters.as_dict()
    assert counts[reason.value] == 1, counts
    assert counts["frames"] == 1
    assert counts["accepted"] == 0
    check_invariant(dec.counters)
    assert_unchanged(before, dec)
    assert dec.units_seen() == 0 and dec.sensors_seen() == 0


def test_a_dropped_frame_changes_no_reading() -> None:
    dec = make_decoder()
    assert dec.feed(prox_message(3, 0, 0, [10, 20, 30]), 1.0)
    before = snapshot(dec)
    bad = prox_message(3, 0, 1, [99, 99, 99])
    bad.data[0] ^= 0x10
    assert not dec.feed(bad, 1.01)
    assert not dec.feed(prox_message(3, 0, 0, [99, 99, 99]), 1.02)  # repeat
    assert not dec.feed(prox_message(3, 5, 1, [99, 99, 99]), 1.02)  # bank
    assert_unchanged(before, dec)
    # and the bad-CRC frame did not advance the stream: counter 1 is still in order
    assert dec.feed(prox_message(3, 0, 1, [11, 21, 31]), 1.03)
    assert dec.counters.lost == 0
    assert dec.raw_mm[10:13].tolist() == [11, 21, 31]


@pytest.mark.parametrize(
    "msg",
    [
        None,
        object(),
        42,
        "frame",
        can.Message(arbitration_id=0x83, is_extended_id=False, data=None),
    ],
    ids=repr,
)
def test_garbage_objects_never_raise(msg: Any) -> None:
    dec = make_decoder()
    assert dec.feed(msg, 0.0) is False
    assert dec.counters.frames == 1
    check_invariant(dec.counters)


def garbage_messages() -> list[can.Message]:
    out = []
    m = good()
    m.data = [300] * 8  # type: ignore[assignment]
    out.append(m)
    m = good()
    m.data = "abcdefgh"  # type: ignore[assignment]
    out.append(m)
    m = good()
    m.data = None  # type: ignore[assignment]
    out.append(m)
    m = good()
    m.dlc = None  # type: ignore[assignment]
    out.append(m)
    m = good()
    m.arbitration_id = "0x83"  # type: ignore[assignment]
    out.append(m)
    m = good()
    m.arbitration_id = 131.0  # type: ignore[assignment]
    out.append(m)
    m = good()
    m.data = bytearray(64)
    m.dlc = 15
    m.is_fd = True
    out.append(m)
    return out


@pytest.mark.parametrize("msg", garbage_messages())
def test_malformed_message_fields_are_dropped(msg: can.Message) -> None:
    dec = make_decoder()
    assert dec.feed(msg, 0.0) is False
    check_invariant(dec.counters)
    assert dec.counters.accepted == 0


def test_unusual_but_valid_field_types_are_accepted() -> None:
    dec = make_decoder()
    m = good()
    m.data = bytes(m.data)  # type: ignore[assignment]
    assert dec.feed(m, np.float64(1.0))
    m = prox_message(3, 0, 1, [4, 5, 6])
    m.data = list(m.data)  # type: ignore[assignment]
    m.arbitration_id = np.int64(m.arbitration_id)  # type: ignore[assignment]
    assert dec.feed(m, 2)  # int time
    m = prox_message(3, 0, 2, [7, 8, 9])
    m.data = memoryview(bytes(m.data))  # type: ignore[assignment]
    assert dec.feed(m, 2.001)
    assert dec.raw_mm[10:13].tolist() == [7, 8, 9]


def test_non_numeric_time_is_counted_not_raised() -> None:
    dec = make_decoder()
    assert dec.feed(good(), "now") is False  # type: ignore[arg-type]
    check_invariant(dec.counters)
    assert dec.t_rx[10] == -math.inf


# --- counters --------------------------------------------------------------------------------


def test_in_order_frames_count_no_loss() -> None:
    dec = make_decoder()
    for k in range(40):
        assert dec.feed(prox_message(3, 1, k % 16, [k, k, k]), 0.02 * k)
    assert dec.counters.accepted == 40
    assert dec.counters.lost == 0


def test_lost_counting_across_wrap_15_to_2_counts_2() -> None:
    dec = make_decoder()
    assert dec.feed(prox_message(3, 0, 14, [1, 1, 1]), 1.00)
    assert dec.feed(prox_message(3, 0, 15, [1, 1, 1]), 1.02)
    assert dec.feed(prox_message(3, 0, 2, [2, 2, 2]), 1.04)
    assert dec.counters.lost == 2
    assert dec.counters.accepted == 3
    assert dec.raw_mm[10] == 2


def test_gap_of_15_counts_14_lost_and_wrap_15_to_0_is_in_order() -> None:
    dec = make_decoder()
    dec.feed(prox_message(3, 0, 15, [1, 1, 1]), 1.0)
    dec.feed(prox_message(3, 0, 0, [1, 1, 1]), 1.01)
    assert dec.counters.lost == 0
    dec.feed(prox_message(3, 0, 15, [1, 1, 1]), 1.02)
    assert dec.counters.lost == 14


def test_repeated_counter_is_dropped() -> None:
    dec = make_decoder()
    assert dec.feed(prox_message(3, 0, 5, [1, 1, 1]), 1.00)
    assert not dec.feed(prox_message(3, 0, 5, [2, 2, 2]), 1.01)
    assert dec.counters.repeat == 1
    assert dec.raw_mm[10] == 1
    assert dec.t_rx[10] == 1.00


def test_streams_are_per_identifier_and_bank() -> None:
    dec = make_decoder()
    assert dec.feed(prox_message(3, 0, 5, [1, 1, 1]), 1.0)
    assert dec.feed(prox_message(3, 1, 5, [1, 1, 1]), 1.0)  # other bank: own stream
    assert dec.feed(accel_message(3, 5, [0, 0, 0]), 1.0)  # other identifier
    assert dec.feed(gyro_message(3, 5, [0, 0, 0]), 1.0)
    assert dec.feed(status_message(3, 5, 0, 7, 1, 0), 1.0)
    assert dec.feed(prox_message(0, 0, 5, [1, 1, 1]), 1.0)  # other unit
    assert dec.counters.repeat == 0 and dec.counters.lost == 0
    assert not dec.feed(accel_message(3, 5, [0, 0, 0]), 1.001)
    assert dec.counters.repeat == 1


def test_stale_stream_resets_the_counter_check() -> None:
    dec = make_decoder(stale_after=0.060)
    assert dec.feed(prox_message(3, 0, 5, [1, 1, 1]), 1.000)
    # within 60 ms: a gap counts as loss
    assert dec.feed(prox_message(3, 0, 8, [1, 1, 1]), 1.059)
    assert dec.counters.lost == 2
    # more than 60 ms without an accepted frame: the stream is stale, accepted as is
    assert dec.feed(prox_message(3, 0, 0, [2, 2, 2]), 1.120)
    assert dec.counters.lost == 2
    # even the same counter value as before the gap is accepted after staleness
    assert dec.feed(prox_message(3, 0, 0, [3, 3, 3]), 1.300)
    assert dec.counters.repeat == 0
    assert dec.counters.accepted == 4
    assert dec.raw_mm[10] == 3


def test_dropped_frames_do_not_keep_a_stream_fresh() -> None:
    dec = make_decoder(stale_after=0.060)
    assert dec.feed(prox_message(3, 0, 5, [1, 1, 1]), 1.000)
    assert not dec.feed(prox_message(3, 0, 5, [1, 1, 1]), 1.050)  # repeat, not accepted
    assert dec.feed(prox_message(3, 0, 9, [1, 1, 1]), 1.100)  # 100 ms after last accepted
    assert dec.counters.lost == 0


def test_status_streams_use_at_least_three_status_periods() -> None:
    dec = make_decoder(stale_after=0.060)
    assert dec.feed(status_message(3, 0, 0, 7, 1, 0), 1.0)
    assert not dec.feed(status_message(3, 0, 0, 7, 1, 0), 1.1)  # 10 Hz repeat: detected
    assert dec.feed(status_message(3, 3, 0, 7, 1, 0), 1.2)
    assert dec.counters.repeat == 1 and dec.counters.lost == 2
    assert dec.feed(status_message(3, 9, 0, 7, 1, 0), 1.501)  # > 300 ms: stale
    assert dec.counters.lost == 2


def test_imu_streams_use_stale_after() -> None:
    dec = make_decoder(stale_after=0.060)
    assert dec.feed(accel_message(3, 0, [0, 0, 1]), 1.0)
    assert dec.feed(accel_message(3, 4, [0, 0, 1]), 1.04)
    assert dec.counters.lost == 3
    assert dec.feed(accel_message(3, 0, [0, 0, 1]), 1.2)
    assert dec.counters.lost == 3


def test_units_seen_and_sensors_seen() -> None:
    dec = make_decoder()
    assert dec.units_seen() == 0 and dec.sensors_seen() == 0
    dec.feed(prox_message(3, 2, 0, [1, DIST_FAULT, DIST_FAULT]), 1.0)  # 1 real sensor
    assert dec.sensors_seen() == 1 and dec.units_seen() == 1
    dec.feed(prox_message(3, 0, 0, [DIST_FAULT, DIST_FREE, 5]), 1.0)  # faults still count
    assert dec.sensors_seen() == 4
    dec.feed(prox_message(3, 0, 1, [1, 1, 1]), 1.01)
    assert dec.sensors_seen() == 4
    dec.feed(status_message(0, 0, 0, 3, 1, 0), 1.0)
    assert dec.units_seen() == 2 and dec.sensors_seen() == 4
    dec.feed(prox_message(50, 0, 0, [1, 1, 1]), 1.0)  # unknown unit
    assert dec.units_seen() == 2


def test_counters_api() -> None:
    names = [f.name for f in fields(Counters)]
    assert names == [
        "frames", "accepted", "lost", "dlc", "crc", "type", "unit", "bank", "repeat",
        "error_frame", "remote",
    ]  # fmt: skip
    assert {r.value for r in DropReason} == set(names) - {"frames", "accepted", "lost"}
    a = Counters(frames=3, accepted=2, crc=1, lost=5)
    b = Counters(frames=1, remote=1)
    a.add(b)
    assert a.as_dict() == {
        "frames": 4, "accepted": 2, "lost": 5, "dlc": 0, "crc": 1, "type": 0, "unit": 0,
        "bank": 0, "repeat": 0, "error_frame": 0, "remote": 1,
    }  # fmt: skip
    assert list(a.as_dict()) == names
    snap = a.copy()
    a.frames += 1
    assert snap.frames == 4


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"units": [UnitSpec(1, 3, 0), UnitSpec(1, 3, 3)]}, r"unit_id 1 is configured twice"),
        (
            {"units": [UnitSpec(1, 3, 0), UnitSpec(2, 3, 2)]},
            r"unit 2: sensor range 2\.\.4 overlaps unit 1",
        ),
        ({"units": [UnitSpec(1, 3, 9)]}, r"unit 1: sensors 9\.\.11 exceed n_total_sensors=10"),
        ({"units": [(1, 3, 0)]}, r"units\[0\] must be a UnitSpec"),
        ({"stale_after": 0.0}, r"stale_after must be finite and > 0"),
        ({"stale_after": math.nan}, r"stale_after"),
        ({"n_total_sensors": -1}, r"n_total_sensors must be >= 0"),
        (
            {"raw_mm": np.zeros(10, dtype=np.int32)},
            r"raw_mm must have dtype uint16 and shape \(10,\)",
        ),
        ({"raw_mm": np.zeros(9, dtype=np.uint16)}, r"raw_mm .* got dtype uint16 and shape \(9,\)"),
        ({"t_rx": np.zeros(10, dtype=np.float32)}, r"t_rx must have dtype float64"),
        ({"t_rx": [0.0] * 10}, r"t_rx must be a numpy array"),
    ],
)
def test_configuration_errors_name_the_problem(kwargs: dict[str, Any], match: str) -> None:
    args: dict[str, Any] = {"units": [UnitSpec(1, 3, 0)], "n_total_sensors": 10}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        SkinDecoder(**args)


def test_read_only_array_is_rejected() -> None:
    arr = np.zeros(10, dtype=np.uint16)
    arr.flags.writeable = False
    with pytest.raises(ValueError, match="raw_mm must be writeable"):
        SkinDecoder([UnitSpec(1, 3, 0)], 10, raw_mm=arr)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((128, 3, 0), r"UnitSpec.unit_id must be 0\.\.127, got 128"),
        ((1, 0, 0), r"UnitSpec.n_sensors must be 1\.\.48, got 0"),
        ((1, 49, 0), r"UnitSpec.n_sensors must be 1\.\.48, got 49"),
        ((1, 3, -1), r"UnitSpec.first_index must be >= 0, got -1"),
        ((1, 3.0, 0), r"UnitSpec.n_sensors must be an integer"),
    ],
)
def test_unit_spec_validates(args: tuple[Any, ...], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        UnitSpec(*args)


def test_empty_configuration_drops_everything_as_unit() -> None:
    dec = SkinDecoder([], 0)
    assert not dec.feed(good(), 0.0)
    assert dec.counters.unit == 1


# --- properties ------------------------------------------------------------------------------

units_st = st.sampled_from(UNITS)


@st.composite
def valid_frames(draw: st.DrawFn) -> tuple[can.Message, str, int, tuple[Any, ...]]:
    u = draw(units_st)
    kind = draw(st.sampled_from(["prox", "accel", "gyro", "status"]))
    ctr = draw(st.integers(0, 15))
    if kind == "prox":
        bank = draw(st.integers(0, u.n_banks - 1))
        d = tuple(draw(st.lists(st.integers(0, 0xFFFF), min_size=3, max_size=3)))
        return prox_message(u.unit_id, bank, ctr, d), kind, u.unit_id, (bank, d)
    if kind in ("accel", "gyro"):
        v = tuple(draw(st.lists(st.floats(-40.0, 40.0), min_size=3, max_size=3)))
        fn = accel_message if kind == "accel" else gyro_message
        return fn(u.unit_id, ctr, v), kind, u.unit_id, v
    s = (
        draw(st.integers(0, 2)),
        draw(st.integers(0, 255)),
        draw(st.integers(0, 0xFFFF)),
        draw(st.integers(0, 0xFFFF)),
    )
    return status_message(u.unit_id, ctr, *s), kind, u.unit_id, s


@settings(max_examples=300, deadline=None)
@given(valid_frames(), st.floats(0.0, 1e6))
def test_round_trip_every_frame_type(
    frame: tuple[can.Message, str, int, tuple[Any, ...]], t: float
) -> None:
    msg, kind, unit, values = frame
    dec = make_decoder()
    assert dec.feed(msg, t) is True
    u = next(x for x in UNITS if x.unit_id == unit)
    row = dec.unit_index[unit]
    if kind == "prox":
        bank, d = values
        for k in range(3):
            s = 3 * bank + k
            if s < u.n_sensors:
                assert dec.raw_mm[u.first_index + s] == d[k]
                assert dec.t_rx[u.first_index + s] == t
    elif kind in ("accel", "gyro"):
        arr = dec.imu_accel if kind == "accel" else dec.imu_gyro
        for k in range(3):
            assert abs(arr[row, k] - max(-32.768, min(32.767, values[k]))) <= 0.0005 + 1e-9
        assert dec.imu_t[row] == t
    else:
        assert (
            int(dec.status_state[row]),
            int(dec.status_sensor_count[row]),
            int(dec.status_fw[row]),
            int(dec.status_faults[row]),
        ) == values
        assert dec.status_t[row] == t


@settings(max_examples=200, deadline=None)
@given(valid_frames(), st.data())
def test_any_single_bit_flip_of_a_valid_frame_is_rejected_by_crc(
    frame: tuple[can.Message, str, int, tuple[Any, ...]], data: st.DataObject
) -> None:
    msg = frame[0]
    bit = data.draw(st.integers(0, 64 + 11 - 1))
    if bit < 64:
        msg.data[bit // 8] ^= 1 << (bit % 8)
    else:
        msg.arbitration_id ^= 1 << (bit - 64)  # the CRC covers the identifier too
    dec = make_decoder()
    before = snapshot(dec)
    assert dec.feed(msg, 1.0) is False
    assert dec.counters.crc == 1
    assert_unchanged(before, dec)


def random_message(draw: st.DrawFn) -> can.Message:
    n = draw(st.integers(0, 12))
    return can.Message(
        arbitration_id=draw(st.one_of(st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF))),
        is_extended_id=draw(st.booleans()),
        is_remote_frame=draw(st.booleans()),
        is_error_frame=draw(st.booleans()),
        is_fd=draw(st.booleans()),
        dlc=draw(st.one_of(st.just(n), st.integers(0, 15))),
        data=draw(st.binary(min_size=n, max_size=n)),
    )


junk_messages = st.composite(random_message)


class Oracle:
    """A straightforward restatement of the spec (and the documented decisions)."""

    def __init__(self, units: tuple[UnitSpec, ...], stale: float) -> None:
        self.units = {u.unit_id: u for u in units}
        self.stale = stale
        self.streams: dict[tuple[int, int], tuple[int, float]] = {}
        self.counts = dict.fromkeys(Counters().as_dict(), 0)
        self.readings: dict[int, tuple[int, float]] = {}

    def feed(self, m: can.Message, t: float) -> bool:
        self.counts["frames"] += 1
        reason = self._classify(m, t)
        if reason is None:
            self.counts["accepted"] += 1
            return True
        self.counts[reason] += 1
        return False

    def _classify(self, m: can.Message, t: float) -> str | None:
        if m.is_error_frame:
            return "error_frame"
        if m.is_remote_frame:
            return "remote"
        if len(m.data) != 8 or m.dlc != 8:
            return "dlc"
        if m.is_extended_id or m.is_fd or not 0 <= m.arbitration_id <= 0x7FF:
            return "type"
        aid, d = m.arbitration_id, bytes(m.data)
        if bitwise_crc8(bytes([aid & 0xFF, aid >> 8]) + d[:7]) != d[7]:
            return "crc"
        ftype, unit, bank, ctr = aid >> 7, aid & 0x7F, d[6] >> 4, d[6] & 15
        if ftype not in (1, 4, 5, 6):
            return "type"
        if unit not in self.units:
            return "unit"
        u = self.units[unit]
        if (ftype == 1 and 3 * bank >= u.n_sensors) or (ftype != 1 and bank != 0):
            return "bank"
        window = max(self.stale, 0.3) if ftype == 6 else self.stale
        last = self.streams.get((aid, bank))
        if last is not None and t - last[1] <= window:
            diff = (ctr - last[0]) % 16
            if diff == 0:
                return "repeat"
            self.counts["lost"] += diff - 1
        self.streams[(aid, bank)] = (ctr, t)
        if ftype == 1:
            for k in range(3):
                if 3 * bank + k < u.n_sensors:
                    v = struct.unpack_from("<H", d, 2 * k)[0]
                    self.readings[u.first_index + 3 * bank + k] = (v, t)
        return None


@st.composite
def frame_streams(draw: st.DrawFn) -> list[tuple[can.Message, float]]:
    """Mostly plausible traffic with repeats, skips, corruption and junk mixed in."""
    out: list[tuple[can.Message, float]] = []
    t = draw(st.floats(0.0, 100.0))
    ctrs: dict[tuple[int, str, int], int] = {}
    prev: tuple[UnitSpec, str, int] | None = None
    for _ in range(draw(st.integers(1, 40))):
        t += draw(st.sampled_from([0.0, 0.001, 0.001, 0.005, 0.02, 0.02, 0.059, 0.061, 0.2, 0.35]))
        what = draw(
            st.sampled_from(
                ["ok"] * 6
                + ["repeat", "skip", "flip", "dlc", "random", "unknown", "bank", "special"]
            )
        )
        if what == "random":
            out.append((random_message(draw), t))
            continue
        if what in ("repeat", "skip") and prev is not None:
            u, kind, bank = prev  # make repeats and gaps hit a live stream
        else:
            u = draw(units_st)
            kind = draw(st.sampled_from(["prox", "prox", "accel", "gyro", "status"]))
            bank = draw(st.integers(0, u.n_banks - 1)) if kind == "prox" else 0
        prev = (u, kind, bank)
        key = (u.unit_id, kind, bank)
        ctr = ctrs.get(key, draw(st.integers(0, 15)))
        if what == "skip":
            ctr = (ctr + draw(st.integers(1, 15))) % 16
        if what != "repeat":
            ctr = (ctr + 1) % 16
        ctrs[key] = ctr
        unit = draw(st.integers(4, 126)) if what == "unknown" else u.unit_id
        if kind == "prox":
            if what == "bank":
                bank = draw(st.integers(u.n_banks, 15)) if u.n_banks < 16 else bank
            dist = draw(st.lists(st.integers(0, 0xFFFF), min_size=3, max_size=3))
            msg = prox_message(unit, bank, ctr, dist)
        elif kind == "accel":
            msg = accel_message(unit, ctr, [draw(st.floats(-50, 50)) for _ in range(3)])
        elif kind == "gyro":
            msg = gyro_message(unit, ctr, [draw(st.floats(-50, 50)) for _ in range(3)])
        else:
            msg = status_message(unit, ctr, 0, u.n_sensors, 1, 0)
        if what == "flip":
            bit = draw(st.integers(0, 63))
            msg.data[bit // 8] ^= 1 << (bit % 8)
        elif what == "dlc":
            n = draw(st.integers(0, 7))
            msg.data = msg.data[:n]
            msg.dlc = draw(st.sampled_from([n, 8]))
        elif what == "special":
            flag = draw(
                st.sampled_from(["is_error_frame", "is_remote_frame", "is_extended_id", "is_fd"])
            )
            setattr(msg, flag, True)
        out.append((msg, t))
    return out


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frame_streams())
def test_decoder_matches_the_spec_oracle_on_mixed_traffic(
    stream: list[tuple[can.Message, float]],
) -> None:
    dec = make_decoder()
    oracle = Oracle(UNITS, 0.060)
    for msg, t in stream:
        assert dec.feed(msg, t) == oracle.feed(msg, t)
        check_invariant(dec.counters)
    assert dec.counters.as_dict() == oracle.counts
    for idx in range(N_TOTAL):
        if idx in oracle.readings:
            assert (int(dec.raw_mm[idx]), float(dec.t_rx[idx])) == oracle.readings[idx]
        else:
            assert dec.t_rx[idx] == -math.inf
            assert dec.raw_mm[idx] == DIST_FAULT


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(junk_messages(), st.floats(allow_nan=True, allow_infinity=True)), max_size=20
    )
)
def test_random_junk_never_raises_and_is_never_accepted(
    stream: list[tuple[can.Message, float]],
) -> None:
    dec = make_decoder()
    for msg, t in stream:
        if dec.feed(msg, t):
            # only a frame that happens to be fully valid may be accepted
            assert not (
                msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd
            )
            assert len(msg.data) == 8 and msg.dlc == 8
            aid = msg.arbitration_id
            assert bitwise_crc8(bytes([aid & 0xFF, aid >> 8]) + bytes(msg.data[:7])) == msg.data[7]
    assert dec.counters.frames == len(stream)
    check_invariant(dec.counters)


def test_encode_prox_matches_hand_built_bytes() -> None:
    assert encode_prox(3, 1, 0, [250, DIST_FREE, DIST_FAULT]) == bytes(
        hand_prox(3, 1, 0, (250, DIST_FREE, DIST_FAULT)).data
    )
