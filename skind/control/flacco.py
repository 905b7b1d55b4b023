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

import math
from typing import NamedTuple

import numpy as np

from hal.jit import fields, kernel
from hal.types import FloatArray, IntArray
from skind.config import BodyConfig, FlaccoConfig, IkConfig, JointBoxConfig, JointLimits
from skind.control.base import ControlStatus
from skind.control.ik import IkController
from skind.control.kernels import (
    NOT_FINITE,
    SINGULAR,
    SOLVE_FAILED,
    Scratch,
    flacco_command,
    flacco_start,
)
from skind.control.kernels import SNS_TOLERANCE as SNS_TOLERANCE
from skind.control.kernels import sns as _sns
from skind.control.task import TaskRef
from skind.model.body import BodyModel, Proximity, ProximityArrays
from skind.model.geometry import Capsules, approach_wrench, wrench_dot
from skind.model.kinematics import Kinematics
from skind.types import ObstacleCloud


class FlaccoParams(NamedTuple):
    """The repulsion's constants: ``v(d) = v_max / (1 + exp((2 d/rho - 1) alpha))``."""

    #: distance (m) from which points repel
    rho: float
    #: sigmoid steepness
    alpha: float
    #: largest repulsion speed (m/s)
    v_max: float
    #: ``|s_i|`` (m/rad) below which a joint does not move the point
    sign_tolerance: float


class BodyBounds(NamedTuple):
    """What :func:`_body_bounds` reads of the body, and its scratch."""

    #: (n,) 0 for movable capsules, +inf for those fixed to the base
    fixed_inf: FloatArray
    #: indices of the end-effector capsules
    ee: IntArray
    #: (nv,) the joints' speed limits ``V_i`` (rad/s)
    vj: FloatArray
    #: (n,) scratch: the capsules' distances (m)
    d: FloatArray
    #: (n, nv) scratch: approach rows ``n^T J_c`` of the capsules within rho
    rows: FloatArray
    #: (2, nv) scratch: the tightest bounds of the approaching joints
    cand: FloatArray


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
        self._d = np.zeros(b.n)
        self._fixed_inf = np.where(b.movable, 0.0, np.inf)
        self._cand = np.zeros((2, nv))
        self._xd = np.zeros(6)
        self._q0 = np.zeros(nv)
        self._out = np.zeros(nv)
        self._params = fields(FlaccoParams(cfg.rho, cfg.alpha, cfg.v_max, cfg.sign_tolerance))
        self._bounds = fields(
            BodyBounds(self._fixed_inf, self._ee, self._vj, self._d, self._rows, self._cand)
        )
        self._scratch = {
            m: fields(Scratch(self._q0, A, r)) for m, (A, r) in self.ik.scratch.items()
        }
        self.fallbacks = 0
        self.min_distance: float | None = None
        self.active_constraints = 0
        self._warm_up()

    def magnitude(self, d: FloatArray) -> FloatArray:
        """``v(d)`` (m/s) with this controller's parameters."""
        c = self.config
        return flacco_magnitude(d, c.v_max, c.rho, c.alpha)

    def _warm_up(self) -> None:
        """Compile (or load from the cache) the kernels before the first cycle."""
        b, ik = self.body, self.ik
        prox = Proximity(b.n, 1)
        _body_bounds(
            prox.arrays,
            b.joint_jacobians,
            b.column_mask,
            self._params,
            self._bounds,
            self.lo,
            self.hi,
        )
        zc, d2 = b.last_projection
        _repulsion(
            self._ee,
            zc,
            d2,
            b.feature_rows(d2.shape[1]),
            b.capsules,
            self._params,
            self.repulsion,
            self._xd,
        )
        box = ik.box
        flacco_start(self._q0, box.struct, self.lo, self.hi, self._xd, self._xd, self.repulsion)
        for m in (3, 6):
            flacco_command(
                np.zeros((m, b.nv)),
                self._xd[:m],
                self._q0,
                ik.damped,
                self.lo,
                self.hi,
                self._scratch[m],
                self._out,
            )
        for buf in (self.lo, self.hi, self.repulsion, self._xd, self._q0, self._d, box.bounds):
            buf[...] = 0.0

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
        box = ik.box
        xd = self._xd[:m]
        flacco_start(q, box.struct, self.lo, self.hi, task.xdot, xd, self.repulsion)
        self.min_distance = None
        self.active_constraints = 0
        if cloud.n > 0:
            self._avoidance(kin, cloud, xd)
        status, ik.manipulability, ik.damping, scale, saturated = flacco_command(
            J, xd, q, ik.damped, self.lo, self.hi, self._scratch[m], out
        )
        if status == SOLVE_FAILED:
            out[:] = 0.0
            self.fallbacks += 1
            return ControlStatus.FALLBACK_STOP
        if status == SINGULAR:
            raise np.linalg.LinAlgError("Singular matrix")
        self.task_scale, self.saturated = scale, saturated
        if status == NOT_FINITE:
            out[:] = 0.0
            self.fallbacks += 1
            return ControlStatus.FALLBACK_STOP
        return ControlStatus.OK

    def _avoidance(self, kin: Kinematics, cloud: ObstacleCloud, xd: FloatArray) -> None:
        """Tighten ``lo``/``hi`` from the body and add the EE repulsion to ``xd``."""
        body = self.body
        body.update(kin)
        points = cloud.points[: cloud.n]
        prox = body.closest(points, 1)
        n_near, dmin, ee_near = _body_bounds(
            prox.arrays,
            body.joint_jacobians,
            body.column_mask,
            self._params,
            self._bounds,
            self.lo,
            self.hi,
        )
        self.min_distance = dmin if dmin < np.inf else None
        self.active_constraints = n_near
        if ee_near:
            self._repulsion(points, xd)

    def _repulsion(self, points: FloatArray, xd: FloatArray) -> None:
        """Set :attr:`repulsion` from the points within rho of the end-effector capsules.

        Direction: ``-sum v(d_o) n_o`` over the EE capsules and their points (``n_o`` toward the
        point), i.e. away from the obstacles; magnitude: ``v`` of the nearest point. Uses the
        body model's projection from :meth:`BodyModel.closest` (one point per capsule leaves it
        intact). The repulsion is added to ``xd[:3]``.
        """
        body = self.body
        zc, d2 = body.last_projection
        _repulsion(
            self._ee,
            zc,
            d2,
            body.feature_rows(len(points)),
            body.capsules,
            self._params,
            self.repulsion,
            xd,
        )


