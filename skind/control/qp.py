"""Controller ``qp``: velocity dampers on the body capsules, one proxsuite QP per cycle.

Formulation (variables ``x = qdot``, 7)::

    minimise   1/2 (x - qdot_nom)^T (w J^T J + eps I) (x - qdot_nom)
    subject to n^T J_c x <= g (d - d_s) + r + g h r_held   per movable capsule, d < d_i
               lo <= x <= hi                                  (JointVelocityBox)

with ``g = xi / (d_i - d_s)``. ``r <= 0`` is the obstacle's approach rate ``n^T v_o``: this
cycle's estimate or, when that drops out (a new or remembered point has no velocity yet; the
obstacle has not stopped), the held one: ``r_held`` latches approaches faster than
``rate_floor`` (range noise stays below it; ``rate_floor_close`` once a capsule is more than
``CLOSE_BAND`` inside ``d_s``, where an obstacle that keeps coming is winning and noise taken for
an approach errs on the safe side) and decays with ``rate_hold_s``. Receding estimates
never loosen a row. The headway term keeps an obstacle approaching at v m/s about
``d_s + headway * v`` away: the faster it comes, the earlier the arm gives way.

``qdot_nom`` is exactly the ``none`` controller's command (damped IK toward the task twist plus
null-space joint centering, already inside the box) and ``J`` its task Jacobian. The cost is the
task slack ``delta = J (qdot_nom - x)`` eliminated analytically: ``w |delta|^2`` (the EE velocity
lost) plus ``eps |x - qdot_nom|^2`` (regularisation, keeps the Hessian positive definite and
pulls the self-motion toward the nominal centering). Because eps << w, a damper is satisfied
with self-motion first and with end-effector deviation only when it must; the task never enters
a constraint, so it can never make the QP infeasible. When ``qdot_nom`` already satisfies every
damper it is the unique optimum and is returned without a solve (so with no obstacle ``qp`` ==
``none`` exactly).

Dampers: one row per movable capsule, on its soft-minimum distance ``d`` to the whole cloud
(:class:`~skind.model.body.SoftProximity`, smoothing length ``smoothing``): ``n^T J_c`` is the
softmax-weighted sum of the rows ``n_o^T J_{c_o}`` of the points (unit normal toward the point,
point Jacobian at the segment's closest point ``c_o``), which is ``-dd/dq``, and ``n^T v_o`` the
weighted obstacle velocity (zero when not estimated). The soft minimum is never above the true
nearest distance, so keeping it above ``d_s`` keeps the nearest point there too; unlike the
nearest point alone it does not jump when another point becomes the nearest, which would make
the command chatter when the arm slides along a sampled surface. Below ``d_s`` the row demands
moving away. Rows of capsules beyond ``d_i`` stay in the QP as zero rows with an infinite bound,
so its size never changes (built once, warm-started).

Floor: the plane ``floor_z`` (the table the arm stands on) is not perceived (the localizer drops
floor readings) but known; :class:`~skind.control.floor.FloorPoints` adds it to the cloud as one
static point under each movable capsule within ``d_influence`` of it (as the point measures),
``d_safe - floor_clearance`` below the plane, so the same dampers keep every capsule
``floor_clearance`` above it. Every capsule within ``d_influence`` gets its point, so that the
damper acts as early as for any obstacle (a fast dodge toward the floor must be slowed in
time). ``min_distance`` stays the distance to perceived points.

Numerics: the solved problem uses unit rows (each row and its bound divided by the row's norm,
an equivalent problem); a row no joint can act on is dropped. The solver is warm-started from
the previous solution; a failed warm start is retried cold at once (a warm start from a very
different problem can stall proxsuite) unless it found a demanded retreat infeasible, and the
solve after a failure starts cold. Every solve is capped at ``max_iter`` outer and
``max_iter_in`` inner iterations, and a cycle at ``iteration_budget`` Newton steps.

Failure handling: if the solve fails (infeasible: the box cannot provide the retreat speed, an
obstacle faster than the arm can give way) a relaxed problem is solved: one slack per row,
weighted ``RELAX_WEIGHT``, with the box narrowed to ``RELAX_SPEED`` of itself, so the retreat
comes as close to the demand as half the arm's speed allows (giving way, not flailing). It is
taken only if it falls short of the demand by less than holding still would; it is
warm-started from the last cycle's relaxed solution when there was one. (It is never taken
without trying the hard problem first, as its half box can fall short where the full box would
not, unless a row alone is out of the full box's reach: then the hard problem is infeasible
and is not solved.) Else the negative right-hand sides are raised to ``RELAX_FLOOR`` (hold
the distance instead of retreating, so ``qdot = 0`` is strictly feasible).
:attr:`QpController.relaxations` counts these cycles; if the hold fails too (or the budget is
spent), or the result is not finite or violates a row by more than ``row_tolerance``, ``out``
is zeros and :attr:`ControlStatus.FALLBACK_STOP` is returned (:attr:`QpController.fallbacks`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from proxsuite import proxqp

from hal.jit import fields, kernel
from hal.types import BoolArray, FloatArray
from skind.config import BodyConfig, IkConfig, JointBoxConfig, JointLimits, QpConfig
from skind.control.base import ControlStatus
from skind.control.floor import FloorPoints
from skind.control.ik import IkController
from skind.control.task import TaskRef
from skind.errors import ConfigError, SolverError
from skind.model.body import BodyModel, SoftArrays, SoftProximity
from skind.model.geometry import wrench_dot
from skind.model.kinematics import Kinematics
from skind.types import ObstacleCloud

_SOLVED = proxqp.QPSolverOutput.PROXQP_SOLVED
_INFEASIBLE = proxqp.QPSolverOutput.PROXQP_PRIMAL_INFEASIBLE

#: depth (m) inside d_safe from which approaches faster than ``rate_floor_close`` are held
CLOSE_BAND = 0.01
#: approach speed (m/s per unit row) a relaxed (holding) row still allows, so that
#: ``qdot = 0`` is strictly feasible.
RELAX_FLOOR = 1e-4
#: weight of the squared row slacks (per unit of task cost) in the relaxed problem
RELAX_WEIGHT = 1e4
#: fraction of the joint-velocity box the relaxed problem may use
RELAX_SPEED = 0.5
#: bound (m/s) of a row slack, and of an inactive row in the relaxed problem
_SLACK_MAX = 1e3
#: what :func:`_unit_rows` found: no row demands a retreat, some do, one is out of reach
NO_RETREAT, RETREAT, OUT_OF_REACH = 0, 1, 2
#: (m/s per unit row) a row whose best over the box misses its bound by more is out of reach
_REACH_TOL = 1e-9


class DamperParams(NamedTuple):
    """The dampers' constants (see :func:`_dampers`), fixed at construction."""

    #: influence distance ``d_i`` (m)
    d_influence: float
    #: safety distance ``d_s`` (m)
    d_safe: float
    #: ``xi / (d_i - d_s)`` (1/s)
    gain: float
    #: factor on the held approach rate per cycle, ``exp(-T / rate_hold_s)``
    decay: float
    #: approach speed (m/s) above which a rate is held
    rate_floor: float
    #: the same more than ``CLOSE_BAND`` inside ``d_s`` (m/s)
    rate_floor_close: float
    #: ``gain * headway`` (1/s times s)
    headway_gain: float


