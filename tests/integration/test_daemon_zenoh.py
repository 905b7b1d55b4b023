"""The daemon end to end on the embedded default: sim + real Zenoh sessions on loopback."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh

from skind.api.client import (
    DaemonError,
    open_client_session,
    send_goal,
    send_recover,
    send_stop,
    wait_for_state,
)
from skind.errors import GoalError
from skind.runtime.daemon import COMMAND_QUEUE, Daemon
from tests.integration.conftest import config_with, wait_for_port


@pytest.fixture
def running(endpoint: str) -> Iterator[tuple[Daemon, zenoh.Session]]:
    cfg = config_with(
        {"hal": {"pybullet": {"pacing": "realtime"}}, "zenoh": {"listen": [endpoint]}}
    )
    daemon = Daemon(cfg)
    daemon.start()
    th = threading.Thread(target=daemon.run, name="daemon-under-test")
    th.start()
    # run() opens Zenoh once every skin sensor has reported
    wait_for_port(int(endpoint.rsplit(":", 1)[1]), timeout=30.0)
    session = open_client_session(endpoint)
    try:
        # goals are refused until every skin sensor has reported once
        fresh = wait_for_state(
            session, "skind", "panda", lambda s: s["stale_sensors"] == 0, timeout=20
        )
        assert fresh is not None
        yield daemon, session
    finally:
        session.close()
        daemon.request_stop()
        th.join(timeout=20)
        daemon.close()
        assert not th.is_alive()


def _wait_mode(
    session: zenoh.Session,
    modes: tuple[str, ...],
    timeout: float = 20.0,
    goal_id: str | None = None,
) -> dict[str, Any]:
    st = wait_for_state(
        session,
        "skind",
        "panda",
        lambda s: s["mode"] in modes and (goal_id is None or s["goal_id"] == goal_id),
        timeout=timeout,
    )
    assert st is not None, f"mode never reached {modes}"
    return st


def test_goal_is_reached_within_1cm(running: tuple[Daemon, zenoh.Session]) -> None:
    daemon, session = running
    goal = (0.45, 0.20, 0.40)
    reply = send_goal(session, "skind", "panda", goal, goal_id="g1")
    assert reply == {"accepted": True, "id": "g1"}
    st = _wait_mode(session, ("reached",), goal_id="g1")
    assert np.linalg.norm(np.array(st["ee_position"]) - goal) < 0.01
    assert daemon.stats.count > 0


def test_goal_with_orientation_is_reached(running: tuple[Daemon, zenoh.Session]) -> None:
    _, session = running
    # pointing straight down, rotated 45 degrees about the vertical
    q = (0.9238795, -0.3826834, 0.0, 0.0)
    send_goal(session, "skind", "panda", (0.40, -0.15, 0.35), orientation=q, goal_id="g2")
    st = _wait_mode(session, ("reached",), goal_id="g2")
    assert np.linalg.norm(np.array(st["ee_position"]) - (0.40, -0.15, 0.35)) < 0.01
    dot = abs(float(np.dot(st["ee_orientation"], q)))
    assert dot > 0.999


def test_stop_mid_motion_ends_stopped_at_rest(running: tuple[Daemon, zenoh.Session]) -> None:
    daemon, session = running
    send_goal(session, "skind", "panda", (0.40, -0.30, 0.30), goal_id="g3")
    _wait_mode(session, ("moving",), goal_id="g3")
    wait_for_state(
        session, "skind", "panda", lambda s: float(np.max(np.abs(s["dq"]))) > 0.2, timeout=10
    )
    send_stop(session, "skind", "panda")
    st = _wait_mode(session, ("stopped",))
    # ruckig brakes the command to exactly zero; the simulated joints follow it
    assert daemon.c.limiter.at_rest()
    st = wait_for_state(
        session,
        "skind",
        "panda",
        lambda s: s["mode"] == "stopped" and max(map(abs, s["dq"])) < 1e-3,
        timeout=5,
    )
    assert st is not None
    assert st["goal_id"] is None


@pytest.mark.parametrize(
    ("payload", "needle"),
    [
        (b"{not json", "not JSON"),
        (b'{"orientation": [0, 0, 0, 1]}', "position"),
        (b'{"position": [0.4, NaN, 0.4]}', "finite"),
        (b'{"position": [0.4, 0.0, 0.4], "orientation": [0, 0, 0, 2]}', "unit quaternion"),
        (b'{"position": [2.0, 0.0, 0.4]}', "workspace"),
        (b'{"position": [0.4, 0.0]}', "position"),
    ],
)
def test_malformed_goal_gets_error_reply_and_changes_nothing(
    running: tuple[Daemon, zenoh.Session], payload: bytes, needle: str
) -> None:
    daemon, session = running
    send_goal(session, "skind", "panda", (0.45, 0.0, 0.45), goal_id="keep")
    _wait_mode(session, ("moving", "reached"), goal_id="keep")
    mode_before, goal_before = daemon.mode, daemon.goal_id
    replies = list(session.get("skind/panda/goal", payload=payload, timeout=5.0))
    assert len(replies) == 1
    r = replies[0]
    assert r.err is not None, "a malformed goal must get reply_err"
    body = json.loads(r.err.payload.to_bytes())
    assert body["accepted"] is False
    assert needle in body["error"]
    assert daemon.goal_id == goal_before == "keep"
    assert daemon.mode in (mode_before, "reached")


def test_goal_refused_in_fault_names_the_fault(running: tuple[Daemon, zenoh.Session]) -> None:
    daemon, session = running
    daemon._enter_fault("injected: test fault")
    with pytest.raises(GoalError, match="fault"):
        send_goal(session, "skind", "panda", (0.45, 0.0, 0.45))
    st = _wait_mode(session, ("fault",))
    assert st["fault"] == "injected: test fault"


def test_a_stop_sent_in_fault_is_answered_and_not_replayed_after_recovery(
    running: tuple[Daemon, zenoh.Session],
) -> None:
    daemon, session = running
    daemon._enter_fault("injected: test fault")
    _wait_mode(session, ("fault",))
    assert send_stop(session, "skind", "panda") == {"stopped": True, "mode": "fault"}
    assert send_recover(session, "skind", "panda") == {"mode": "idle"}
    _wait_mode(session, ("idle",))
    # a replayed stop would show within a few cycles; watch a tenth of a second of states
    end = time.monotonic() + 0.3
    modes: set[str] = set()
    while time.monotonic() < end:
        st = wait_for_state(session, "skind", "panda", lambda s: True, timeout=2)
        assert st is not None
        modes.add(st["mode"])
    assert modes == {"idle"} and daemon.stop_cause is None


def test_the_last_state_before_shutdown_is_published(endpoint: str) -> None:
    # 2 Hz: the telemetry thread polls every 0.25 s, so the final sample is still pending at
    # close (before, close() stopped the thread without publishing it)
    cfg = config_with(
        {
            "hal": {"pybullet": {"pacing": "realtime"}},
            "zenoh": {"listen": [endpoint], "state_rate_hz": 2.0},
        }
    )
    daemon = Daemon(cfg)
    daemon.start()
    th = threading.Thread(target=daemon.run, name="daemon-under-test")
    th.start()
    states: list[dict[str, Any]] = []
    session = None
    try:
        wait_for_port(int(endpoint.rsplit(":", 1)[1]), timeout=30.0)
        session = open_client_session(endpoint)
        sub = session.declare_subscriber(
            "skind/panda/state", lambda s: states.append(json.loads(s.payload.to_bytes()))
        )
        end = time.monotonic() + 20
        while not states and time.monotonic() < end:
            time.sleep(0.05)
        assert states, "no state received"
    finally:
        daemon.request_stop()
        th.join(timeout=20)
        daemon.close()
    assert not th.is_alive()
    end = time.monotonic() + 5
    while states[-1]["mode"] != "stopped" and time.monotonic() < end:
        time.sleep(0.05)
    sub.undeclare()
    session.close()
    assert states[-1]["mode"] == "stopped"
    assert states[-1]["stop_cause"] == "daemon shutting down"


def test_a_full_command_queue_refuses_a_stop_with_an_error_reply(endpoint: str) -> None:
    cfg = config_with({"zenoh": {"listen": [endpoint]}})
    daemon = Daemon(cfg)
    try:
        daemon.start()
        daemon.open_telemetry()  # no loop runs: nothing takes the queued commands
        for _ in range(COMMAND_QUEUE):
            daemon.submit_stop()
        with open_client_session(endpoint) as session:
            with pytest.raises(DaemonError) as e:
                send_stop(session, "skind", "panda")
        assert e.value.reply == {
            "stopped": False,
            "error": "command queue full: 64 commands wait for the control loop (at most 64); "
            "the command is refused",
        }
    finally:
        daemon.close()
