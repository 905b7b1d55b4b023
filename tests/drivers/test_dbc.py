"""skin.dbc and the driver agree on every field, in both directions."""

from __future__ import annotations

import struct
from typing import Any

import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.skin_can import (
    DBC_PATH,
    SkinDecoder,
    UnitSpec,
    encode_accel,
    encode_gyro,
    encode_prox,
    encode_status,
    make_id,
    make_message,
)
from tests.drivers.oracle import bitwise_crc8


@pytest.fixture(scope="module")
def db() -> Any:
    return cantools.database.load_file(str(DBC_PATH), strict=True)


UNIT = UnitSpec(unit_id=0, n_sensors=48, first_index=0)

LAYOUT: dict[str, dict[str, tuple[int, int, bool, float, str | None]]] = {
    # message: {signal: (start, length, signed, scale, unit)}
    "SKIN_PROX": {
        "Bank": (52, 4, False, 1, None),
        "Counter": (48, 4, False, 1, None),
        "CRC": (56, 8, False, 1, None),
        **{
            f"Sensor{3 * b + k:02d}_mm": (16 * k, 16, False, 1, "mm")
            for b in range(16)
            for k in range(3)
        },
    },
    "SKIN_ACCEL": {
        "AccelX": (0, 16, True, 0.001, "m/s^2"),
        "AccelY": (16, 16, True, 0.001, "m/s^2"),
        "AccelZ": (32, 16, True, 0.001, "m/s^2"),
        "Bank": (52, 4, False, 1, None),
        "Counter": (48, 4, False, 1, None),
        "CRC": (56, 8, False, 1, None),
    },
    "SKIN_GYRO": {
        "GyroX": (0, 16, True, 0.001, "rad/s"),
        "GyroY": (16, 16, True, 0.001, "rad/s"),
        "GyroZ": (32, 16, True, 0.001, "rad/s"),
        "Bank": (52, 4, False, 1, None),
        "Counter": (48, 4, False, 1, None),
        "CRC": (56, 8, False, 1, None),
    },
    "SKIN_STATUS": {
        "State": (0, 8, False, 1, None),
        "SensorCount": (8, 8, False, 1, None),
        "FirmwareVersion": (16, 16, False, 1, None),
        "FaultFlags": (32, 16, False, 1, None),
        "Bank": (52, 4, False, 1, None),
        "Counter": (48, 4, False, 1, None),
        "CRC": (56, 8, False, 1, None),
    },
}
TYPES = {"SKIN_PROX": 0x1, "SKIN_ACCEL": 0x4, "SKIN_GYRO": 0x5, "SKIN_STATUS": 0x6}


def test_dbc_describes_the_four_frames_of_unit_0(db: Any) -> None:
    assert sorted(m.name for m in db.messages) == sorted(LAYOUT)
    for m in db.messages:
        assert m.frame_id == make_id(TYPES[m.name], 0)
        assert not m.is_extended_frame
        assert m.length == 8
        sigs = {s.name: s for s in m.signals}
        assert set(sigs) == set(LAYOUT[m.name])
        for name, (start, length, signed, scale, unit) in LAYOUT[m.name].items():
            s = sigs[name]
            assert s.byte_order == "little_endian", name
            assert (s.start, s.length, s.is_signed, s.scale, s.offset) == (
                start, length, signed, scale, 0
            ), name  # fmt: skip
            assert (s.unit or None) == unit, name
    prox = db.get_message_by_name("SKIN_PROX")
    assert prox.is_multiplexed()
    bank = prox.get_signal_by_name("Bank")
    assert bank.is_multiplexer
    for b in range(16):
        for k in range(3):
            assert prox.get_signal_by_name(f"Sensor{3 * b + k:02d}_mm").multiplexer_ids == [b]


def test_dbc_comments_explain_the_identifier_and_crc() -> None:
    text = DBC_PATH.read_text()
    assert "(type << 7) | unit_id" in text
    assert "CRC-8/SAE-J1850" in text


def test_dbc_value_tables(db: Any) -> None:
    prox = db.get_message_by_name("SKIN_PROX")
    choices = prox.get_signal_by_name("Sensor00_mm").choices
    assert {int(k): str(v) for k, v in choices.items()} == {0xFFFF: "free", 0xFFFE: "fault"}
    state = db.get_message_by_name("SKIN_STATUS").get_signal_by_name("State").choices
    assert {int(k): str(v) for k, v in state.items()} == {0: "ok", 1: "starting", 2: "fault"}


def decode(db: Any, ftype: int, data: bytes) -> dict[str, Any]:
    # the DBC describes unit 0; any unit's frame has the same layout
    return dict(db.decode_message(make_id(ftype, 0), data, decode_choices=False, scaling=True))


dist = st.lists(st.integers(0, 0xFFFF), min_size=3, max_size=3)
ctr = st.integers(0, 15)
unit_id = st.integers(0, 127)
vec = st.lists(st.floats(-32.768, 32.767), min_size=3, max_size=3)