class DamperState(NamedTuple):
    """Per capsule: what the dampers keep between cycles and this cycle's flags."""

    #: 0 for movable capsules, +inf for those fixed to the base (left out of the minimum)
    fixed_inf: FloatArray
    #: latched approach rate (m/s, <= 0)
    held: FloatArray
    #: this cycle's effective approach rate (m/s, <= 0)
    eff: FloatArray
    #: beyond ``d_i`` this cycle (row inactive)
    inactive: BoolArray


class Rows(NamedTuple):
    """The QP's damper rows ``C x <= u``, one per capsule (unit rows after :func:`_unit_rows`)."""

    #: (n, nv) rows (m/rad, then unit)
    C: FloatArray
    #: (n,) bounds (m/s, then per unit row)
    u: FloatArray
    #: (n,) violations ``C x - u`` (m/s) of the nominal command, then of the solution
    viol: FloatArray
    #: (n,) the norms the rows were divided by
    norm: FloatArray
    #: (n,) rows no joint can act on (dropped)
    dead: BoolArray


class Cost(NamedTuple):
    """The QP's cost ``1/2 x^T H x + g^T x``."""

    #: (nv, nv) Hessian
    H: FloatArray
    #: (nv,) linear term
    g: FloatArray


class Relaxed(NamedTuple):
    """The relaxed problem in ``z = [x; s]``: cost, rows ``[C, -I] z <= u``, box ``[lo, hi]``."""

    H: FloatArray
    g: FloatArray
    C: FloatArray
    u: FloatArray
    lo: FloatArray
    hi: FloatArray


