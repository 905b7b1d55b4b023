"""The whole daemon loop on a recorded session (replay backend, lockstep): what it produced."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hal.interface import HalStatus
from skind.runtime.daemon import Daemon
from skind.runtime.ports import Mode
from tests.integration.conftest import config_with, skin_perception
from tests.support import DATA


def replay_daemon(session: Path) -> tuple[Daemon, dict[str, Any]]:
    meta = json.loads((session / "session.json").read_text())
    cfg = config_with(
        {"hal": {"backend": "replay", "replay": {"path": str(session)}}, "skin": meta["skin"]}
    )
    d = Daemon(cfg, zenoh=False)
    d.start()
    return d, meta


@pytest.mark.parametrize("name", ["skin_sphere_silent"])
def test_daemon_replays_points_unknowns_and_counters(name: str) -> None:
    session = DATA / name
    d, meta = replay_daemon(session)
    expected = np.load(session / "expected.npz")
    sphere = meta["scenario"]["sphere"]
    centre, radius = np.array(sphere["center"]), sphere["radius"]
    silent = meta["scenario"]["silent_unit"]
    stale_after = d.cfg.skin.stale_after
    n_unknown: list[int] = []
    n_points: list[int] = []
    surface_err: list[float] = []
    try:
        for _ in range(meta["joints"]["samples"] + 5):
            d.cycle()
            if d.mode == Mode.FAULT:
                break
            n_unknown.append(skin_perception(d).n_unknown)
            n_points.append(d.c.cloud.n)
            pts = d.c.cloud.valid_points
            if len(pts):
                surface_err.extend(np.abs(np.linalg.norm(pts - centre, axis=1) - radius))
        # the recording ends: the replay backend reports it, the daemon faults with that text
        assert d.mode == Mode.FAULT and d.fault is not None and "end of recording" in d.fault
        assert d.arm.read(d.state) is HalStatus.DISCONNECTED
        n = len(n_unknown)
        assert n == meta["joints"]["samples"]
        # same unknown counts as the live run, cycle by cycle
        np.testing.assert_array_equal(n_unknown, expected["n_unknown"][:n])
        t = np.arange(n) * d.period
        n_silent = silent["sensors"][1]  # [first global index, count]
        after = t > silent["t"] + stale_after + 0.025
        assert set(np.array(n_unknown)[after]) == {n_silent}
        warm = (t > 0.05) & (t < silent["t"])
        assert set(np.array(n_unknown)[warm]) == {0}
        # points: on the sphere's surface within noise and the 1 mm resolution
        assert max(n_points) > 0
        assert np.percentile(surface_err, 95) < 0.01
        # the driver counters are those of the live run
        assert skin_perception(d).source.counters().as_dict() == meta["expected"]["counters"]
    finally:
        d.close()
