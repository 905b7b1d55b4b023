"""The daemon on the franka backend against a real franky-sim process (libfranka protocol)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
import zenoh

pytest.importorskip("pylibfranka")

from skind.api.client import (
    open_client_session,
    send_goal,
    send_recover,
    wait_for_state,
)
from skind.config import CONFIG_DIR, load_config
from skind.errors import GoalError
from skind.runtime.daemon import Daemon
from tests.franka_sim import FrankySim, franky_sim_available, franky_sim_server
from tests.integration.conftest import config_with, wait_for_port

pytestmark = [
    pytest.mark.franka,
    pytest.mark.skipif(not franky_sim_available(), reason="franky-sim is not installed"),
]


@pytest.fixture
def sim() -> Iterator[FrankySim]:
    with franky_sim_server() as s:
        yield s


@pytest.fixture
def daemon(sim: FrankySim, endpoint: str) -> Iterator[Daemon]:
    base = load_config(CONFIG_DIR / "franka-sim.toml")
    cfg = config_with({"hal": {"franka": {"ip": sim.ip}}, "zenoh": {"listen": [endpoint]}}, base)
    d = Daemon(cfg)
    # the loop thread configures and activates the arm itself (libfranka raises the priority of
    # the thread that starts control)
    th = threading.Thread(target=d.run, name="franka-loop")
    th.start()
    try:
        wait_for_port(int(endpoint.rsplit(":", 1)[1]), timeout=60.0)
        yield d
    finally:
        d.request_stop()
        th.join(timeout=30)
        d.close()
        assert not th.is_alive()


def _state(
    session: zenoh.Session, pred: Callable[[dict[str, Any]], bool], timeout: float = 30.0
) -> dict[str, Any]:
    st = wait_for_state(session, "skind", "panda", pred, timeout=timeout)
    assert st is not None
    return st


def test_goal_reached_within_limits(daemon: Daemon, endpoint: str) -> None:
    with open_client_session(endpoint) as session:
        st0 = _state(session, lambda s: s["mode"] == "idle" and s["stale_sensors"] == 0)
        goal = tuple(np.add(st0["ee_position"], (0.08, 0.10, -0.06)))
        send_goal(session, "skind", "panda", goal, goal_id="f1")
        st = _state(session, lambda s: s["goal_id"] == "f1" and s["mode"] == "reached")
        assert np.linalg.norm(np.array(st["ee_position"]) - goal) < 0.01
    m = daemon.monitor
    assert m.max_velocity_ratio <= 1.0
    assert m.max_acceleration_ratio <= 1.0
    assert m.max_jerk_ratio <= 1.0
    diag = daemon.arm.diagnostics()
    assert diag["control_errors"] == 0
    assert diag["control_command_success_rate"] == pytest.approx(1.0, abs=0.05)


def test_killed_sim_faults_and_recovers(daemon: Daemon, sim: FrankySim, endpoint: str) -> None:
    with open_client_session(endpoint) as session:
        st0 = _state(session, lambda s: s["mode"] == "idle" and s["stale_sensors"] == 0)
        far = tuple(np.add(st0["ee_position"], (0.0, 0.25, -0.1)))
        send_goal(session, "skind", "panda", far, goal_id="f2")
        _state(session, lambda s: s["mode"] == "moving" and max(map(abs, s["dq"])) > 0.05)
        t_kill = time.monotonic()
        sim.kill()
        st = _state(session, lambda s: s["mode"] == "fault", timeout=10.0)
        assert time.monotonic() - t_kill < 5.0
        assert st["fault"] and "libfranka" in st["fault"]
        # the Zenoh interface keeps answering: a goal is refused with the fault named
        with pytest.raises(GoalError, match="fault"):
            send_goal(session, "skind", "panda", far)
        sim.restart()
        reply = send_recover(session, "skind", "panda", timeout=60.0)
        assert reply.get("mode") == "idle"
        st = _state(
            session,
            lambda s: s["mode"] == "idle" and s["fault"] is None and s["stale_sensors"] == 0,
        )
        goal = tuple(np.add(st["ee_position"], (0.05, -0.05, 0.0)))
        send_goal(session, "skind", "panda", goal, goal_id="f3")
        st = _state(session, lambda s: s["goal_id"] == "f3" and s["mode"] == "reached")
        assert np.linalg.norm(np.array(st["ee_position"]) - goal) < 0.01