@kernel
def _dampers(
    soft: SoftArrays,
    jac: FloatArray,
    mask: FloatArray,
    nominal: FloatArray,
    params: DamperParams,
    state: DamperState,
    rows: Rows,
) -> tuple[int, float, float]:
    """The damper rows ``C``, bounds ``u`` and the nominal command's violations ``viol``.

    ``soft`` is the body's :class:`~skind.model.body.SoftProximity` of this cycle, ``jac`` and
    ``mask`` its joint Jacobians and column mask. The approach rate of capsule i (m/s, <= 0) is
    ``eff[i] = min(rate[i], held[i], 0)``: ``held`` latches approaches faster than
    ``rate_floor`` (``rate_floor_close`` once the capsule is more than ``CLOSE_BAND`` inside
    ``d_safe``) and decays by ``decay`` per cycle, so a rate that drops out (a new or remembered
    point has no velocity estimate) is not lost at once; receding estimates never loosen a row.
    The bound is ``u = gain (d - d_s) + eff + headway_gain * held``: obstacles approaching
    faster than the noise floor are kept ``headway * speed`` farther away.

    Returns (active rows, smallest movable-capsule distance, largest violation). Rows beyond
    ``d_influence`` are ``inactive`` (bound ``+inf``, held rate reset); with no active row,
    ``C``, ``u`` and ``viol`` are left as they are and the largest violation is ``-inf``.
    """
    distance, nearest, wrench, rate = soft
    d_influence, d_safe, gain, decay, rate_floor, rate_floor_close, headway_gain = params
    fixed_inf, held, eff, inactive = state
    C, u, viol, _, _ = rows
    n_active = 0
    dmin = math.inf
    for i in range(distance.shape[0]):
        off = distance[i] >= d_influence
        inactive[i] = off
        r = rate[i]
        h = held[i] * decay
        # more than CLOSE_BAND inside d_s the obstacle is winning: slower approaches are held
        latch = rate_floor if distance[i] >= d_safe - CLOSE_BAND else rate_floor_close
        if r < -latch and r < h:
            h = r
        if off:
            h = 0.0
        held[i] = h
        e = h if h < r else r
        eff[i] = e if e < 0.0 else 0.0
        if not off:
            n_active += 1
        dn = nearest[i] + fixed_inf[i]
        if dn < dmin:
            dmin = dn
    worst = -math.inf
    if n_active == 0:
        return n_active, dmin, worst
    nv = C.shape[1]
    for i in range(distance.shape[0]):
        # u = xi (d - d_s)/(d_i - d_s) + n^T v_o (+ the headway term)
        ui = (
            math.inf
            if inactive[i]
            else (distance[i] - d_safe) * gain + eff[i] + headway_gain * held[i]
        )
        u[i] = ui
        w = (wrench[i, 0], wrench[i, 1], wrench[i, 2], wrench[i, 3], wrench[i, 4], wrench[i, 5])
        acc = 0.0
        for c in range(nv):
            row = wrench_dot(w, jac, c) * mask[i, c]
            C[i, c] = row
            acc += row * nominal[c]
        v = acc - ui
        viol[i] = v
        if v > worst or v != v:
            worst = v
    return n_active, dmin, worst


