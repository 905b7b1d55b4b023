"""Controller ``flacco``: the depth-space method (Flacco et al., ICRA 2012) on skin points.

* Magnitude: ``v(d) = V_max / (1 + exp((2 d/rho - 1) alpha))`` for ``d < rho``, clipped to 0 for
  ``d >= rho`` (the sigmoid alone never reaches 0). ``d`` is the capsule-surface distance.
* End effector: over the end-effector capsules and their points ``S`` within ``rho``, the
  repulsion has the magnitude of the nearest point and the direction of
  ``sum_S v(d_o) (p_o - o)/|p_o - o|`` (``p_o``: the capsule's closest point to ``o``), i.e. away
  from the obstacles; it is added to the linear part of the task: ``xdot_c = xdot_d + [V_rep; 0]``.
* Body: every movable capsule's nearest point gives the risk ``r = v(d)/V_max`` and
  ``s = J_c^T n r`` (``n`` toward the obstacle). A joint with ``s_i > 0`` (moving it brings the
  point closer) gets ``qdot_max_i = V_i (1 - r)``, one with ``s_i < 0`` gets
  ``qdot_min_i = -V_i (1 - r)``, a joint that does not move the point is left alone; the tightest
  bound over the capsules wins, intersected with the :class:`JointVelocityBox`.
* The bounds are enforced by the Saturation in the Null Space algorithm (Flacco, De Luca,
  Khatib, T-RO 2015): joints that would exceed a bound are saturated one at a time (the most
  critical first) and the task is redistributed over the others through the damped
  pseudoinverse of ``J W``; if too few joints remain, the task is scaled by the best factor
  ``s`` in [0, 1] met on the way. The secondary joint-centering velocity of the ``none``
  controller, clipped to the bounds, is the initial null-space velocity, so with no bound active
  the command is the ``none`` command. A final clip to the bounds only acts when even the
  secondary motion alone cannot be kept inside them.

The obstacle-velocity "pivot" of the 2022 summary is not implemented (its exact form is not
documented); obstacle velocities are ignored by this controller.
"""

from __future__ import annotations

import numpy as np

from skind.config import IkConfig, JointLimits
from skind.control.base import ControlStatus
from skind.control.body import BodyModel
from skind.control.ik import IkController
from skind.control.params import BodyConfig, FlaccoConfig, JointBoxConfig
from skind.control.task import TaskRef
from skind.kinematics import Kinematics
from skind.types import FloatArray, ObstacleCloud

#: bound violation (rad/s) the SNS loop tolerates before it saturates a joint.
SNS_TOLERANCE = 1e-9


def flacco_magnitude(d: FloatArray, v_max: float, rho: float, alpha: float) -> FloatArray:
    """Repulsion magnitude ``v(d)`` (m/s) for distances ``d`` (m); 0 where ``d >= rho``."""
    d = np.asarray(d, dtype=float)
    with np.errstate(over="ignore"):
        v = v_max / (1.0 + np.exp((2.0 * d / rho - 1.0) * alpha))
    return np.asarray(np.where(d < rho, v, 0.0))


