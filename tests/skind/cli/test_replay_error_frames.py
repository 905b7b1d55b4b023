"""``skind replay`` of a two-bus candump log counts every error frame once, on its own bus."""

from __future__ import annotations

import json
from pathlib import Path

import can

from tests.skind.cli.test_replay_cli import prox, run_skind

CONFIG = """
[skin]
rings = []
buses = [{ name = "b0", channel = "can0" }, { name = "b1", channel = "can1" }]

[[skin.units]]
id = 1
bus = "b0"
link = "panda_link3"
mount = { xyz = [0.06, 0.0, -0.1] }
sensors = [{}, {}, {}]

[[skin.units]]
id = 2
bus = "b1"
link = "panda_link5"
mount = { r = 0.07, theta = 0.0, z = -0.2 }
sensors = [{}, {}, {}]
"""


def test_error_frames_of_a_two_bus_candump_log_are_counted(tmp_path: Path) -> None:
    log = tmp_path / "two.log"
    with can.CanutilsLogWriter(log) as writer:
        for k in range(4):
            for unit, ch in ((1, "can0"), (2, "can1")):
                aid, data = prox(unit, 0, k, (100, 200, 300))
                writer.on_message_received(
                    can.Message(
                        timestamp=5.0 + 0.005 * k,
                        arbitration_id=aid,
                        data=data,
                        channel=ch,
                        is_extended_id=False,
                    )
                )
        writer.on_message_received(
            can.Message(timestamp=5.1, is_error_frame=True, channel="can0", dlc=8)
        )
    with log.open("a") as f:  # as candump writes them: no data
        f.write("(5.200000) can1 20000080#\n(5.300000) can1 20000080#\n")
    cfg = tmp_path / "skin.toml"
    cfg.write_text(CONFIG)
    res = run_skind("replay", str(log), "--config", str(cfg), cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    c = json.loads(res.stdout)["counters"]
    assert c["frames"] == 11
    assert c["error_frame"] == 3
    assert c["accepted"] == 8
