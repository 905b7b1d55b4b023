"""BusReader on python-can's virtual bus, and replay of logs written by python-can."""

from __future__ import annotations

import json
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from drivers.skin_can import (
    BusReader,
    Counters,
    ReplayResult,
    SkinDecoder,
    UnitSpec,
    accel_message,
    gyro_message,
    make_message,
    prox_message,
    replay_log,
    seal,
    status_message,
)

UNITS = (
    UnitSpec(unit_id=1, n_sensors=5, first_index=0),
    UnitSpec(unit_id=2, n_sensors=3, first_index=5),
)


@pytest.fixture
def bus_pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    channel = f"test-{uuid.uuid4()}"
    rx = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    tx = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        yield rx, tx
    finally:
        tx.shutdown()
        rx.shutdown()


def test_drain_reads_everything_pending_without_blocking(
    bus_pair: tuple[can.BusABC, can.BusABC],
) -> None:
    rx, tx = bus_pair
    dec = SkinDecoder(UNITS, 8)
    reader = BusReader(rx, dec)
    assert reader.drain(now=0.0) == 0  # empty bus: returns at once
    for k in range(10):
        tx.send(prox_message(1, k % 2, k // 2, [k, k, k]))
    tx.send(status_message(2, 0, 0, 3, 1, 0))
    bad = prox_message(2, 0, 0, [1, 2, 3])
    bad.data[7] ^= 0xFF
    tx.send(bad)
    assert reader.drain(now=5.0) == 12
    assert dec.counters.frames == 12
    assert dec.counters.accepted == 11
    assert dec.counters.crc == 1
    assert dec.t_rx[0] == 5.0  # the loop clock, not the message timestamp
    assert dec.raw_mm[0:5].tolist() == [8, 8, 8, 9, 9]
    assert reader.drain(now=5.01) == 0
    assert reader.bus_errors == 0


def test_drain_stops_at_max_frames(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    rx, tx = bus_pair
    dec = SkinDecoder(UNITS, 8)
    reader = BusReader(rx, dec)
    for k in range(16):
        tx.send(prox_message(1, 0, k, [k, k, k]))
    assert reader.drain(now=1.0, max_frames=10) == 10
    assert reader.drain(now=1.001, max_frames=10) == 6
    assert dec.counters.accepted == 16 and dec.counters.lost == 0


def test_drain_can_use_message_timestamps() -> None:
    channel = f"test-{uuid.uuid4()}"
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        dec = SkinDecoder(UNITS, 8)
        reader = BusReader(rx, dec, use_msg_timestamp=True)
        tx.send(prox_message(1, 0, 0, [1, 2, 3], timestamp=123.25))
        tx.send(prox_message(1, 0, 1, [1, 2, 3], timestamp=123.27))
        assert reader.drain(now=0.0) == 2
        assert dec.t_rx[0] == 123.27
        assert dec.counters.accepted == 2
    finally:
        tx.shutdown()
        rx.shutdown()


class FailingBus(can.BusABC):
    """A bus whose recv raises after a number of frames."""

    def __init__(self, frames: list[can.Message], exc: Exception) -> None:
        self.frames = list(frames)
        self.exc = exc
        self.shutdowns = 0
        super().__init__(channel="failing")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.frames:
            return self.frames.pop(0), False
        raise self.exc

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("read-only")

    def shutdown(self) -> None:
        self.shutdowns += 1
        super().shutdown()


@pytest.mark.parametrize(
    "exc", [can.CanOperationError("bus off"), can.CanError("generic"), OSError(100, "Network down")]
)
def test_recv_errors_are_counted_and_end_the_drain(exc: Exception) -> None:
    bus = FailingBus([prox_message(1, 0, 0, [1, 2, 3]), prox_message(1, 0, 1, [1, 2, 3])], exc)
    reader = BusReader(bus, SkinDecoder(UNITS, 8))
    assert reader.drain(now=1.0) == 2
    assert reader.bus_errors == 1
    assert reader.last_bus_error is not None and type(exc).__name__ in reader.last_bus_error
    assert reader.drain(now=1.1) == 0
    assert reader.bus_errors == 2
    reader.close()


def test_close_is_idempotent_and_drain_after_close_reads_nothing() -> None:
    bus = FailingBus([prox_message(1, 0, 0, [1, 2, 3])], can.CanError("x"))
    with BusReader(bus, SkinDecoder(UNITS, 8)) as reader:
        pass
    assert reader.closed
    reader.close()
    assert bus.shutdowns == 1
    assert reader.drain(now=0.0) == 0
    assert reader.decoder.counters.frames == 0


def test_close_shuts_a_virtual_bus_down() -> None:
    channel = f"test-{uuid.uuid4()}"
    bus = can.Bus(interface="virtual", channel=channel)
    reader = BusReader(bus, SkinDecoder(UNITS, 8))
    reader.close()
    reader.close()
    with pytest.raises(can.CanOperationError):
        bus.send(prox_message(1, 0, 0, [1, 2, 3]))


# --- replay ----------------------------------------------------------------------------------


def scenario() -> tuple[list[can.Message], dict[str, int]]:
    """Frames of every kind, good and bad, with the exact counters they must produce."""
    msgs: list[can.Message] = []
    t = 1_700_000_000.0

    def add(msg: can.Message, dt: float = 0.002) -> None:
        nonlocal t
        t += dt
        msg.timestamp = t
        msgs.append(msg)

    for k in range(5):  # 5 good PROX on unit 1 bank 0, counters 0..4
        add(prox_message(1, 0, k, [100 + k, 200, 0xFFFF]))
    add(prox_message(1, 1, 0, [1, 2, 0xFFFE]))  # good, bank 1 (sensors 3,4 + padding)
    add(prox_message(2, 0, 7, [5, 6, 7]))  # good, unit 2
    add(accel_message(1, 0, [0.0, 0.0, 9.81]))  # good
    add(gyro_message(1, 0, [0.1, 0.0, 0.0]))  # good
    add(status_message(2, 0, 0, 3, 0x0100, 0))  # good
    bad_crc = prox_message(1, 0, 5, [1, 1, 1])
    bad_crc.data[3] ^= 0x04
    add(bad_crc)  # crc
    short = prox_message(1, 0, 5, [1, 1, 1])
    short.data = short.data[:6]
    short.dlc = 6
    add(short)  # dlc
    add(can.Message(arbitration_id=(0x2 << 7) | 1, is_extended_id=False, data=bytes(8)))  # crc!
    reserved_id = (0x3 << 7) | 1
    add(make_message(reserved_id, seal(reserved_id, bytes(7))))  # type (CRC is correct)
    add(prox_message(9, 0, 0, [1, 2, 3]))  # unit
    add(prox_message(1, 2, 0, [1, 2, 3]))  # bank (unit 1 has banks 0, 1)
    add(prox_message(1, 0, 4, [9, 9, 9]))  # repeat of counter 4
    add(can.Message(arbitration_id=0, is_extended_id=False, is_error_frame=True, dlc=0))
    add(can.Message(arbitration_id=0x81, is_extended_id=False, is_remote_frame=True, dlc=8))
    add(prox_message(1, 0, 8, [7, 7, 7]))  # good, gap 4 -> 8: 3 lost
    add(prox_message(1, 0, 3, [7, 7, 7]), dt=0.5)  # good after a stale gap: no loss counted
    # accepted: 5 + 5 singles + 2 = 12; dropped: crc 2 (bad CRC, all-zero reserved-type frame)
    expected = {
        "frames": 21,
        "accepted": 12,
        "lost": 3,
        "dlc": 1,
        "crc": 2,
        "type": 1,
        "unit": 1,
        "bank": 1,
        "repeat": 1,
        "error_frame": 1,
        "remote": 1,
    }
    return msgs, expected


WRITERS: list[tuple[str, Any]] = [
    ("log", can.CanutilsLogWriter),
    ("blf", can.BLFWriter),
    ("asc", can.ASCWriter),
    ("csv", can.CSVWriter),
    ("log", can.Logger),
    ("blf", can.Logger),
]


@pytest.mark.parametrize(
    ("suffix", "writer_cls"), WRITERS, ids=[f"{s}-{w.__name__}" for s, w in WRITERS]
)
def test_replay_counts_exactly(tmp_path: Path, suffix: str, writer_cls: Any) -> None:
    msgs, expected = scenario()
    path = tmp_path / f"skin.{suffix}"
    with writer_cls(path) as writer:
        for m in msgs:
            writer.on_message_received(m)
    result = replay_log(path, UNITS)
    assert result.counters.as_dict() == expected
    assert result.sensors_seen == 8
    assert result.units_seen == 2
    out = result.to_json()
    assert out == {"counters": expected, "sensors_seen": 8, "units_seen": 2}
    assert json.loads(json.dumps(out)) == out


def test_replay_of_trc_without_error_and_remote_frames(tmp_path: Path) -> None:
    msgs, expected = scenario()
    keep = [m for m in msgs if not (m.is_error_frame or m.is_remote_frame)]
    path = tmp_path / "skin.trc"
    with can.TRCWriter(path) as writer:
        for m in keep:
            writer.on_message_received(m)
    result = replay_log(str(path), UNITS)
    expected.update(frames=19, error_frame=0, remote=0)
    assert result.counters.as_dict() == expected


def test_replay_channel_filter(tmp_path: Path) -> None:
    path = tmp_path / "two.log"
    with can.CanutilsLogWriter(path, channel="can0") as writer:
        for k in range(3):
            m = prox_message(1, 0, k, [1, 2, 3], timestamp=10.0 + k * 0.01)
            m.channel = "can0" if k < 2 else "can1"
            writer.on_message_received(m)
    assert replay_log(path, UNITS).counters.frames == 3
    assert replay_log(path, UNITS, channel="can1").counters.frames == 1


def test_replay_result_to_json_shape() -> None:
    r = ReplayResult(counters=Counters(frames=2, accepted=2), sensors_seen=3, units_seen=1)
    assert list(r.to_json()) == ["counters", "sensors_seen", "units_seen"]
    assert list(r.to_json()["counters"]) == list(Counters().as_dict())


def test_replay_missing_file_names_the_path(tmp_path: Path) -> None:
    missing = tmp_path / "nope.blf"
    with pytest.raises(FileNotFoundError, match=r"nope\.blf"):
        replay_log(missing, UNITS)
    with pytest.raises(FileNotFoundError, match="not a regular file"):
        replay_log(tmp_path, UNITS)


def test_replay_unsupported_format_names_the_path(tmp_path: Path) -> None:
    path = tmp_path / "skin.xyz"
    path.write_text("hello\n")
    with pytest.raises(ValueError, match=r"skin\.xyz"):
        replay_log(path, UNITS)


def test_replay_corrupt_file_names_the_path(tmp_path: Path) -> None:
    path = tmp_path / "corrupt.blf"
    path.write_bytes(b"\x00garbage" * 20)
    with pytest.raises(ValueError, match=r"corrupt\.blf"):
        replay_log(path, UNITS)


def test_replay_counts_candump_error_frames_on_their_channel(tmp_path: Path) -> None:
    """python-can reads candump error frames without a channel; each still counts on its bus.

    Error frames as python-can's writer writes them (``20000080#`` and eight data bytes) and as
    candump writes them without data (``20000080#``), interleaved on two channels.
    """
    path = tmp_path / "two.log"
    with can.CanutilsLogWriter(path) as writer:
        for k in range(3):
            for ch in ("can0", "can1"):
                m = prox_message(1, 0, k, [1, 2, 3], timestamp=10.0 + k * 0.01)
                m.channel = ch
                writer.on_message_received(m)
        err = can.Message(timestamp=10.5, is_error_frame=True, channel="can1", dlc=8)
        writer.on_message_received(err)
    with path.open("a") as f:
        f.write("(10.600000) can0 20000080#\n")
        f.write("(10.700000) can1 20000080#\n")
        f.write("(10.800000) can1 20000080#0000000000000000\n")
    # python-can itself gives these frames no channel: the reason for the recovery
    assert [m.channel for m in can.LogReader(path) if m.is_error_frame] == [None] * 4
    per_channel = {ch: replay_log(path, UNITS, channel=ch).counters for ch in ("can0", "can1")}
    assert per_channel["can0"].error_frame == 1
    assert per_channel["can0"].frames == 4
    assert per_channel["can1"].error_frame == 3
    assert per_channel["can1"].frames == 6
    assert all(c.accepted == 3 for c in per_channel.values())
    everything = replay_log(path, UNITS).counters
    assert everything.frames == 10
    assert everything.error_frame == 4