@kernel
def _unit_rows(
    rows: Rows,
    inactive: BoolArray,
    J: FloatArray,
    task_weight: float,
    regularization: float,
    nominal: FloatArray,
    cost: Cost,
    lo: FloatArray,
    hi: FloatArray,
) -> int:
    """Unit damper rows (inactive rows zeroed, dead ones dropped) and the cost ``H``, ``g``.

    Returns ``NO_RETREAT``, ``RETREAT`` (a bound below zero) or ``OUT_OF_REACH``: a row's demand
    cannot be met anywhere in the box ``lo <= x <= hi`` (its least ``C_i x`` over the box is
    above ``u_i``), so the problem is infeasible without solving it.
    """
    C, u, _, norm, dead = rows
    H, g = cost
    nv = C.shape[1]
    retreat = NO_RETREAT
    for i in range(C.shape[0]):
        s = 0.0
        for c in range(nv):
            if inactive[i]:
                C[i, c] = 0.0
            s += C[i, c] * C[i, c]
        nrm = math.sqrt(s)
        off = nrm < 1e-6  # n^T J_c = 0: no joint can act on the row, it demands nothing
        dead[i] = off
        if off:
            nrm = 1.0
            u[i] = math.inf
        norm[i] = nrm
        for c in range(nv):
            C[i, c] /= nrm
        u[i] /= nrm
        if u[i] < 0.0:
            best = 0.0  # the least C_i x over the box
            for c in range(nv):
                best += min(C[i, c] * lo[c], C[i, c] * hi[c])
            if best > u[i] + _REACH_TOL:
                retreat = OUT_OF_REACH
            elif retreat == NO_RETREAT:
                retreat = RETREAT
    for a in range(nv):
        for b in range(nv):
            acc = 0.0
            for k in range(J.shape[0]):
                acc += J[k, a] * J[k, b]
            H[a, b] = acc * task_weight
        H[a, a] += regularization
    for a in range(nv):
        acc = 0.0
        for b in range(nv):
            acc += H[a, b] * nominal[b]
        g[a] = -acc
    return retreat


@kernel
def _slack_problem(
    cost: Cost, rows: Rows, lo: FloatArray, hi: FloatArray, speed: float, relaxed: Relaxed
) -> None:
    """The relaxed problem in ``z = [x; s]``: cost, rows ``[C, -I] z <= u`` and box.

    Writes the ``x`` blocks of the relaxed ``H``, ``g``, ``C`` (the slack blocks are set once),
    the bounds ``u = min(rows' u, _SLACK_MAX)`` and the ``x`` box, ``speed`` of ``lo``, ``hi``
    (a bound of the wrong sign, out of a position limit, stays).
    """
    H, g = cost
    C, u = rows[0], rows[1]
    Hz, gz, Cz, uz, lz, hz = relaxed
    nv = H.shape[0]
    for a in range(nv):
        gz[a] = g[a]
        for b in range(nv):
            Hz[a, b] = H[a, b]
        lz[a] = min(lo[a] * speed, hi[a])
        hz[a] = max(hi[a] * speed, lo[a])
    for i in range(C.shape[0]):
        uz[i] = min(u[i], _SLACK_MAX)
        for c in range(nv):
            Cz[i, c] = C[i, c]


@kernel
def _shortfall(rows: Rows, x: FloatArray) -> tuple[float, float]:
    """How ``x`` falls short of the unit rows' demand ``C x <= u``, in (m/s)^2.

    Returns (sum of squared shortfalls, the same for ``x = 0``: holding still).
    """
    C, u, _, norm, _ = rows
    short2 = 0.0
    hold2 = 0.0
    for i in range(C.shape[0]):
        acc = 0.0
        for c in range(C.shape[1]):
            acc += C[i, c] * x[c]
        s = (acc - u[i]) * norm[i]
        if s > 0.0:
            short2 += s * s
        h = -u[i] * norm[i]
        if h > 0.0:
            hold2 += h * h
    return short2, hold2


