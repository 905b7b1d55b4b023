"""What every controller shares: the call contract, its status, and the joint-velocity box."""

from __future__ import annotations

import enum
from typing import Protocol

import numpy as np

from skind.config import JointLimits
from skind.control.params import JointBoxConfig
from skind.control.task import TaskRef
from skind.kinematics import Kinematics
from skind.types import FloatArray, ObstacleCloud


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
        # row 0: distance to the upper limit, row 1: distance to the lower limit
        self._limits = np.stack([self.q_max, self.q_min])
        self._sign = np.array([[1.0], [-1.0]])
        self._two_a = np.stack([2.0 * self.accel, 2.0 * self.accel])
        self._dist = np.zeros((2, n))
        # the three candidate bounds: one-period reach, stopping distance, velocity limit
        self._cand = np.zeros((3, 2, n))
        self._cand[2] = self.v_max
        self._bound = np.zeros((2, n))
        self.hi = self._bound[0]
        self.lo = np.zeros(n)
        self._inv_vmax = 1.0 / self.v_max
        self._ratio = np.zeros(n)

    def update(self, q: FloatArray) -> None:
        """Recompute :attr:`lo` and :attr:`hi` at joint positions ``q`` (rad)."""
        dist, cand = self._dist, self._cand
        np.subtract(self._limits, q, out=dist)
        dist *= self._sign  # [q_max - q; q - q_min]
        np.maximum(dist, 0.0, out=dist)  # outside a limit: 0, so the bound is 0
        np.multiply(dist, 1.0 / self.period, out=cand[0])
        np.multiply(dist, self._two_a, out=cand[1])
        np.sqrt(cand[1], out=cand[1])
        np.minimum.reduce(cand, axis=0, out=self._bound)
        np.negative(self._bound[1], out=self.lo)

    def saturate(self, v: FloatArray) -> None:
        """Bring ``v`` (rad/s) inside the box in place.

        First the whole vector is scaled down uniformly until no joint exceeds its velocity
        limit (that keeps the Cartesian direction), then each joint is clipped to
        ``[lo, hi]``: near a position limit only the joints concerned slow down, so one joint
        at its limit does not freeze the whole arm.
        """
        ratio = self._ratio
        np.abs(v, out=ratio)
        ratio *= self._inv_vmax
        peak = float(ratio.max())
        if peak > 1.0:
            v *= 1.0 / peak
        np.minimum(v, self.hi, out=v)
        np.maximum(v, self.lo, out=v)