class FlaccoController:
    """Depth-space repulsion on the end effector, joint-velocity bounds from the body, SNS.

    Args:
        kin: the kinematics (for the body model's links).
        limits: joint limits (``dq_max`` scaled by ``joint_speed_fraction`` gives ``V_i``).
        ik: IK parameters (damping, null-space gain).
        period: control period (s), for the velocity box.
        flacco: method parameters.
        body: a shared :class:`BodyModel`, or the capsule configuration to build one.
        box: the velocity box's acceleration fraction.

    Raises:
        ValueError: no capsule lies on the configured end-effector links.

    Attributes:
        lo: (7,) lower joint-velocity bounds of the last cycle (rad/s).
        hi: (7,) upper joint-velocity bounds of the last cycle (rad/s).
        repulsion: (3,) end-effector repulsive velocity of the last cycle (m/s), base frame.
        task_scale: SNS task scale ``s`` in [0, 1] of the last cycle.
        saturated: joints SNS saturated in the last cycle.

    """

    name = "flacco"

    def __init__(
        self,
        kin: Kinematics,
        limits: JointLimits,
        ik: IkConfig,
        period: float,
        flacco: FlaccoConfig | None = None,
        body: BodyModel | BodyConfig | None = None,
        *,
        box: JointBoxConfig | None = None,
    ) -> None:
        cfg = flacco or FlaccoConfig()
        self.config = cfg
        self.ik = IkController(limits, ik, period, box=box)
        self.body = body if isinstance(body, BodyModel) else BodyModel(kin, body)
        b = self.body
        self._ee = np.array(
            [i for i, link in enumerate(b.links) if link in cfg.ee_links and b.movable[i]],
            dtype=np.int64,
        )
        if len(self._ee) == 0:
            raise ValueError(
                f"flacco.ee_links {list(cfg.ee_links)}: no movable body capsule on these links; "
                f"capsule links are {sorted(set(b.links))}"
            )
        nv = b.nv
        self._vj = cfg.joint_speed_fraction * np.array(limits.dq_max, dtype=float)
        self.lo = np.zeros(nv)
        self.hi = np.zeros(nv)
        self.repulsion = np.zeros(3)
        self.task_scale = 1.0
        self.saturated = 0
        self._rows = np.zeros((b.n, nv))
        self._bound = np.zeros((b.n, nv))
        self._d = np.zeros(b.n)
        self._risk = np.zeros(b.n)
        self._fixed_inf = np.where(b.movable, 0.0, np.inf)
        self._rep_w = np.zeros(2 * len(self._ee) * b.capacity)
        self._xd = np.zeros(6)
        self._q0 = np.zeros(nv)
        self.fallbacks = 0
        self.min_distance: float | None = None
        self.active_constraints = 0

    def magnitude(self, d: FloatArray) -> FloatArray:
        """``v(d)`` (m/s) with this controller's parameters."""
        c = self.config
        return flacco_magnitude(d, c.v_max, c.rho, c.alpha)

    def _magnitude_into(self, d: FloatArray, out: FloatArray) -> FloatArray:
        """``v(d)`` into ``out`` (same shape), without temporaries or warnings."""
        c = self.config
        np.multiply(d, 2.0 * c.alpha / c.rho, out=out)
        out -= c.alpha
        np.minimum(out, 700.0, out=out)  # exp(700) is finite: v is then ~0, not a warning
        np.exp(out, out=out)
        out += 1.0
        np.divide(c.v_max, out, out=out)
        np.copyto(out, 0.0, where=d >= c.rho)
        return out

    def compute(
        self,
        kin: Kinematics,
        q: FloatArray,
        dq: FloatArray,
        task: TaskRef,
        cloud: ObstacleCloud,
        out: FloatArray,
    ) -> ControlStatus:
        """Write the joint velocity (rad/s) into ``out``; see :class:`Controller`."""
        ik = self.ik
        J = ik.task_jacobian(kin, task)
        m = len(J)
        ik.box.update(q)
        lo, hi = self.lo, self.hi
        lo[:] = ik.box.lo
        hi[:] = ik.box.hi
        xd = self._xd[:m]
        xd[:] = task.xdot[:m]
        self.repulsion[:] = 0.0
        self.min_distance = None
        self.active_constraints = 0
        if cloud.n > 0:
            self._avoidance(kin, cloud, xd)
        q0 = ik.null_space_velocity(q, self._q0)
        np.minimum(q0, hi, out=q0)
        np.maximum(q0, lo, out=q0)
        # SNS, first pass: all joints free (this is the IK with the bounded secondary task)
        if not ik.solve_task(J, xd, q0, out):
            out[:] = 0.0
            self.fallbacks += 1
            return ControlStatus.FALLBACK_STOP
        if (out <= hi + SNS_TOLERANCE).all() and (out >= lo - SNS_TOLERANCE).all():
            np.minimum(out, hi, out=out)
            np.maximum(out, lo, out=out)
            self.task_scale, self.saturated = 1.0, 0
            return ControlStatus.OK
        self.task_scale, self.saturated = sns(J, xd, q0, lo, hi, ik.damping, out)
        if not np.isfinite(out).all():
            out[:] = 0.0
            self.fallbacks += 1
            return ControlStatus.FALLBACK_STOP
        return ControlStatus.OK

    def _avoidance(self, kin: Kinematics, cloud: ObstacleCloud, xd: FloatArray) -> None:
        """Tighten ``lo``/``hi`` from the body and add the EE repulsion to ``xd``."""
        cfg, body = self.config, self.body
        body.update(kin)
        points = cloud.points[: cloud.n]
        prox = body.closest(points, 1)
        d = self._d
        np.add(prox.distance[:, 0], self._fixed_inf, out=d)
        dmin = float(d.min())
        self.min_distance = dmin if dmin < np.inf else None
        near = d < cfg.rho
        n_near = int(np.count_nonzero(near))
        self.active_constraints = n_near
        if n_near == 0:
            return
        # body: joint-velocity bounds (Eqs. 8-10 with J^T): r = v(d)/V_max, s = J^T n r
        risk = self._magnitude_into(d, self._risk)
        risk *= 1.0 / cfg.v_max
        rows = body.approach_rows(prox.normal[:, 0], prox.point[:, 0], body.column_mask, self._rows)
        bound = self._bound
        np.multiply(self._vj, 1.0 - risk[:, None], out=bound)  # V_i (1 - r), inf when far
        bound[~near] = np.inf
        tol = cfg.sign_tolerance
        np.minimum(self.hi, np.where(rows > tol, bound, np.inf).min(axis=0), out=self.hi)
        np.maximum(self.lo, -np.where(rows < -tol, bound, np.inf).min(axis=0), out=self.lo)
        if near[self._ee].any():
            self._repulsion(points)
            xd[:3] += self.repulsion

    def _repulsion(self, points: FloatArray) -> None:
        """Set :attr:`repulsion` from the points within rho of the end-effector capsules.

        Direction: ``-sum v(d_o) n_o`` over the EE capsules and their points (``n_o`` toward the
        point), i.e. away from the obstacles; magnitude: ``v`` of the nearest point. Uses the
        body model's projection from :meth:`BodyModel.closest` (one point per capsule leaves it
        intact).
        """
        body, ee = self.body, self._ee
        zc, d2 = body.last_projection
        N = len(points)
        r = np.sqrt(np.maximum(d2[ee], 1e-18))  # (n_ee, N) to the segments
        d = r - body.radius[ee][:, None]
        wts = self._rep_w[: 2 * len(ee) * N].reshape(len(ee), 2, N)
        v = self._magnitude_into(d, wts[:, 0])
        vmag = float(v.max())  # the nearest point has the largest v
        if vmag <= 0.0:
            return
        v /= r  # v / |o - c| turns o - c into the unit normal
        np.multiply(v, zc[ee], out=wts[:, 1])
        sums = np.matmul(wts.reshape(2 * len(ee), N), body.feature_rows(N)[:4].T).reshape(
            len(ee), 2, 4
        )
        # sum v n = S1 - S0 m - Sz u per capsule, summed over the EE capsules
        total = (
            sums[:, 0, :3] - sums[:, 0, 3:4] * body.center[ee] - sums[:, 1, 3:4] * body.axis[ee]
        ).sum(axis=0)
        size = float(np.linalg.norm(total))
        if size > 1e-12:
            np.multiply(total, -vmag / size, out=self.repulsion)


