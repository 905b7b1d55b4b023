"""EmulatedSkinArm: the wrapped backend's lifecycle and cycle, the skin stepped in advance()."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pybullet as pb
import pytest

from hal.interface import ArmBackend, ClockKind, HalStatus, JointState, Lifecycle
from hal.sim.skin_arm import EmulatedSkinArm
from hal.sim.world import SimWorld
from hal.types import FloatArray
from skind.config import (
    PANDA_Q_READY,
    SkindConfig,
)
from skind.model.kinematics import resolve_urdf
from skind.runtime.builder import robot_spec
from tests.support import URDF

#: the configured Panda, on the packaged model, at a 2 ms period
SPEC = dataclasses.replace(robot_spec(SkindConfig()), urdf=resolve_urdf(URDF), period=0.002)


class FakeArm(ArmBackend):
    """Logs every call into a shared list; each ``advance`` moves its clock one period."""

    name = "fake"
    clock = ClockKind.SIM

    def __init__(self, log: list[Any]) -> None:
        super().__init__(SPEC)
        self.log = log
        self.t = 0.0
        self.q = np.array(PANDA_Q_READY)
        self.reconnects = 0

    def _on_configure(self) -> None:
        self.log.append("configure")

    def _on_activate(self) -> None:
        self.log.append("activate")

    def _on_deactivate(self) -> None:
        self.log.append("deactivate")

    def _on_shutdown(self) -> None:
        self.log.append("shutdown")

    def read(self, state: JointState) -> HalStatus:
        self.log.append("read")
        state.t = self.t
        state.q[:] = self.q
        state.dq[:] = 0.1
        return HalStatus.OK

    def write(self, dq: FloatArray) -> HalStatus:
        self.log.append("write")
        self.last_error = "not really"
        return HalStatus.ERROR

    def advance(self) -> None:
        self.log.append("advance")
        self.t += self.robot.period
        self.q = self.q + 0.01

    def recover(self) -> str | None:
        self.log.append("recover")
        return "cannot"

    def diagnostics(self) -> dict[str, float | int | str | None]:
        return {"fake": 1}

    def poll_reconnect(self, now: float | None = None) -> bool:
        self.reconnects += 1
        return False


class FakeEmulator:
    """Logs the times it is ticked at and its closing."""

    def __init__(self, log: list[Any]) -> None:
        self.log = log

    def tick(self, t: float) -> None:
        self.log.append(("tick", t))

    def close(self) -> None:
        self.log.append("close emulator")


def lifecycle(arm: ArmBackend) -> Lifecycle:
    """The wrapper's lifecycle state, read afresh (each call may change it)."""
    return arm.lifecycle


def _arm(log: list[Any], kinematic: bool = False) -> tuple[EmulatedSkinArm, list[Any]]:
    worlds: list[Any] = []

    def attach(world: Any) -> Any:
        log.append("attach")
        worlds.append(world)
        return FakeEmulator(log)

    return EmulatedSkinArm(FakeArm(log), attach, kinematic=kinematic), worlds


def test_lifecycle_and_cycle_are_the_wrapped_backends() -> None:
    log: list[Any] = []
    arm, worlds = _arm(log)
    inner = arm.inner
    assert isinstance(inner, FakeArm)
    assert (arm.name, arm.clock, arm.robot) == ("fake", ClockKind.SIM, SPEC)
    assert arm.emulator is None and lifecycle(arm) is Lifecycle.UNCONFIGURED
    arm.configure()
    # the emulator is built once the backend is configured, in the backend's world
    assert log == ["configure", "attach"] and worlds == [None]
    assert lifecycle(arm) is Lifecycle.INACTIVE is lifecycle(inner)
    arm.activate()
    assert lifecycle(arm) is Lifecycle.ACTIVE is lifecycle(inner)
    st = JointState.zeros(7)
    assert arm.read(st) is HalStatus.OK and st.q[0] == PANDA_Q_READY[0]
    assert arm.write(np.zeros(7)) is HalStatus.ERROR
    assert arm.last_error == "not really"
    assert arm.recover() == "cannot"
    assert arm.diagnostics() == {"fake": 1}
    arm.poll_reconnect()
    assert inner.reconnects == 1
    arm.deactivate()
    assert lifecycle(arm) is Lifecycle.INACTIVE is lifecycle(inner)
    with pytest.raises(Exception, match="configure"):
        arm.configure()  # the wrapped backend's state machine refuses it
    log.clear()
    arm.shutdown()
    arm.shutdown()
    assert log == ["shutdown", "close emulator"]
    assert lifecycle(arm) is Lifecycle.FINALIZED


def test_advance_steps_the_backend_then_ticks_the_skin_one_period_after_the_read() -> None:
    log: list[Any] = []
    arm, _ = _arm(log)
    st = JointState.zeros(7)
    arm.advance()  # nothing read yet: the backend moves, the skin has no time to tick at
    arm.configure()
    arm.activate()
    log.clear()
    for _ in range(3):
        arm.read(st)
        arm.write(np.zeros(7))
        arm.advance()
    p = SPEC.period
    assert log == [
        *("read", "write", "advance", ("tick", p + p)),
        *("read", "write", "advance", ("tick", 2 * p + p)),
        *("read", "write", "advance", ("tick", 3 * p + p)),
    ]
    arm.shutdown()


def test_kinematic_world_follows_the_measured_joints() -> None:
    log: list[Any] = []
    arm, worlds = _arm(log, kinematic=True)
    arm.configure()
    try:
        world = arm.kinematic_world
        assert isinstance(world, SimWorld) and worlds == [world]
        assert arm.world is None  # the backend's own world (it has none)
        st = JointState.zeros(7)
        arm.read(st)
        q_read = st.q.copy()
        arm.advance()  # the backend moved on; the world takes the joints that were read
        q, dq, tau = np.zeros(7), np.zeros(7), np.zeros(7)
        world.joint_states(q, dq, tau)
        np.testing.assert_allclose(q, q_read, atol=1e-12)
        np.testing.assert_allclose(dq, 0.1, atol=1e-12)
    finally:
        arm.shutdown()
    assert log[-2:] == ["shutdown", "close emulator"]
    assert not pb.isConnected(physicsClientId=world.client)


def test_an_attach_error_leaves_the_world_to_shutdown() -> None:
    log: list[Any] = []

    def attach(world: Any) -> Any:
        raise ValueError("no link panda_hand")

    arm = EmulatedSkinArm(FakeArm(log), attach, kinematic=True)
    with pytest.raises(ValueError, match="panda_hand"):
        arm.configure()
    world = arm.kinematic_world
    assert world is not None and arm.emulator is None
    arm.shutdown()
    assert not pb.isConnected(physicsClientId=world.client)
