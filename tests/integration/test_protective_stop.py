"""Unknown skin data stops the arm in a controlled way; fresh data and a new goal resume it."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from hal.sim.emulator import SkinEmulator
from skind.api.goals import Goal
from skind.errors import GoalError
from skind.runtime.daemon import Daemon
from skind.runtime.ports import Mode
from skind.runtime.simulation import skin_emulator
from tests.integration.conftest import config_with, skin_perception


@pytest.fixture
def daemon() -> Iterator[Daemon]:
    cfg = config_with({"hal": {"pybullet": {"pacing": "lockstep"}}})
    d = Daemon(cfg, zenoh=False)
    d.start()
    try:
        for _ in range(100):  # every sensor reports once
            d.cycle()
        assert skin_perception(d).n_unknown == 0
        yield d
    finally:
        d.close()


def emulator(d: Daemon) -> SkinEmulator:
    """The daemon's emulated skin (stepped in the arm's ``advance``)."""
    emu = skin_emulator(d.arm)
    assert emu is not None
    return emu


def goal(gid: str, p: tuple[float, float, float]) -> Goal:
    return Goal(id=gid, position=p, orientation=None, max_speed=0.25)


def run(d: Daemon, seconds: float) -> None:
    for _ in range(round(seconds / d.period)):
        d.cycle()


def test_silent_unit_stops_the_arm_within_limits_and_a_new_goal_resumes(daemon: Daemon) -> None:
    d = daemon
    d.submit_goal(goal("g", (0.40, -0.30, 0.30)))
    run(d, 0.6)
    assert d.mode == Mode.MOVING
    assert np.max(np.abs(d.c.limiter.velocity)) > 0.1
    emu = emulator(d)
    unit = emu.units[3]
    emu.silent_units.add(emu.unit_index(unit.bus, unit.unit_id))
    # within stale_after (+ one PROX period) the unit's sensors go unknown and the arm brakes
    stale_after = d.cfg.skin.stale_after
    run(d, stale_after + 0.03)
    assert d.mode in (Mode.STOPPING, Mode.STOPPED)
    assert skin_perception(d).n_unknown == unit.n_sensors
    assert d.stop_cause is not None and "unknown" in d.stop_cause
    run(d, 1.0)
    assert d.mode == Mode.STOPPED
    assert d.c.limiter.at_rest()
    assert d.monitor.max_acceleration_ratio <= 1.0 and d.monitor.max_jerk_ratio <= 1.0
    # while data is missing a new goal is refused with the cause
    with pytest.raises(GoalError, match="protective stop"):
        d.submit_goal(goal("g2", (0.45, 0.0, 0.45)))
    # the unit comes back: once its data is fresh a new goal is taken and reached
    emu.silent_units.clear()
    run(d, 0.1)
    assert skin_perception(d).n_unknown == 0
    d.submit_goal(goal("g3", (0.45, 0.0, 0.45)))
    run(d, 4.0)
    assert d.mode == Mode.REACHED
    p, _ = d.c.kin.tool_pose()
    assert np.linalg.norm(p - (0.45, 0.0, 0.45)) < 0.01


def test_quiet_bus_stops_the_arm(daemon: Daemon) -> None:
    d = daemon
    d.submit_goal(goal("g", (0.45, 0.25, 0.40)))
    run(d, 0.5)
    emulator(d).quiet_buses.add(1)
    run(d, 1.5)
    assert d.mode == Mode.STOPPED
    bus1 = [u for u in emulator(d).units if u.bus == 1]
    assert skin_perception(d).n_unknown == sum(u.n_sensors for u in bus1)


def test_faulted_sensor_counts_as_unknown(daemon: Daemon) -> None:
    d = daemon
    d.submit_goal(goal("g", (0.45, 0.25, 0.40)))
    run(d, 0.3)
    emulator(d).stuck_sensors.add(5)
    run(d, 0.2)
    assert d.mode in (Mode.STOPPING, Mode.STOPPED)
    assert skin_perception(d).n_unknown >= 1