# -- compiled kernels ----------------------------------------------------------------------------


@kernel
def _magnitude(d: float, rho: float, alpha: float, v_max: float) -> float:
    """``v(d)``: ``V/(1 + exp((2 d/rho - 1) alpha))``, 0 for ``d >= rho`` (exp capped at 700)."""
    if d >= rho:
        return 0.0
    x = d * (2.0 * alpha / rho) - alpha
    return float(v_max / (1.0 + math.exp(min(x, 700.0))))


@kernel
def _body_bounds(
    prox: ProximityArrays,
    jac: FloatArray,
    mask: FloatArray,
    params: FlaccoParams,
    body: BodyBounds,
    lo: FloatArray,
    hi: FloatArray,
) -> tuple[int, float, bool]:
    """Eqs. 8-10: tighten ``lo``/``hi`` by every movable capsule's nearest point within rho.

    ``prox`` holds the :class:`Proximity` arrays of ``closest(., 1)``, ``jac`` and ``mask`` the
    body's joint Jacobians and column mask. Returns (capsules within rho, smallest movable
    distance, an EE capsule is within rho).
    """
    _, distance, normal, point, _ = prox
    rho, alpha, v_max, tol = params
    fixed_inf, ee, vj, d, rows, cand = body
    n_near = 0
    dmin = math.inf
    for i in range(d.shape[0]):
        di = distance[i, 0] + fixed_inf[i]
        d[i] = di
        if di < dmin:
            dmin = di
        if di < rho:
            n_near += 1
    ee_near = False
    for e in range(ee.shape[0]):
        if d[ee[e]] < rho:
            ee_near = True
    if n_near == 0:
        return n_near, dmin, ee_near
    nv = lo.shape[0]
    for c in range(nv):
        cand[0, c] = math.inf  # tightest bound of the joints that approach some point
        cand[1, c] = math.inf  # ... and of those that approach it moving negatively
    for i in range(d.shape[0]):
        if not d[i] < rho:
            continue
        risk = _magnitude(d[i], rho, alpha, v_max) * (1.0 / v_max)  # r = v(d)/V_max
        w = approach_wrench(
            normal[i, 0, 0],
            normal[i, 0, 1],
            normal[i, 0, 2],
            point[i, 0, 0],
            point[i, 0, 1],
            point[i, 0, 2],
        )
        for c in range(nv):
            s = wrench_dot(w, jac, c) * mask[i, c]
            rows[i, c] = s
            bound = vj[c] * (1.0 - risk)  # V_i (1 - r)
            if s > tol and bound < cand[0, c]:
                cand[0, c] = bound
            if s < -tol and bound < cand[1, c]:
                cand[1, c] = bound
    for c in range(nv):
        if cand[0, c] < hi[c]:
            hi[c] = cand[0, c]
        if -cand[1, c] > lo[c]:
            lo[c] = -cand[1, c]
    return n_near, dmin, ee_near