@kernel
def _check(
    x: FloatArray, lo: FloatArray, hi: FloatArray, rows: Rows, out: FloatArray
) -> tuple[bool, float]:
    """``out = clip(x, lo, hi)`` when ``x`` is finite; (finite, largest row violation in m/s)."""
    C, u, viol, norm, _ = rows
    total = 0.0
    for c in range(x.shape[0]):
        total += x[c]
    if not math.isfinite(total):
        return False, math.inf
    for c in range(x.shape[0]):
        v = x[c]
        if v > hi[c]:
            v = hi[c]
        if v < lo[c]:
            v = lo[c]
        out[c] = v
    worst = -math.inf
    for i in range(C.shape[0]):
        acc = 0.0
        for c in range(C.shape[1]):
            acc += C[i, c] * out[c]
        v = (acc - u[i]) * norm[i]  # back to m/s
        viol[i] = v
        if v > worst or v != v:
            worst = v
    return True, worst


def _make_solver(
    nv: int, n_in: int, cfg: QpConfig, v_max: FloatArray, initial: proxqp.InitialGuess
) -> proxqp.dense.QP:
    """A dense proxsuite QP of ``nv`` variables, ``n_in`` rows and a box, built once."""
    solver = proxqp.dense.QP(nv, 0, n_in, True, proxqp.dense.HessianType.Dense)
    st = solver.settings
    st.eps_abs = cfg.eps_abs
    st.eps_rel = 0.0
    st.max_iter = cfg.max_iter
    st.max_iter_in = cfg.max_iter_in
    st.verbose = False
    st.initial_guess = initial
    solver.init(
        np.eye(nv),
        np.zeros(nv),
        None,
        None,
        np.zeros((n_in, nv)),
        np.full(n_in, -np.inf),
        np.full(n_in, np.inf),
        -v_max,
        v_max,
    )
    return solver


