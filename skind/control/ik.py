"""Controller ``none``: damped pseudoinverse IK with null-space joint centering, no avoidance.

``qdot = J# xdot + (I - J# J) qdot0`` with ``J# = J^T (J J^T + lambda I)^-1``, computed as
``qdot = qdot0 + J^T (J J^T + lambda I)^-1 (xdot - J qdot0)`` (one solve). The damping is
``lambda = lambda0 (1 - w/w0)^2`` when the manipulability ``w = sqrt(det(J J^T))`` is below
``w0``, else 0, plus a 1e-12 floor that only keeps the solve defined at an exact singularity
with ``lambda0 = 0`` (the solve, the centring and the box are one compiled kernel,
:func:`skind.control.kernels.ik_command`). ``qdot0 = -k grad H`` with the joint-range cost
``H = 1/(2n) sum(((q_i - qmid_i)/(q_max_i - q_min_i))^2)``: ``k > 0`` descends ``H``, away from
the limits (adding the gradient would drive toward them). ``J`` is the 3x7 position
Jacobian of the tool for a position-only task, else its 6x7 Jacobian (base-frame axes). The
result is brought into the :class:`JointVelocityBox`.
"""

from __future__ import annotations

import numpy as np

from hal.jit import fields
from hal.types import FloatArray
from skind.config import IkConfig, JointBoxConfig, JointLimits
from skind.control.base import ControlStatus, JointVelocityBox
from skind.control.kernels import LAMBDA_FLOOR as LAMBDA_FLOOR
from skind.control.kernels import DampedLs, Scratch, ik_command, solve_damped
from skind.control.task import TaskRef
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics
from skind.types import ObstacleCloud


class IkController:
    """Damped least-squares IK toward the task twist, the reference without avoidance.

    Args:
        limits: joint limits (position limits define the centring cost and the box).
        ik: damping (``damping_lambda0``, ``damping_w0``) and null-space gain (``null_gain``).
        period: control period (s), for the velocity box.
        box: the velocity box's acceleration fraction.
        body: optional body model, only to report :attr:`min_distance` for telemetry.

    Attributes:
        jacobian: (m, 7) task Jacobian of the last call (m = 3 or 6), base-frame axes.
        manipulability: ``sqrt(det(J J^T))`` of the last call.
        damping: lambda of the last call.
        null_scale: (7,) ``qdot0 = null_scale (q - q_mid)``.
        scratch: per task size m, the (m, m) and (m,) buffers of the solve.
        damped: ``(q_mid, null_scale, lambda0, w0)`` as the kernels take it
            (:class:`~skind.control.kernels.DampedLs`).

    """

    name = "none"

    def __init__(
        self,
        limits: JointLimits,
        ik: IkConfig,
        period: float,
        *,
        box: JointBoxConfig | None = None,
        body: BodyModel | None = None,
    ) -> None:
        self.box = JointVelocityBox(limits, period, box)
        self.body = body
        self._near = np.zeros(0 if body is None else body.n)
        self.lambda0 = float(ik.damping_lambda0)
        self.w0 = float(ik.damping_w0)
        self.null_gain = float(ik.null_gain)
        q_min = np.array(limits.q_min, dtype=float)
        q_max = np.array(limits.q_max, dtype=float)
        n = len(q_min)
        self.q_mid = 0.5 * (q_min + q_max)
        # qdot0 = -k dH/dq = -k (q - qmid) / (n (q_max - q_min)^2)
        self.null_scale = -self.null_gain / (n * (q_max - q_min) ** 2)
        self._J6 = np.zeros((6, n))
        self._jt = {3: self._J6[:3], 6: self._J6}
        self.scratch = {m: (np.zeros((m, m)), np.zeros(m)) for m in (3, 6)}
        self._q0 = np.zeros(n)
        self.damped = fields(DampedLs(self.q_mid, self.null_scale, self.lambda0, self.w0))
        self._scratch = {m: fields(Scratch(self._q0, A, r)) for m, (A, r) in self.scratch.items()}
        self.jacobian: FloatArray = self._J6[:3]
        self.manipulability = 0.0
        self.damping = 0.0
        self.fallbacks = 0
        self.min_distance: float | None = None
        self.active_constraints = 0
        self._warm_up(n)

    def _warm_up(self, n: int) -> None:
        """Compile (or load from the cache) the kernels before the first cycle."""
        out, xdot = np.zeros(n), np.zeros(6)
        for m in (3, 6):
            ik_command(
                self._jt[m],
                xdot[:m],
                self.q_mid,
                self.damped,
                self.box.struct,
                self._scratch[m],
                out,
            )
        self.box.bounds[:] = 0.0

    def null_space_velocity(self, q: FloatArray, out: FloatArray) -> FloatArray:
        """``qdot0 = -k grad H`` (rad/s) at ``q``: the joint-centering preference."""
        np.subtract(q, self.q_mid, out=out)
        out *= self.null_scale
        return out

    def task_jacobian(self, kin: Kinematics, task: TaskRef) -> FloatArray:
        """Fill and return the task Jacobian (3x7 or 6x7, base-frame axes) at ``kin``'s state."""
        kin.frame_jacobian(kin.tool_id, out=self._J6)
        self.jacobian = self._jt[6 if task.use_orientation else 3]
        return self.jacobian

    def solve_task(
        self, J: FloatArray, xdot: FloatArray, q_null: FloatArray, out: FloatArray
    ) -> bool:
        """``out = q_null + J^T (J J^T + lambda I)^-1 (xdot - J q_null)`` (rad/s).

        That is ``J# xdot + (I - J# J) q_null``. Sets :attr:`manipulability` and
        :attr:`damping` from ``J``; returns False if the result is not finite.
        """
        m = len(J)
        ok, self.manipulability, self.damping = solve_damped(
            J, xdot, q_null, self.lambda0, self.w0, *self.scratch[m], out
        )
        return ok

    def compute(
        self,
        kin: Kinematics,
        q: FloatArray,
        dq: FloatArray,
        task: TaskRef,
        cloud: ObstacleCloud,
        out: FloatArray,
    ) -> ControlStatus:
        """Write the IK joint velocity (rad/s) into ``out``; see :class:`Controller`."""
        J = self.task_jacobian(kin, task)
        m = len(J)
        ok, self.manipulability, self.damping = ik_command(
            J, task.xdot, q, self.damped, self.box.struct, self._scratch[m], out
        )
        if not ok:
            out[:] = 0.0
            self.fallbacks += 1
            return ControlStatus.FALLBACK_STOP
        if self.body is not None:
            self.body.update(kin)
            self.min_distance = min_capsule_distance(self.body, cloud, self._near)
        return ControlStatus.OK


def min_capsule_distance(
    body: BodyModel, cloud: ObstacleCloud, scratch: FloatArray
) -> float | None:
    """Smallest movable-capsule-to-point surface distance (m), None for an empty cloud.

    ``scratch`` is an (n_caps,) buffer.
    """
    if cloud.n == 0:
        return None
    body.nearest(cloud.points[: cloud.n], scratch)
    np.copyto(scratch, np.inf, where=body.fixed)
    d = float(scratch.min())
    return d if d < np.inf else None
