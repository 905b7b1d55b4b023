"""Goal tracking: the Cartesian task twist towards a goal, and when the goal counts as reached.

The tool's position error e = p_goal - p (m, base frame) gives a linear velocity k_p e capped at
the goal's speed; with an orientation goal, the rotation error log(R_goal R^T) (rad, base-frame
axes) gives an angular velocity k_o e_R capped at the angular speed limit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from hal.jit import kernel
from hal.types import FloatArray
from skind.config import GoalConfig, IkConfig


def quat_to_matrix(q: Sequence[float]) -> FloatArray:
    """Rotation matrix of a unit quaternion [x, y, z, w]."""
    x, y, z, w = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: FloatArray) -> tuple[float, float, float, float]:
    """Unit quaternion [x, y, z, w] (w >= 0) of a rotation matrix."""
    q = pin.Quaternion(R)
    q.normalize()
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    return x, y, z, w


class GoalTracker:
    """Computes the task twist for the current goal and tracks arrival.

    Args:
        ik: gains and speed limits.
        goal: tolerances.
    """

    def __init__(self, ik: IkConfig, goal: GoalConfig) -> None:
        self.ik = ik
        self.cfg = goal
        self.position = np.zeros(3)
        self.rotation = np.eye(3)
        self.has_orientation = False
        self.speed = float(ik.default_speed)
        self.active = False
        #: position error norm (m) and rotation error angle (rad) of the last update
        self.position_error = float("inf")
        self.rotation_error = 0.0
        self.xdot = np.zeros(6)
        _linear_twist(self.position, self.position, 1.0, 1.0, True, self.xdot)  # compile now
        _angular_twist(self.xdot[3:], 1.0, 1.0, self.xdot)

    def set_goal(
        self,
        position: Sequence[float],
        orientation: Sequence[float] | None,
        speed: float,
    ) -> None:
        """Start tracking a goal (m, [x, y, z, w] or None, m/s)."""
        self.position[:] = position
        self.has_orientation = orientation is not None
        if orientation is not None:
            self.rotation[:] = quat_to_matrix(orientation)
        self.speed = float(speed)
        self.active = True
        self.position_error = float("inf")

    def clear(self) -> None:
        """Forget the goal."""
        self.active = False
        self.xdot[:] = 0.0

    def update(self, p: FloatArray, R: FloatArray) -> FloatArray:
        """Task twist (6,) for the tool at position ``p`` (m) and rotation ``R``."""
        ik, orient = self.ik, self.has_orientation
        self.position_error = _linear_twist(
            self.position, p, self.speed, ik.position_gain, not orient, self.xdot
        )
        if orient:
            rot = pin.log3(self.rotation @ R.T)
            self.rotation_error = _angular_twist(
                rot, ik.orientation_gain, ik.max_angular_speed, self.xdot
            )
        else:
            self.rotation_error = 0.0
        return self.xdot

    def within_tolerance(self) -> bool:
        """True when the last update was within the position (and orientation) tolerance."""
        if self.position_error > self.cfg.tolerance:
            return False
        return not (self.has_orientation and self.rotation_error > self.cfg.orientation_tolerance)


@kernel
def _linear_twist(
    goal: FloatArray, p: FloatArray, speed: float, gain: float, still: bool, xdot: FloatArray
) -> float:
    """``xdot[:3] = gain e`` capped at ``speed`` for ``e = goal - p``; returns ``|e|`` (m).

    With ``still`` the angular part ``xdot[3:]`` is zeroed.
    """
    ex = goal[0] - p[0]
    ey = goal[1] - p[1]
    ez = goal[2] - p[2]
    err = math.sqrt(ex * ex + ey * ey + ez * ez)
    k = speed / err if err * gain > speed else gain
    xdot[0] = ex * k
    xdot[1] = ey * k
    xdot[2] = ez * k
    if still:
        for i in range(3, 6):
            xdot[i] = 0.0
    return err


@kernel
def _angular_twist(rot: FloatArray, gain: float, w_max: float, xdot: FloatArray) -> float:
    """``xdot[3:] = gain rot`` capped at ``w_max``; returns the angle ``|rot|`` (rad)."""
    ang = math.sqrt(rot[0] * rot[0] + rot[1] * rot[1] + rot[2] * rot[2])
    k = w_max / ang if ang * gain > w_max else gain
    for i in range(3):
        xdot[3 + i] = rot[i] * k
    return ang
