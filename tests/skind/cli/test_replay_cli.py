"""``skind replay`` on a log written here from the wire spec alone (struct, a bitwise CRC of our
own and python-can's log writers): the counters must come out exactly as the spec says."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import can
import pytest

from tests.support import ROOT

CONFIG = """
[skin]
rings = []
buses = [{ name = "b", channel = "can0" }]

[[skin.units]]
id = 1
bus = "b"
link = "panda_link3"
mount = { xyz = [0.06, 0.0, -0.1] }
sensors = [{}, {}, {}, {}, {}, {}]

[[skin.units]]
id = 2
bus = "b"
link = "panda_link5"
mount = { r = 0.07, theta = 0.0, z = -0.2 }
sensors = [{}, {}, {}, {}]
"""


def crc8_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850, bit by bit: poly 0x1D, init 0xFF, no reflection, xorout 0xFF."""
    reg = 0xFF
    for byte in data:
        reg ^= byte
        for _ in range(8):
            reg = ((reg << 1) ^ 0x1D) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
    return reg ^ 0xFF


def frame(ftype: int, unit: int, payload6: bytes, bank: int, counter: int) -> tuple[int, bytes]:
    """An 8-byte frame per the spec: id = type << 7 | unit; byte 6 bank/counter; byte 7 CRC over
    id low, id high, bytes 0..6."""
    aid = (ftype << 7) | unit
    body = payload6 + bytes([(bank << 4) | counter])
    crc = crc8_j1850(bytes([aid & 0xFF, aid >> 8]) + body)
    return aid, body + bytes([crc])


def prox(unit: int, bank: int, counter: int, d: tuple[int, int, int]) -> tuple[int, bytes]:
    return frame(0x1, unit, struct.pack("<HHH", *d), bank, counter)


def build_log(path: Path) -> dict[str, int]:
    """Write the log; return the counters the spec implies."""
    msgs: list[can.Message] = []

    def add(aid: int, data: bytes, **kw: bool) -> None:
        msgs.append(
            can.Message(arbitration_id=aid, data=data, is_extended_id=False, dlc=len(data), **kw)
        )

    assert crc8_j1850(b"123456789") == 0x4B
    add(*prox(1, 0, 0, (100, 200, 300)))  # accepted
    add(*prox(1, 0, 1, (101, 201, 0xFFFF)))  # accepted
    add(*prox(1, 0, 1, (101, 201, 0xFFFF)))  # repeat
    add(*prox(1, 0, 4, (102, 202, 302)))  # accepted, 2 lost
    add(*prox(1, 1, 7, (0xFFFE, 50, 60)))  # accepted (first of its stream)
    add(*prox(2, 0, 0, (10, 20, 30)))  # accepted
    add(*prox(2, 1, 0, (40, 0xFFFE, 0xFFFE)))  # accepted (slots past sensor 3: padding)
    add(*prox(2, 2, 0, (1, 2, 3)))  # bank: 3*2 >= 4 sensors
    add(*prox(9, 0, 0, (1, 2, 3)))  # unit 9 is not configured
    aid, data = prox(1, 0, 5, (1, 2, 3))
    add(aid, data[:7] + bytes([data[7] ^ 0x01]))  # crc
    aid, data = prox(1, 0, 5, (1, 2, 3))
    add(aid, data[:7])  # dlc 7
    add(*frame(0x2, 1, bytes(6), 0, 0))  # reserved type 0x2 (valid CRC)
    add(0x081, b"", is_remote_frame=True)  # remote
    msgs.append(can.Message(is_error_frame=True, arbitration_id=0, dlc=0, data=b""))
    add(*frame(0x4, 1, struct.pack("<hhh", 0, 0, 9810), 0, 0))  # ACCEL accepted
    add(*frame(0x5, 1, struct.pack("<hhh", 1, -2, 3), 0, 3))  # GYRO accepted
    add(*frame(0x5, 1, struct.pack("<hhh", 1, -2, 3), 0, 5))  # GYRO accepted, 1 lost
    add(*frame(0x6, 2, struct.pack("<BBHH", 0, 4, 0x0100, 0), 0, 0))  # STATUS accepted
    add(*frame(0x6, 2, struct.pack("<BBHH", 0, 4, 0x0100, 0), 3, 1))  # bank nibble != 0
    t0 = 1_700_000_000.0
    for i, m in enumerate(msgs):  # 5 ms apart: inside every stream's staleness window
        m.timestamp = t0 + 0.005 * i
        m.channel = "can0"
    with can.Logger(path) as writer:
        for m in msgs:
            writer.on_message_received(m)
    return {
        "frames": len(msgs),
        "accepted": 10,
        "lost": 3,
        "dlc": 1,
        "crc": 1,
        "type": 1,
        "unit": 1,
        "bank": 2,
        "repeat": 1,
        "error_frame": 1,
        "remote": 1,
    }


def run_skind(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "skind", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=120,
    )


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_replay_gives_exactly_the_spec_counters(tmp_path: Path, suffix: str) -> None:
    log = tmp_path / f"bus{suffix}"
    expected = build_log(log)
    cfg = tmp_path / "skin.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "counters.json"
    res = run_skind("replay", str(log), "--config", str(cfg), "--json", str(out), cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc == {"counters": expected, "sensors_seen": 10, "units_seen": 2}
    assert list(doc["counters"]) == list(expected)  # the spec's order
    assert json.loads(out.read_text()) == doc
    c = doc["counters"]
    assert (
        c["accepted"] + sum(v for k, v in c.items() if k not in ("frames", "accepted", "lost"))
        == c["frames"]
    )


def test_replay_with_a_bus_name_and_errors(tmp_path: Path) -> None:
    log = tmp_path / "bus.log"
    expected = build_log(log)
    cfg = tmp_path / "skin.toml"
    cfg.write_text(CONFIG)
    res = run_skind("replay", str(log), "--config", str(cfg), "--bus", "b", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["counters"] == expected
    res = run_skind("replay", str(log), "--config", str(cfg), "--bus", "nope", cwd=tmp_path)
    assert res.returncode == 2 and "nope" in res.stderr
    res = run_skind("replay", str(tmp_path / "missing.log"), "--config", str(cfg), cwd=tmp_path)
    assert res.returncode == 2 and "missing.log" in res.stderr
    # the default layout has two buses: frames are matched by channel, and none is on them
    res = run_skind("replay", str(log), cwd=tmp_path)
    assert res.returncode == 2 and "--bus" in res.stderr
