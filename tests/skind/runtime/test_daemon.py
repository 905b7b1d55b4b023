"""The daemon's fault handling through the declared backend capabilities (no getattr)."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest

from hal.interface import ArmBackend, ClockKind, HalStatus, JointState, RobotSpec
from hal.types import FloatArray
from skind.config import parse_config
from skind.runtime.builder import build_components
from skind.runtime.daemon import Daemon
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


@pytest.fixture
def daemon() -> Iterator[Daemon]:
    cfg = parse_config({"hal": {"skin_emulator": "off"}})
    comps = build_components(cfg)
    comps.arm.shutdown()  # the configured backend, never configured: replaced
    comps.arm = FlakyArm(comps.arm.robot)
    d = Daemon(cfg, comps, zenoh=False)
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
