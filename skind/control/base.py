"""What every controller shares: the call contract, its status, and the joint-velocity box."""

from __future__ import annotations

import enum
from typing import Protocol

import numpy as np

from hal.jit import fields
from hal.types import FloatArray
from skind.config import JointBoxConfig, JointLimits
from skind.control.kernels import Box, box_saturate, box_update
from skind.control.task import TaskRef
from skind.model.kinematics import Kinematics
from skind.types import ObstacleCloud


class ControlStatus(enum.IntEnum):
    """Outcome of one :meth:`Controller.compute`."""

    #: ``out`` holds a valid command inside every bound.
    OK = 0
    #: the solve failed or was infeasible: ``out`` is zeros, the daemon brakes (ruckig stop).
    FALLBACK_STOP = 1


class Controller(Protocol):
    """A joint-velocity controller run once per cycle.

    Attributes:
        name: the controller's kind (``none``, ``qp``, ``flacco``).
        fallbacks: how many cycles ended in :attr:`ControlStatus.FALLBACK_STOP` so far.
        min_distance: smallest control-point-to-obstacle distance of the last cycle (m, capsule
            surface to obstacle point); None when there was no obstacle point (or no body model).
        active_constraints: avoidance constraints active in the last cycle.

    """

    name: str
    fallbacks: int
    min_distance: float | None
    active_constraints: int

    def compute(
        self,
        kin: Kinematics,
        q: FloatArray,
        dq: FloatArray,
        task: TaskRef,
        cloud: ObstacleCloud,
        out: FloatArray,
    ) -> ControlStatus:
        """Write the joint-velocity command (7,) rad/s into ``out``.

        Args:
            kin: kinematics, already updated at ``q`` this cycle.
            q: measured joint positions (rad).
            dq: measured joint velocities (rad/s).
            task: desired end-effector twist.
            cloud: obstacle points (m) and velocities (m/s), base frame.
            out: (7,) command buffer, written in place.

        """
        ...


class JointVelocityBox:
    """Per-joint velocity bounds that respect velocity and position limits (algorithms.md §2).

    ``lo = max{(q_min - q)/T, -V, -sqrt(2A(q - q_min))}``,
    ``hi = min{(q_max - q)/T, V, sqrt(2A(q_max - q))}``, with the square-root arguments clamped
    at 0. Outside a limit the bound on the far side is widened to 0 (``lo <= 0 <= hi`` always),
    so stopping is always allowed and no motion goes further out.

    Args:
        limits: joint limits; ``V`` = ``dq_max``, ``A`` = ``accel_fraction * ddq_max``.
        period: control period T (s).
        config: the acceleration fraction.

    Attributes:
        lo: (n,) lower bounds (rad/s) at the last :meth:`update`.
        hi: (n,) upper bounds (rad/s) at the last :meth:`update`.
        bounds: (2, n) the rows ``[lo; hi]`` (``lo`` and ``hi`` are views of it).
        table: (5, n) the rows ``[q_max; q_min; 2 A; V; 1/V]`` the kernels read.
        inv_period: ``1/T`` (1/s).
        struct: ``(table, inv_period, bounds)`` as the kernels take it
            (:class:`~skind.control.kernels.Box`).

    """

    def __init__(
        self, limits: JointLimits, period: float, config: JointBoxConfig | None = None
    ) -> None:
        if not period > 0.0:
            raise ValueError(f"control period must be positive, got {period} s")
        cfg = config or JointBoxConfig()
        self.period = period
        self.q_min = np.array(limits.q_min, dtype=float)
        self.q_max = np.array(limits.q_max, dtype=float)
        self.v_max = np.array(limits.dq_max, dtype=float)
        self.accel = cfg.accel_fraction * np.array(limits.ddq_max, dtype=float)
        n = len(self.q_min)
        self.table = np.stack(
            [self.q_max, self.q_min, 2.0 * self.accel, self.v_max, 1.0 / self.v_max]
        )
        self.inv_period = 1.0 / self.period
        self.bounds = np.zeros((2, n))
        self.lo = self.bounds[0]
        self.hi = self.bounds[1]
        self.struct = fields(Box(self.table, self.inv_period, self.bounds))

    def update(self, q: FloatArray) -> None:
        """Recompute :attr:`lo` and :attr:`hi` at joint positions ``q`` (rad)."""
        box_update(q, self.struct)

    def saturate(self, v: FloatArray) -> None:
        """Bring ``v`` (rad/s) inside the box in place.

        First the whole vector is scaled down uniformly until no joint exceeds its velocity
        limit (that keeps the Cartesian direction), then each joint is clipped to
        ``[lo, hi]``: near a position limit only the joints concerned slow down, so one joint
        at its limit does not freeze the whole arm.
        """
        box_saturate(v, self.struct)