def sns(
    J: FloatArray,
    xd: FloatArray,
    q_null: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    damping: float,
    out: FloatArray,
) -> tuple[float, int]:
    """Saturation in the Null Space for one task (velocity level).

    ``qdot = qdot_N + (J W)# (s xdot - J qdot_N)`` with ``(J W)#`` the damped pseudoinverse
    ``(JW)^T (JW (JW)^T + damping I)^-1``. Starting from ``W = I``, ``qdot_N = clip(q_null)``:
    while a joint leaves ``[lo, hi]``, the best task scale for the current ``W`` is recorded,
    the most critical joint is removed from ``W`` and fixed at the bound it crossed; when fewer
    joints than task rows remain, the best recorded ``(s, W, qdot_N)`` is used.

    Args:
        J: (m, n) task Jacobian.
        xd: (m,) task velocity.
        q_null: (n,) secondary joint velocity (rad/s).
        lo: (n,) lower bounds, ``lo <= 0`` (rad/s).
        hi: (n,) upper bounds, ``hi >= 0`` (rad/s).
        damping: lambda of the pseudoinverse.
        out: (n,) command, written in place and always within the bounds.

    Returns:
        The task scale ``s`` in [0, 1] and the number of saturated joints.

    """
    m, n = J.shape
    W = np.ones(n)
    qn = np.clip(q_null, lo, hi)
    best = (0.0, W.copy(), qn.copy())
    eye = np.eye(m) * damping
    scale, saturated = 1.0, 0
    for _ in range(n + 1):
        a, b = _sns_parts(J, W, xd, qn, eye)
        qd = a + b
        over = qd > hi + SNS_TOLERANCE
        under = qd < lo - SNS_TOLERANCE
        if not (over.any() or under.any()):
            out[:] = qd
            break
        s, j = _task_scale(a, b, lo, hi)
        if s > best[0]:
            best = (s, W.copy(), qn.copy())
        W[j] = 0.0
        qn[j] = hi[j] if qd[j] > hi[j] else lo[j]
        saturated += 1
        if int(W.sum()) < m:
            scale, Wb, qnb = best
            a, b = _sns_parts(J, Wb, xd, qnb, eye)
            out[:] = scale * a + b
            saturated = int(n - Wb.sum())
            break
    else:  # pragma: no cover - n + 1 passes always end in one of the branches above
        out[:] = 0.0
        scale = 0.0
    np.clip(out, lo, hi, out=out)
    return scale, saturated