@kernel
def _repulsion(
    ee: IntArray,
    zc: FloatArray,
    d2: FloatArray,
    feat: FloatArray,
    caps: Capsules,
    params: FlaccoParams,
    repulsion: FloatArray,
    xd: FloatArray,
) -> None:
    """The EE repulsion from the body's last projection ``zc``, ``d2`` and point features.

    Per EE capsule, with ``v' = v(d_o)/r_o``: ``S1 - S0 m - Sz u`` (``S0 = sum v'``,
    ``S1 = sum v' o``, ``Sz = sum v' zc``) is ``sum v n_o``; the sum over the capsules, scaled
    to the largest ``v`` and reversed, is the repulsion, also added to ``xd[:3]``.
    """
    center, axis, _, radius = caps
    rho, alpha, v_max, _ = params
    vmag = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    for e in range(ee.shape[0]):
        i = ee[e]
        s0 = 0.0
        s1x = 0.0
        s1y = 0.0
        s1z = 0.0
        sz = 0.0
        for j in range(d2.shape[1]):
            r = math.sqrt(max(d2[i, j], 1e-18))  # to the segment
            v = _magnitude(r - radius[i], rho, alpha, v_max)
            if v == 0.0:
                continue
            if v > vmag:
                vmag = v  # the nearest point has the largest v
            v /= r  # v / |o - c| turns o - c into the unit normal
            s0 += v
            s1x += v * feat[0, j]
            s1y += v * feat[1, j]
            s1z += v * feat[2, j]
            sz += v * zc[i, j]
        tx += s1x - s0 * center[i, 0] - sz * axis[i, 0]
        ty += s1y - s0 * center[i, 1] - sz * axis[i, 1]
        tz += s1z - s0 * center[i, 2] - sz * axis[i, 2]
    if vmag <= 0.0:
        return
    size = math.sqrt(tx * tx + ty * ty + tz * tz)
    if size > 1e-12:
        k = -vmag / size
        repulsion[0] = tx * k
        repulsion[1] = ty * k
        repulsion[2] = tz * k
    for i in range(3):
        xd[i] += repulsion[i]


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

    Raises:
        numpy.linalg.LinAlgError: a damped system ``JW (JW)^T + damping I`` is singular.

    """
    status, scale, saturated = _sns(J, xd, q_null, lo, hi, float(damping), out)
    if status != 0:
        raise np.linalg.LinAlgError("Singular matrix")
    return scale, saturated
