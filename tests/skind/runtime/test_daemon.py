"""The daemon: faults through the declared backend capabilities, command hygiene, systemd."""

from __future__ import annotations

import re
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from hal.interface import ArmBackend, ClockKind, HalStatus, JointState, RobotSpec
from hal.types import FloatArray
from skind.api.goals import Goal
from skind.config import parse_config
from skind.errors import GoalError, SkindError
from skind.runtime.builder import build_components
from skind.runtime.daemon import COMMAND_QUEUE, Daemon
from skind.runtime.ports import Mode


class FlakyArm(ArmBackend):
    """Holds still; its link drops on demand; counts the daemon's reconnection polls."""

    name = "flaky"
    clock = ClockKind.SIM

    def __init__(self, robot: RobotSpec) -> None:
        super().__init__(robot)
        self.link_down = False
        self.polls = 0
        self.t = 0.0

    def _on_configure(self) -> None:
        pass

    def _on_shutdown(self) -> None:
        pass

    def read(self, state: JointState) -> HalStatus:
        if self.link_down:
            self.last_error = "flaky: link lost"
            return HalStatus.DISCONNECTED
        state.q[:] = self.robot.q_home
        state.dq[:] = 0.0
        state.t = self.t
        state.robot_mode = "flaky"
        return HalStatus.OK

    def write(self, dq: FloatArray) -> HalStatus:
        return HalStatus.DISCONNECTED if self.link_down else HalStatus.OK

    def advance(self) -> None:
        self.t += self.robot.period

    def poll_reconnect(self, now: float | None = None) -> bool:
        self.polls += 1
        return not self.link_down


def mode(d: Daemon) -> Mode:
    """The daemon's mode, read afresh (each cycle may change it)."""
    return d.mode


def make_daemon(arm_type: type[FlakyArm] = FlakyArm) -> Daemon:
    """A daemon on ``arm_type`` with no skin (no sensor can hold a goal back)."""
    cfg = parse_config({"hal": {"skin_emulator": "off"}})
    comps = build_components(cfg)
    comps.arm.shutdown()  # the configured backend, never configured: replaced
    comps.arm = arm_type(comps.arm.robot)
    if comps.perception is not None:
        comps.perception.close()
        comps.perception = None
    return Daemon(cfg, comps, zenoh=False)


@pytest.fixture
def daemon() -> Iterator[Daemon]:
    d = make_daemon()
    try:
        yield d
    finally:
        d.close()


def test_the_fault_cycle_polls_the_backends_reconnection_until_recovered(daemon: Daemon) -> None:
    d = daemon
    arm = d.arm
    assert isinstance(arm, FlakyArm)
    d.start()
    for _ in range(3):
        d.cycle()
    assert mode(d) is Mode.IDLE and arm.polls == 0
    arm.link_down = True
    d.cycle()
    assert mode(d) is Mode.FAULT and d.fault == "flaky: link lost"
    for _ in range(4):
        d.cycle()
    assert arm.polls == 4  # once per fault cycle
    arm.link_down = False
    result: list[str] = []
    worker = threading.Thread(target=lambda: result.append(d.recover()))
    worker.start()
    cycles = 0
    while worker.is_alive() and cycles < 1_000_000:
        d.cycle()  # the loop thread re-activates the arm when the request arrives
        cycles += 1
    worker.join()
    assert result == ["idle"] and mode(d) is Mode.IDLE and d.fault is None
    polls = arm.polls
    d.cycle()
    assert arm.polls == polls  # no polling outside fault


class HostArm(FlakyArm):
    """FlakyArm paced by the host clock, as a real robot's loop is (and the fault cycle is)."""

    clock = ClockKind.HOST


def goal(gid: str) -> Goal:
    return Goal(gid, (0.45, 0.0, 0.45), None, 0.1)


def recover(d: Daemon) -> str:
    """Recover from a worker thread while this thread runs the loop's cycles."""
    result: list[str] = []
    worker = threading.Thread(target=lambda: result.append(d.recover()))
    worker.start()
    cycles = 0
    while worker.is_alive() and cycles < 1_000_000:
        d.cycle()
        cycles += 1
    worker.join()
    assert len(result) == 1
    return result[0]


def test_commands_queued_before_a_fault_are_dropped_not_replayed(daemon: Daemon) -> None:
    d = daemon
    arm = d.arm
    assert isinstance(arm, FlakyArm)
    d.start()
    d.cycle()
    d.submit_goal(goal("before"))
    d.submit_stop()
    arm.link_down = True
    d.cycle()  # the read fails before the commands are taken
    assert mode(d) is Mode.FAULT
    assert d.diagnostics()["commands"] == {
        "queued": 0,
        "dropped_in_fault": 2,
        "refused_queue_full": 0,
    }
    arm.link_down = False
    assert recover(d) == "idle"
    for _ in range(20):
        d.cycle()
    assert mode(d) is Mode.IDLE and d.goal_id is None and d.stop_cause is None