@settings(max_examples=150, deadline=None)
@given(unit_id, st.integers(0, 15), ctr, dist)
def test_prox_driver_encode_dbc_decode(db: Any, unit: int, bank: int, c: int, d: list[int]) -> None:
    data = encode_prox(unit, bank, c, d)
    sig = decode(db, 0x1, data)
    expected = {f"Sensor{3 * bank + k:02d}_mm": d[k] for k in range(3)}
    expected.update(Bank=bank, Counter=c, CRC=data[7])
    assert sig == expected


@settings(max_examples=100, deadline=None)
@given(unit_id, ctr, vec, st.booleans())
def test_imu_driver_encode_dbc_decode(
    db: Any, unit: int, c: int, v: list[float], gyro: bool
) -> None:
    ftype, prefix, enc = (0x5, "Gyro", encode_gyro) if gyro else (0x4, "Accel", encode_accel)
    data = enc(unit, c, v)
    sig = decode(db, ftype, data)
    assert sig["Counter"] == c and sig["Bank"] == 0 and sig["CRC"] == data[7]
    for k, ax in enumerate("XYZ"):
        assert sig[prefix + ax] == pytest.approx(v[k], abs=0.0005 + 1e-9)


@settings(max_examples=100, deadline=None)
@given(
    unit_id,
    ctr,
    st.integers(0, 2),
    st.integers(0, 255),
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFF),
)
def test_status_driver_encode_dbc_decode(
    db: Any, unit: int, c: int, state: int, count: int, fw: int, faults: int
) -> None:
    data = encode_status(unit, c, state, count, fw, faults)
    assert decode(db, 0x6, data) == {
        "State": state, "SensorCount": count, "FirmwareVersion": fw, "FaultFlags": faults,
        "Bank": 0, "Counter": c, "CRC": data[7],
    }  # fmt: skip


def dbc_encode(db: Any, name: str, unit: int, signals: dict[str, Any]) -> tuple[int, bytes]:
    """Encode with cantools; fill in the CRC with an independent bitwise CRC."""
    msg = db.get_message_by_name(name)
    aid = msg.frame_id | unit
    raw = bytearray(msg.encode({**signals, "CRC": 0}, strict=True))
    raw[7] = bitwise_crc8(bytes((aid & 0xFF, aid >> 8)) + bytes(raw[:7]))
    return aid, bytes(raw)


@settings(max_examples=100, deadline=None)
@given(unit_id, st.integers(0, 15), ctr, dist)
def test_prox_dbc_encode_driver_decode(db: Any, unit: int, bank: int, c: int, d: list[int]) -> None:
    signals = {f"Sensor{3 * bank + k:02d}_mm": d[k] for k in range(3)}
    aid, data = dbc_encode(db, "SKIN_PROX", unit, {**signals, "Bank": bank, "Counter": c})
    assert data == encode_prox(unit, bank, c, d)
    dec = SkinDecoder([UnitSpec(unit, 48, 0)], 48)
    assert dec.feed(make_message(aid, data), 1.0)
    assert dec.raw_mm[3 * bank : 3 * bank + 3].tolist() == d


@settings(max_examples=100, deadline=None)
@given(unit_id, ctr, st.lists(st.integers(-32768, 32767), min_size=3, max_size=3), st.booleans())
def test_imu_dbc_encode_driver_decode(
    db: Any, unit: int, c: int, raw: list[int], gyro: bool
) -> None:
    name, prefix = ("SKIN_GYRO", "Gyro") if gyro else ("SKIN_ACCEL", "Accel")
    signals = {prefix + ax: raw[k] * 0.001 for k, ax in enumerate("XYZ")}
    aid, data = dbc_encode(db, name, unit, {**signals, "Bank": 0, "Counter": c})
    assert struct.unpack_from("<hhh", data) == tuple(raw)
    dec = SkinDecoder([UnitSpec(unit, 1, 0)], 1)
    assert dec.feed(make_message(aid, data), 1.0)
    arr = dec.imu_gyro if gyro else dec.imu_accel
    np.testing.assert_allclose(arr[0], np.array(raw) * 0.001, rtol=0, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(
    unit_id,
    ctr,
    st.integers(0, 255),
    st.integers(0, 255),
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFF),
)
def test_status_dbc_encode_driver_decode(
    db: Any, unit: int, c: int, state: int, count: int, fw: int, faults: int
) -> None:
    signals = {"State": state, "SensorCount": count, "FirmwareVersion": fw, "FaultFlags": faults}
    aid, data = dbc_encode(db, "SKIN_STATUS", unit, {**signals, "Bank": 0, "Counter": c})
    dec = SkinDecoder([UnitSpec(unit, 1, 0)], 1)
    assert dec.feed(make_message(aid, data), 1.0)
    assert (
        int(dec.status_state[0]),
        int(dec.status_sensor_count[0]),
        int(dec.status_fw[0]),
        int(dec.status_faults[0]),
    ) == (state, count, fw, faults)


def test_config_ships_the_same_dbc() -> None:
    """config/skin.dbc (for other CAN tools) is the driver's own file, byte for byte."""
    from pathlib import Path

    from drivers.skin_can import DBC_PATH

    shipped = Path(__file__).resolve().parents[2] / "config" / "skin.dbc"
    assert shipped.read_bytes() == Path(DBC_PATH).read_bytes()
