"""The ``pybullet`` backend: the contract; the command takes effect with the physics step."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pybullet as pb
import pytest

from hal.backends.pybullet_arm import PybulletArm
from hal.interface import ArmBackend, ClockKind, HalStatus, JointState
from skind.config import load_config
from skind.runtime.builder import make_arm, robot_spec
from tests.hal.backends.contract import ArmBackendContract


class TestPybulletContract(ArmBackendContract):
    name = "pybullet"
    clock = ClockKind.SIM
    simulated = True
    #: a command written while inactive is latched (the daemon never writes then)
    write_inactive = HalStatus.OK

    @pytest.fixture
    def arm(self) -> Iterator[ArmBackend]:
        a = PybulletArm(robot_spec(load_config()), pacing="lockstep")
        try:
            yield a
        finally:
            a.shutdown()


def _arm() -> PybulletArm:
    arm = make_arm(load_config())
    assert isinstance(arm, PybulletArm)
    arm.configure()
    arm.activate()
    return arm


def test_a_written_command_moves_the_arm_at_the_next_physics_step() -> None:
    arm = _arm()
    try:
        st = JointState.zeros(7)
        assert arm.read(st) is HalStatus.OK
        q0 = st.q.copy()
        cmd = np.array([0.3, -0.2, 0.25, 0.2, -0.3, 0.3, 0.4])
        assert arm.write(cmd) is HalStatus.OK
        assert arm.read(st) is HalStatus.OK
        np.testing.assert_array_equal(st.q, q0)  # latched, not yet simulated
        for _ in range(50):
            arm.advance()
        assert arm.read(st) is HalStatus.OK
        # the servos track the command: each joint has moved in the commanded direction
        assert np.all(np.sign(st.q - q0) == np.sign(cmd))
        np.testing.assert_allclose(st.dq, cmd, atol=0.05)
    finally:
        arm.shutdown()


def test_a_physics_failure_in_the_step_makes_the_next_read_and_write_fail() -> None:
    arm = _arm()
    try:
        assert arm.world is not None
        pb.disconnect(physicsClientId=arm.world.client)  # the physics server is gone
        arm.advance()  # does not raise
        st = JointState.zeros(7)
        assert arm.read(st) is HalStatus.ERROR
        assert arm.last_error is not None and arm.last_error.startswith("pybullet: ")
        assert arm.write(np.zeros(7)) is HalStatus.ERROR
    finally:
        try:
            arm.shutdown()
        except pb.error:
            pass