def test_a_stop_sent_in_fault_does_not_stop_the_recovered_daemon(daemon: Daemon) -> None:
    d = daemon
    arm = d.arm
    assert isinstance(arm, FlakyArm)
    d.start()
    d.cycle()
    arm.link_down = True
    d.cycle()
    d.submit_stop()  # nothing moves in fault: accepted, nothing queued
    with pytest.raises(GoalError, match="daemon is in fault: flaky: link lost"):
        d.submit_goal(goal("during"))
    assert d.diagnostics()["commands"]["queued"] == 0
    arm.link_down = False
    assert recover(d) == "idle"
    for _ in range(20):
        d.cycle()
    assert mode(d) is Mode.IDLE and d.stop_cause is None


def test_a_full_command_queue_refuses_with_a_clear_error(daemon: Daemon) -> None:
    d = daemon
    d.start()
    d.cycle()
    for _ in range(COMMAND_QUEUE):
        d.submit_stop()
    full = "command queue full: 64 commands wait for the control loop (at most 64)"
    with pytest.raises(SkindError, match=re.escape(full)):
        d.submit_stop()
    with pytest.raises(GoalError, match=re.escape(full)):
        d.submit_goal(goal("late"))
    assert d.diagnostics()["commands"]["refused_queue_full"] == 2
    d.cycle()  # the loop takes them all
    d.submit_goal(goal("next"))
    d.cycle()
    assert mode(d) is Mode.MOVING and d.goal_id == "next"


def test_status_text_names_the_mode_and_its_cause(daemon: Daemon) -> None:
    d = daemon
    arm = d.arm
    assert isinstance(arm, FlakyArm)
    d.start()
    d.cycle()
    assert d.status_text() == "mode=idle"
    d.submit_stop()
    d.cycle()
    assert d.status_text() in ("mode=stopping (stop requested)", "mode=stopped (stop requested)")
    arm.link_down = True
    d.cycle()
    assert d.status_text() == "mode=fault (flaky: link lost)"


def test_watchdog_keeps_its_period_through_a_fault_and_status_names_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """systemd's view: a fake NOTIFY_SOCKET, WATCHDOG_USEC, a HAL fault and its recovery."""
    path = tmp_path / "notify.sock"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(str(path))
    server.settimeout(0.05)
    watchdog_usec = 400_000  # systemd kills a unit silent for this long; pings every half
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    monkeypatch.setenv("WATCHDOG_USEC", str(watchdog_usec))
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    messages: list[tuple[float, str]] = []
    done = threading.Event()

    def collect() -> None:
        while not done.is_set():
            try:
                data = server.recv(4096)
            except TimeoutError:
                continue
            messages.append((time.monotonic(), data.decode()))

    def seen(text: str, after: float = 0.0, timeout: float = 30.0) -> float:
        """Wait until ``text`` was received after time ``after``; return when."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for t, m in list(messages):
                if m == text and t >= after:
                    return t
            time.sleep(0.01)
        raise AssertionError(f"never received {text!r}: {[m for _, m in messages][-10:]}")

    d = make_daemon(HostArm)
    arm = d.arm
    assert isinstance(arm, HostArm)
    collector = threading.Thread(target=collect, name="fake-systemd")
    collector.start()
    loop = threading.Thread(target=d.run, name="daemon-under-test")
    try:
        d.start()
        loop.start()
        t_ready = seen("READY=1\nSTATUS=mode=idle")
        time.sleep(0.5)
        arm.link_down = True
        t_fault = seen("STATUS=mode=fault (flaky: link lost)")
        time.sleep(1.5)  # systemd would have killed the old daemon 0.4 s into the fault
        arm.link_down = False
        assert d.recover() == "idle"
        t_idle = seen("STATUS=mode=idle", after=t_fault)
        time.sleep(0.3)
    finally:
        d.request_stop()
        loop.join(timeout=20)
        d.close()
        done.set()
        collector.join()
        server.close()
    assert not loop.is_alive()
    pings = [t for t, m in messages if m == "WATCHDOG=1"]
    in_fault = [t for t in pings if t_fault <= t <= t_idle]
    interval = watchdog_usec / 2e6
    assert len(in_fault) >= int((t_idle - t_fault) / interval) - 2, (
        len(in_fault),
        t_idle - t_fault,
    )
    gaps = np.diff([t_ready, *pings])
    assert gaps.max() < watchdog_usec / 1e6, gaps.max()
    statuses = [m for _, m in messages if m.startswith("STATUS=")]
    assert statuses[-1] == "STATUS=mode=stopped (daemon shutting down)"
    assert messages[-1][1] == "STOPPING=1"
