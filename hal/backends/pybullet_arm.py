"""The ``pybullet`` backend: a velocity-controlled arm in a pybullet world, one step per cycle.

With ``pacing="lockstep"`` the loop runs as fast as possible in simulated time (ClockKind.SIM);
with ``"realtime"`` the loop paces itself by the host clock (ClockKind.HOST). Either way each
cycle advances the physics by exactly one control period.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Self

import numpy as np
import pybullet as pb

from hal.backends.options import PybulletOptions
from hal.errors import HardwareInitError
from hal.interface import ArmBackend, ClockKind, HalStatus, JointState, RobotSpec
from hal.options import BackendOptions, expect_options
from hal.sim.world import SimWorld
from hal.types import FloatArray


class PybulletArm(ArmBackend):
    """A simulated arm.

    Args:
        robot: the arm (URDF path must be absolute).
        pacing: ``realtime`` or ``lockstep``.
        gui: open pybullet's GUI.
        max_force: motor torque limits (N·m) of the velocity servos.
    """

    name = "pybullet"
    options = PybulletOptions

    def __init__(
        self,
        robot: RobotSpec,
        pacing: str = "lockstep",
        gui: bool = False,
        max_force: Sequence[float] = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0),
    ) -> None:
        super().__init__(robot)
        if pacing not in ("realtime", "lockstep"):
            raise HardwareInitError(
                f"pybullet: pacing must be 'realtime' or 'lockstep', got {pacing!r}"
            )
        self.clock = ClockKind.SIM if pacing == "lockstep" else ClockKind.HOST
        self.pacing = pacing
        self.gui = gui
        self.max_force = [float(f) for f in max_force]
        self._world: SimWorld | None = None
        self._cmd = np.zeros(self.n_dof)
        self._steps = 0
        self._step_error: str | None = None

    @classmethod
    def from_options(
        cls,
        robot: RobotSpec,
        options: BackendOptions,
        *,
        skin_channels: Mapping[str, str] | None = None,
    ) -> Self:
        """Build from ``[hal.pybullet]``."""
        o = expect_options(options, PybulletOptions, cls.name)
        return cls(robot, pacing=o.pacing, gui=o.gui, max_force=o.max_force)

    @property
    def world(self) -> SimWorld | None:
        """The pybullet world (None until configured)."""
        return self._world

    def _on_configure(self) -> None:
        self._world = SimWorld(
            self.robot.urdf,
            self.robot.joints,
            self.robot.q_home,
            time_step=self.robot.period,
            gui=self.gui,
        )

    def _on_deactivate(self) -> None:
        if self._world is not None:
            self._cmd[:] = 0.0
            self._world.command_velocity(self._cmd, self.max_force)

    def _on_shutdown(self) -> None:
        if self._world is not None:
            self._world.close()

    def read(self, state: JointState) -> HalStatus:
        """Joint state from the simulator at the current simulated time."""
        world = self._world
        if world is None:
            self.last_error = "pybullet: read() before configure()"
            return HalStatus.ERROR
        if self._step_error is not None:
            self.last_error = self._step_error
            return HalStatus.ERROR
        try:
            world.joint_states(state.q, state.dq, state.tau)
        except pb.error as exc:
            self.last_error = f"pybullet: {exc}"
            return HalStatus.ERROR
        state.t = world.t
        state.robot_mode = "sim"
        return HalStatus.OK

    def write(self, dq: FloatArray) -> HalStatus:
        """Latch the velocity servos' targets (rad/s); advance() applies them and steps.

        As a robot takes its command with its next control tick, the simulated arm takes it
        with its next physics step: the servo update is part of simulating, not of the cycle.
        """
        if self._world is None:
            self.last_error = "pybullet: write() before configure()"
            return HalStatus.ERROR
        if self._step_error is not None:
            self.last_error = self._step_error
            return HalStatus.ERROR
        self._cmd[:] = dq
        return HalStatus.OK

    def advance(self) -> None:
        """Apply the latched servo targets and step the physics by one period.

        A simulator failure (the physics server gone) is kept and makes the next read() and
        write() return ERROR with it, so the daemon faults instead of raising here.
        """
        world = self._world
        if world is None or self._step_error is not None:
            return
        try:
            world.command_velocity(self._cmd, self.max_force)
            world.step()
        except pb.error as exc:
            self._step_error = f"pybullet: {exc}"
            return
        self._steps += 1

    def diagnostics(self) -> dict[str, float | int | str | None]:
        """Simulated time and step count."""
        return {
            "sim_time": None if self._world is None else self._world.t,
            "steps": self._steps,
            "pacing": self.pacing,
        }