def _sns_parts(
    J: FloatArray, W: FloatArray, xd: FloatArray, qn: FloatArray, eye: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Return ``a = (JW)# xd`` and ``b = qn - (JW)# J qn`` (so ``qdot = s a + b``)."""
    JW = J * W
    rhs = np.stack([xd, J @ qn], axis=1)
    y = np.linalg.solve(JW @ JW.T + eye, rhs)
    p = JW.T @ y
    return p[:, 0], qn - p[:, 1]


def _task_scale(a: FloatArray, b: FloatArray, lo: FloatArray, hi: FloatArray) -> tuple[float, int]:
    """Largest ``s`` in [0, 1] with ``lo <= s a + b <= hi``, and the most critical joint."""
    smin_b = lo - b
    smax_b = hi - b
    with np.errstate(divide="ignore", invalid="ignore"):
        pos = a > 1e-12
        neg = a < -1e-12
        upper = np.where(pos, smax_b / a, np.where(neg, smin_b / a, np.inf))
        lower = np.where(pos, smin_b / a, np.where(neg, smax_b / a, -np.inf))
    j = int(np.argmin(upper))
    s_max = float(upper[j])
    s_min = float(lower.max())
    if s_min > s_max or s_max < 0.0 or s_min > 1.0:
        # no scale fits: saturate the joint that violates most
        viol = np.maximum(b + a - hi, lo - b - a)
        return 0.0, int(np.argmax(viol))
    return min(s_max, 1.0), j