class QpController:
    """Velocity-damper QP around the damped-IK command.

    Args:
        kin: the kinematics (for the body model's links).
        limits: joint limits.
        ik: IK parameters of the nominal command.
        period: control period T (s).
        qp: damper, cost and solver parameters.
        body: a shared :class:`BodyModel`, or the capsule configuration to build one.
        box: the velocity box's acceleration fraction.

    Raises:
        ConfigError: the damper violates the discrete-time condition ``xi T/(d_i - d_s) < 1``.

    Attributes:
        nominal: (7,) the ``none`` command of the last cycle (rad/s).
        solves: QP solves so far; relaxations: cycles whose demanded retreat was out of
            reach (relaxed problem, else hold); out_of_reach: those of them in which a row's
            demand was beyond the whole box, so the hard problem was not solved; fallbacks:
            cycles that ended in a stop.
        last_error: the last solver failure (status and detail), or None.

    """

    name = "qp"

    _WARM = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
    _COLD = proxqp.InitialGuess.NO_INITIAL_GUESS

    def __init__(
        self,
        kin: Kinematics,
        limits: JointLimits,
        ik: IkConfig,
        period: float,
        qp: QpConfig | None = None,
        body: BodyModel | BodyConfig | None = None,
        *,
        box: JointBoxConfig | None = None,
    ) -> None:
        cfg = qp or QpConfig()
        ratio = cfg.xi * period / (cfg.d_influence - cfg.d_safe)
        if not ratio < 1.0:
            raise ConfigError(
                None,
                "qp.xi",
                f"xi T / (d_i - d_s) = {ratio:.3g} must be below 1 for the discrete-time damper "
                f"(xi {cfg.xi} m/s, T {period} s, d_i {cfg.d_influence} m, d_s {cfg.d_safe} m)",
            )
        self.config = cfg
        self.ik = IkController(limits, ik, period, box=box)
        self.body = body if isinstance(body, BodyModel) else BodyModel(kin, body)
        nv = self.body.nv
        #: the floor plane's control points (None: no floor configured)
        self.floor = (
            None
            if not cfg.floor
            else FloorPoints(
                self.body,
                kin,
                cfg.floor_z,
                cfg.floor_clearance,
                cfg.d_safe - cfg.floor_clearance,
                cfg.d_influence,
                self.body.capacity - self.body.n,
            )
        )
        self._near = np.zeros(self.body.n)
        #: damper rows: one per capsule (those of fixed capsules stay inactive)
        self.n_in = self.body.n
        self._gain = cfg.xi / (cfg.d_influence - cfg.d_safe)
        # per capsule, the latched approach rate (m/s, <= 0) and this cycle's effective one
        self._held = np.zeros(self.n_in)
        self._eff = np.zeros(self.n_in)
        self._headway_gain = self._gain * cfg.headway
        self._rate_decay = math.exp(-period / cfg.rate_hold_s) if cfg.rate_hold_s > 0 else 0.0
        self._fixed_inf = np.where(self.body.movable, 0.0, np.inf)
        self._C = np.zeros((self.n_in, nv))
        self._u = np.zeros(self.n_in)
        self._viol = np.zeros(self.n_in)
        self._norm = np.ones(self.n_in)
        self._inactive = np.zeros(self.n_in, dtype=bool)
        self._dead = np.zeros(self.n_in, dtype=bool)
        self._H = np.zeros((nv, nv))
        self._g = np.zeros(nv)
        self.nominal = np.zeros(nv)
        v_max = self.ik.box.v_max
        self._solver = _make_solver(nv, self.n_in, cfg, v_max, self._WARM)
        self._warm = True
        self._budget = cfg.iteration_budget  # Newton steps left in this cycle
        self._eps_primal_inf = float(self._solver.settings.eps_primal_inf)
        # the relaxed problem, for when the dampers demand a retreat out of reach: one slack
        # per row, z = [x; s], rows [C, -I] z <= u, s >= 0, cost + RELAX_WEIGHT/2 |s|^2: the
        # retreat comes as close to the demand as the box allows (least squares over rows)
        nz = nv + self.n_in
        self._Hz = np.zeros((nz, nz))
        self._Hz[nv:, nv:] = np.eye(self.n_in) * RELAX_WEIGHT
        self._gz = np.zeros(nz)
        self._Cz = np.zeros((self.n_in, nz))
        self._Cz[:, nv:] = -np.eye(self.n_in)
        self._uz = np.zeros(self.n_in)
        self._lz = np.concatenate([-v_max, np.zeros(self.n_in)])
        self._hz = np.concatenate([v_max, np.full(self.n_in, _SLACK_MAX)])
        self._relax = _make_solver(nz, self.n_in, cfg, self._hz, self._COLD)
        # the kernels' structures over these buffers (views, built once)
        self._params = fields(
            DamperParams(
                cfg.d_influence,
                cfg.d_safe,
                self._gain,
                self._rate_decay,
                cfg.rate_floor,
                cfg.rate_floor_close,
                self._headway_gain,
            )
        )
        self._state = fields(DamperState(self._fixed_inf, self._held, self._eff, self._inactive))
        self._rows_of = fields(Rows(self._C, self._u, self._viol, self._norm, self._dead))
        self._cost = fields(Cost(self._H, self._g))
        self._relaxed = fields(Relaxed(self._Hz, self._gz, self._Cz, self._uz, self._lz, self._hz))
        # warm from the last cycle's relaxed solution (a few iterations when it fits), capped
        # so that a misleading one costs little, then cold: the cycle's solver work is bounded
        self._relax_attempts = (
            (self._WARM, max(1, cfg.max_iter // 2)),
            (self._COLD, cfg.max_iter),
        )
        # the relaxed problem was solved last cycle (its warm start) / this cycle
        self._relax_last = False
        self._relax_now = False
        self.solves = 0
        self.relaxations = 0
        self.out_of_reach = 0
        self.fallbacks = 0
        self.min_distance: float | None = None
        self.active_constraints = 0
        self.last_error: SolverError | None = None
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load from the cache) the kernels before the first cycle."""
        nv = self.body.nv
        x = np.zeros(nv)
        self._rows(self.body.soft, x)
        for m in (3, 6):
            J = np.zeros((6, nv))[:m]
            _unit_rows(self._rows_of, self._inactive, J, 1.0, 1.0, x, self._cost, x, x)
        _check(x, x, x, self._rows_of, x)
        _shortfall(self._rows_of, x)
        _slack_problem(self._cost, self._rows_of, x, x, 1.0, self._relaxed)
        self._C[:] = 0.0
        self._u[:] = 0.0
        self._viol[:] = 0.0
        self._norm[:] = 1.0
        self._inactive[:] = False
        self._held[:] = 0.0
        self._eff[:] = 0.0
        self._dead[:] = False
        self._H[:] = 0.0
        self._g[:] = 0.0

    def _rows(self, soft: SoftProximity, nominal: FloatArray) -> tuple[int, float, float]:
        """The damper rows and bounds of this cycle (:func:`_dampers`) around ``nominal``."""
        body = self.body
        return _dampers(
            soft.arrays,  # distance +inf for capsules fixed to the base or beyond d_i
            body.joint_jacobians,
            body.column_mask,
            nominal,
            self._params,
            self._state,
            self._rows_of,
        )

    def compute(
        self,
        kin: Kinematics,
        q: FloatArray,
        dq: FloatArray,
        task: TaskRef,
        cloud: ObstacleCloud,
        out: FloatArray,
    ) -> ControlStatus:
        """Write the avoiding joint velocity (rad/s) into ``out``; see :class:`Controller`."""
        nominal = self.nominal
        self._relax_last, self._relax_now = self._relax_now, False
        if self.ik.compute(kin, q, dq, task, cloud, nominal) is not ControlStatus.OK:
            return self._stop(out, SolverError("nominal IK failed", "non-finite task twist"))
        self.active_constraints = 0
        body, cfg = self.body, self.config
        perceived = cloud
        if self.floor is not None:
            body.update(kin)
            cloud = self.floor.apply(perceived)
        N = cloud.n
        if N == 0:
            self.min_distance = None
            self._held[:] = 0.0  # no points, no obstacle to remember a speed of
            out[:] = nominal
            return ControlStatus.OK
        body.update(kin)  # a no-op if done above
        # velocities all zero give rate 0, as None would
        soft = body.soft_closest(
            cloud.points[:N], cfg.smoothing, cloud.velocities[:N], cfg.d_influence
        )
        n_active, dmin, worst = self._rows(soft, nominal)
        self.active_constraints = n_active
        if cloud is not perceived:  # the telemetry's distance is to perceived points only
            dmin = self._perceived_min(perceived)
        self.min_distance = dmin if dmin < np.inf else None
        if n_active == 0 or not worst > 0.0:
            out[:] = nominal
            return ControlStatus.OK
        return self._solve(out)

    def _perceived_min(self, perceived: ObstacleCloud) -> float:
        """Smallest distance (m) of a movable capsule to a perceived point; inf if none."""
        if perceived.n == 0:
            return math.inf
        near = self.body.nearest(perceived.points[: perceived.n], self._near)
        return float(np.min(near[self.body.movable]))

    def _solve(self, out: FloatArray) -> ControlStatus:
        """Solve the QP (rows and bounds already in ``_C``, ``_u``); write ``out``."""
        cfg, C, u, H = self.config, self._C, self._u, self._H
        self._budget = cfg.iteration_budget
        # unit rows (an equivalent problem, better conditioned); a row no joint can act on
        # (n^T J_c = 0) can demand nothing and is dropped
        box = self.ik.box
        reach = _unit_rows(
            self._rows_of,
            self._inactive,
            self.ik.jacobian,
            cfg.task_weight,
            cfg.regularization,
            self.nominal,
            self._cost,
            box.lo,
            box.hi,
        )
        solver = self._solver
        # the initial guess is set before update(): proxsuite drops the previous result when
        # it updates under NO_INITIAL_GUESS, and a warm start would then start from nothing
        warm = self._warm
        solver.settings.initial_guess = self._WARM if warm else self._COLD
        solver.update(H=H, g=self._g, C=C, u=u, l_box=box.lo, u_box=box.hi)
        if reach == OUT_OF_REACH:
            # a row's demand is beyond the whole box: the hard problem is infeasible, and
            # finding that out by solving costs the solver its whole cap
            self.out_of_reach += 1
            self._warm = False
        else:
            if self._run(out):
                return ControlStatus.OK
            infeasible = solver.results.info.status == _INFEASIBLE
            # a failed warm start is retried cold, unless it found the retreat out of reach:
            # then the relaxed problem answers either way (a cold retry can take 50 iterations)
            if warm and not (reach == RETREAT and infeasible) and self._run(out):
                return ControlStatus.OK
        if reach != NO_RETREAT:
            # the demanded retreat is out of reach (an obstacle faster than the arm can give
            # way within its joint box): come as close to it as half the box allows, else hold
            self.relaxations += 1
            if self._solve_relaxed(out):
                return ControlStatus.OK
            # hold instead of retreat: qdot = 0 is now strictly feasible, so the solver's
            # infeasibility test (prone to false alarms on these degenerate problems) is off
            np.maximum(u, RELAX_FLOOR, out=u)
            solver.update(u=u)
            st = solver.settings
            st.eps_primal_inf = 1e-12
            ok = self._run(out)
            st.eps_primal_inf = self._eps_primal_inf
            if ok:
                return ControlStatus.OK
        if self._budget < cfg.max_iter_in:
            return self._stop(
                out,
                SolverError(
                    "ITERATION_BUDGET_SPENT",
                    f"{cfg.iteration_budget - self._budget} Newton steps this cycle "
                    f"(budget {cfg.iteration_budget}), {self.active_constraints} damper rows",
                ),
            )
        info = solver.results.info
        return self._stop(
            out,
            SolverError(
                str(info.status.name),
                f"{info.iter} iterations, primal residual {info.pri_res:.3g}, "
                f"{self.active_constraints} damper rows",
            ),
        )

    def _solve_relaxed(self, out: FloatArray) -> bool:
        """The relaxed problem (:func:`_slack_problem`); ``out`` = its joint velocities.

        Warm-started from the last cycle's relaxed solution when there was one.
        """
        nv = self.body.nv
        box = self.ik.box
        lz, hz = self._lz, self._hz
        _slack_problem(self._cost, self._rows_of, box.lo, box.hi, RELAX_SPEED, self._relaxed)
        relax = self._relax
        st = relax.settings
        attempts = self._relax_attempts if self._relax_last else self._relax_attempts[1:]
        st.initial_guess = attempts[0][0]  # before update(), as in _solve
        relax.update(H=self._Hz, g=self._gz, C=self._Cz, u=self._uz, l_box=lz, u_box=hz)
        self._relax_now = False
        for initial, cap in attempts:
            st.initial_guess = initial
            if self._budgeted_solve(relax, st, cap):
                self._relax_now = True
                break
        else:
            return False
        finite, _ = _check(relax.results.x[:nv], lz[:nv], hz[:nv], self._rows_of, out)
        if not finite:
            self._relax_now = False
            return False
        # accepted only if it falls short of the demand by less than holding still would
        short2, hold2 = _shortfall(self._rows_of, out)
        if not short2 < hold2:
            return False
        self._warm = False  # the main problem's duals do not fit the next cycle
        return True

    def _budgeted_solve(self, solver: proxqp.dense.QP, st: proxqp.Settings, cap: int) -> bool:
        """Solve with at most ``cap`` outer iterations and what is left of the cycle's budget.

        Returns whether it solved; a spent budget returns False without solving.
        """
        inner = self.config.max_iter_in
        outer = min(cap, self._budget // inner)
        if outer < 1:
            return False
        st.max_iter = outer
        self.solves += 1
        solver.solve()
        info = solver.results.info
        self._budget -= int(info.iter)
        return bool(info.status == _SOLVED)

    def _run(self, out: FloatArray) -> bool:
        """Solve, warm-started unless the previous solve failed (its duals would mislead)."""
        st = self._solver.settings
        st.initial_guess = self._WARM if self._warm else self._COLD
        self._warm = self._budgeted_solve(self._solver, st, self.config.max_iter) and (
            self._accept(out)
        )
        return self._warm

    def _accept(self, out: FloatArray) -> bool:
        """Copy a usable solution into ``out`` (solved already): finite and within the rows."""
        res = self._solver.results
        box = self.ik.box
        finite, worst = _check(res.x, box.lo, box.hi, self._rows_of, out)
        return finite and not worst > self.config.row_tolerance

    def _stop(self, out: FloatArray, err: SolverError) -> ControlStatus:
        out[:] = 0.0
        self.fallbacks += 1
        self.last_error = err
        return ControlStatus.FALLBACK_STOP
