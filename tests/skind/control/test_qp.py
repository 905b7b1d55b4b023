"""Controller ``qp``: equals ``none`` without obstacles, respects every bound on random inputs."""

from __future__ import annotations

import numpy as np
import pytest

from hal.types import FloatArray
from skind.config import IkConfig, JointBoxConfig, JointLimits, QpConfig
from skind.control.base import ControlStatus
from skind.control.ik import IkController
from skind.control.qp import CLOSE_BAND, RELAX_FLOOR, QpController
from skind.control.task import TaskRef
from skind.errors import ConfigError
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics
from skind.types import ObstacleCloud
from tests.support import PERIOD, random_q, sphere_points


def random_task(rng: np.random.Generator) -> TaskRef:
    xdot = np.r_[rng.uniform(-0.25, 0.25, 3), rng.uniform(-0.5, 0.5, 3)]
    return TaskRef(xdot, bool(rng.random() < 0.5))


def near_arm_cloud(
    rng: np.random.Generator,
    body: BodyModel,
    n: int = 162,
    self_filter: bool = True,
    min_distance: float | None = None,
) -> FloatArray:
    """Points scattered around the capsules, many inside the safety distance.

    With ``self_filter`` the points inside a capsule are dropped, as the skin's self-filter
    does; without it some lie inside the body (a worst case the controller must survive).
    With ``min_distance`` (m) only points at least that far from every capsule are kept.
    """
    caps = rng.integers(1, body.n, n)
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    along = rng.uniform(-1.0, 1.0, n) * body.half_length[caps]
    dist = body.radius[caps] + rng.uniform(-0.02, 0.35, n)
    pts = body.center[caps] + along[:, None] * body.axis[caps] + dist[:, None] * dirs
    if self_filter:
        pts = pts[~body.points_inside(pts)]
    if min_distance is not None:
        pts = pts[body.distances(pts)[body.movable].min(axis=0) >= min_distance]
    return np.asarray(pts)


def damper_rows(
    body: BodyModel, cloud: ObstacleCloud, cfg: QpConfig
) -> tuple[FloatArray, FloatArray]:
    """The damper rows and bounds of the active capsules of a first cycle (no held rate yet)."""
    pts, vel = cloud.points[: cloud.n], cloud.velocities[: cloud.n]
    soft = body.soft_closest(pts, cfg.smoothing, vel)
    rows = np.zeros((body.n, 7))
    body.jacobian_rows(soft.wrench, body.column_mask, rows)
    gain = cfg.xi / (cfg.d_influence - cfg.d_safe)
    # first cycle: the held rate is the latched estimate (approaches faster than the floor)
    rate = np.minimum(soft.rate, 0.0)
    close = soft.distance < cfg.d_safe - CLOSE_BAND
    held = np.where(
        soft.rate < -np.where(close, cfg.rate_floor_close, cfg.rate_floor), soft.rate, 0.0
    )
    rhs = gain * (soft.distance - cfg.d_safe) + rate + gain * cfg.headway * held
    keep = body.movable & (soft.distance < cfg.d_influence)
    keep &= np.linalg.norm(rows, axis=1) >= 1e-6  # no joint can act on it: the QP drops it
    return rows[keep], rhs[keep]


def test_without_obstacles_qp_equals_none(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    # no floor either (random poses bring links near it; the floor has its own tests)
    qp = QpController(kin, limits, ik_config, PERIOD, QpConfig(floor=False))
    ik = IkController(limits, ik_config, PERIOD)
    rng = np.random.default_rng(20)
    a, b = np.zeros(7), np.zeros(7)
    empty = ObstacleCloud(8)
    far = ObstacleCloud(8)
    far.set_points(np.array([[3.0, 3.0, 3.0], [-3.0, 2.0, 0.5]]))
    for _ in range(50):
        q = random_q(rng, limits, inset=0.0)
        kin.update(q)
        task = random_task(rng)
        assert ik.compute(kin, q, np.zeros(7), task, empty, a) is ControlStatus.OK
        for cloud in (empty, far):
            assert qp.compute(kin, q, np.zeros(7), task, cloud, b) is ControlStatus.OK
            np.testing.assert_allclose(b, a, atol=1e-12)
    assert qp.solves == 0


def test_non_binding_dampers_leave_the_command_unchanged(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """An obstacle within d_i the nominal motion is not approaching: still the ``none`` command."""
    qp = QpController(kin, limits, ik_config, PERIOD)
    ik = IkController(limits, ik_config, PERIOD)
    q = np.array(kin.q)
    p, _ = kin.tool_pose()
    cloud = ObstacleCloud(200)
    cloud.set_points(sphere_points(p + np.array([0.0, 0.0, -0.2]), 0.03))
    task = TaskRef(np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0]), False)  # moving away, upward
    a, b = np.zeros(7), np.zeros(7)
    ik.compute(kin, q, np.zeros(7), task, cloud, a)
    assert qp.compute(kin, q, np.zeros(7), task, cloud, b) is ControlStatus.OK
    assert qp.active_constraints > 0 and qp.min_distance is not None
    np.testing.assert_allclose(b, a, atol=1e-12)


def test_solution_is_the_optimum_of_the_stated_qp(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """The proxsuite result matches an independent solve of the same problem (scipy SLSQP)."""
    optimize = pytest.importorskip("scipy.optimize")
    cfg = QpConfig()
    qp = QpController(kin, limits, ik_config, PERIOD, cfg)
    p, _ = kin.tool_pose()
    cloud = ObstacleCloud(200)
    cloud.set_points(sphere_points(p + np.array([0.12, 0.05, -0.05]), 0.04))
    task = TaskRef(np.array([0.25, 0.1, -0.1, 0.0, 0.0, 0.0]), False)
    q = np.array(kin.q)
    out = np.zeros(7)
    assert qp.compute(kin, q, np.zeros(7), task, cloud, out) is ControlStatus.OK
    assert qp.solves >= 1
    G, h = damper_rows(qp.body, cloud, cfg)
    J = qp.ik.jacobian
    H = cfg.task_weight * J.T @ J + cfg.regularization * np.eye(7)
    x0 = qp.nominal.copy()
    assert (G @ x0 - h).max() > 1e-3  # the nominal command really violates a damper
    res = optimize.minimize(
        lambda x: 0.5 * (x - x0) @ H @ (x - x0),
        np.zeros(7),
        jac=lambda x: H @ (x - x0),
        constraints=[{"type": "ineq", "fun": lambda x: h - G @ x, "jac": lambda x: -G}],
        bounds=list(zip(qp.ik.box.lo, qp.ik.box.hi, strict=True)),
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500},
    )
    assert res.success
    np.testing.assert_allclose(out, res.x, atol=1e-4)
    assert (G @ out - h).max() <= 1e-6


@pytest.mark.parametrize(
    ("self_filter", "min_distance"), [(True, None), (False, None), (True, 0.055)]
)
def test_random_inputs_never_nan_and_respect_every_bound(
    kin: Kinematics,
    limits: JointLimits,
    ik_config: IkConfig,
    self_filter: bool,
    min_distance: float | None,
) -> None:
    """Random q, task and clouds near the arm (inside d_s, or even inside the body).

    Each cycle is an unrelated cloud, so no approach rate is held across them (rate_hold_s 0):
    the rows are then exactly those of :func:`damper_rows`. Every solve starts cold on these
    degenerate clouds and may take hundreds of Newton steps: the per-cycle budget is lifted
    here so that the math, not the budget, is tested (the budget has its own test).
    """
    # the cloud's rows only: no floor points (random poses bring links near the floor)
    cfg = QpConfig(rate_hold_s=0.0, iteration_budget=100_000, floor=False)
    qp = QpController(kin, limits, ik_config, PERIOD, cfg)
    rng = np.random.default_rng(21)
    cloud = ObstacleCloud(256)
    out = np.zeros(7)
    solved = 0
    for _ in range(150):
        q = random_q(rng, limits, inset=0.0)
        kin.update(q)
        qp.body.update(kin)
        pts = near_arm_cloud(rng, qp.body, self_filter=self_filter, min_distance=min_distance)
        moving = min_distance is None and rng.random() < 0.3
        vel = rng.normal(0.0, 0.2, pts.shape) if moving else None
        cloud.set_points(pts, vel)
        task = random_task(rng)
        before, relaxed = qp.solves, qp.relaxations
        status = qp.compute(kin, q, np.zeros(7), task, cloud, out)
        solved += qp.solves > before
        assert np.isfinite(out).all()
        if status is ControlStatus.FALLBACK_STOP:
            assert np.all(out == 0.0)
            continue
        box = qp.ik.box
        assert np.all(out >= box.lo - 1e-12) and np.all(out <= box.hi + 1e-12)
        G, h = damper_rows(qp.body, cloud, cfg)
        if qp.relaxations > relaxed:
            # the demand was out of reach: either the rows softened by slacks, falling short
            # by less than holding still would, or held (bounds raised to the floor)
            short = np.maximum(G @ out - h, 0.0)
            held = np.maximum(h, RELAX_FLOOR * np.linalg.norm(G, axis=1))
            still = np.maximum(-h, 0.0)
            assert (G @ out - held).max(initial=0.0) <= cfg.row_tolerance or (
                short @ short < still @ still + 1e-9
            )
            continue
        assert (G @ out - h).max(initial=0.0) <= cfg.row_tolerance
    assert solved > 50  # the solver path was exercised
    assert qp.fallbacks == 0
    if min_distance is not None:  # static, all outside d_s: q = 0 is feasible, no relaxing
        assert qp.relaxations == 0


def test_inside_the_safety_distance_the_arm_moves_away(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    cfg = QpConfig()
    qp = QpController(kin, limits, ik_config, PERIOD, cfg)
    q = np.array(kin.q)
    qp.body.update(kin)
    i = qp.body.links.index("panda_link4")
    side = np.cross(qp.body.axis[i], [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    point = qp.body.center[i] + side * (qp.body.radius[i] + 0.02)  # d = 2 cm < d_s
    cloud = ObstacleCloud(4)
    cloud.set_points(point[None])
    out = np.zeros(7)
    assert qp.compute(kin, q, np.zeros(7), TaskRef(), cloud, out) is ControlStatus.OK
    prox = qp.body.closest(point[None], 1)
    speed = (
        prox.normal[i, 0] @ kin.point_jacobian(kin.frame_id("panda_link4"), prox.point[i, 0]) @ out
    )
    expected = cfg.xi * (0.02 - cfg.d_safe) / (cfg.d_influence - cfg.d_safe)
    assert speed <= expected + 1e-6 and speed < 0.0
    assert qp.solves == 1 and qp.relaxations == 0 and qp.out_of_reach == 0  # the hard problem


def test_an_approaching_obstacle_pushes_the_arm_away(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """With the obstacle's velocity the damper demands retreat even outside d_s."""
    cfg = QpConfig()
    qp = QpController(kin, limits, ik_config, PERIOD, cfg)
    q = np.array(kin.q)
    p, _ = kin.tool_pose()
    point = p + np.array([0.15, 0.0, 0.0])
    cloud = ObstacleCloud(4)
    cloud.set_points(point[None], np.array([[-0.5, 0.0, 0.0]]))  # coming at 0.5 m/s
    out = np.zeros(7)
    assert qp.compute(kin, q, np.zeros(7), TaskRef(), cloud, out) is ControlStatus.OK
    J = kin.tool_jacobian()[:3]
    assert (J @ out)[0] < -0.05


def test_infeasible_retreat_is_relaxed_then_never_wild(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """A box that allows almost no motion cannot retreat: hold (relax), or stop; never NaN."""
    qp = QpController(kin, limits, ik_config, PERIOD, box=JointBoxConfig(accel_fraction=1e-9))
    q = np.array(limits.q_max) - 1e-9  # every joint at its upper limit: hi = 0
    q[3] = limits.q_max[3] - 1e-9
    kin.update(q)
    qp.body.update(kin)
    pts = near_arm_cloud(np.random.default_rng(22), qp.body)
    cloud = ObstacleCloud(256)
    cloud.set_points(pts)
    out = np.full(7, 9.0)
    status = qp.compute(kin, q, np.zeros(7), TaskRef(np.array([0.2, 0, 0, 0, 0, 0])), cloud, out)
    assert np.isfinite(out).all()
    box = qp.ik.box
    assert np.all(out >= box.lo - 1e-12) and np.all(out <= box.hi + 1e-12)
    assert np.abs(out).max() < 1e-3
    assert status is ControlStatus.OK or (qp.fallbacks == 1 and np.all(out == 0.0))


def test_failed_solve_stops_and_is_counted(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    qp = QpController(kin, limits, ik_config, PERIOD, QpConfig(max_iter=1, eps_abs=1e-14))
    p, _ = kin.tool_pose()
    cloud = ObstacleCloud(200)
    cloud.set_points(sphere_points(p + np.array([0.12, 0.05, -0.05]), 0.04))
    out = np.full(7, 1.0)
    task = TaskRef(np.array([0.25, 0.1, -0.1, 0.0, 0.0, 0.0]), False)
    status = qp.compute(kin, np.array(kin.q), np.zeros(7), task, cloud, out)
    assert status is ControlStatus.FALLBACK_STOP
    assert qp.fallbacks == 1 and np.all(out == 0.0)
    assert qp.last_error is not None and "MAX_ITER" in qp.last_error.status


def test_discrete_time_damper_condition_is_checked(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    with pytest.raises(ConfigError, match=r"qp\.xi.*must be below 1"):
        QpController(kin, limits, ik_config, 0.3, QpConfig(xi=1.0))


def test_safety_distance_must_be_inside_the_influence_distance() -> None:
    with pytest.raises(ValueError, match=r"d_safe 0\.4 m must be below d_influence 0\.3 m"):
        QpConfig(d_safe=0.4, d_influence=0.3)


def _approach_speed(kin: Kinematics, qp: QpController, point: FloatArray, out: FloatArray) -> float:
    """Speed (m/s) of the hand capsule's closest point towards ``point`` under ``out``."""
    i = qp.body.links.index("panda_hand")
    prox = qp.body.closest(point[None], 1)
    J = kin.point_jacobian(kin.frame_id("panda_hand"), prox.point[i, 0])
    return float(prox.normal[i, 0] @ J @ out)


def test_headway_makes_an_approaching_obstacle_push_harder(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """The damper row's bound is gain (d - d_s) + (1 + gain h) rate for an approach rate < 0."""
    q = np.array(kin.q)
    p, _ = kin.tool_pose()
    point = p + np.array([0.0, 0.0, -0.16])  # below the fingertips
    v = np.array([[0.0, 0.0, 0.5]])  # coming up at 0.5 m/s
    speeds = {}
    for h in (0.0, 0.06):
        cfg = QpConfig(headway=h)
        qp = QpController(kin, limits, ik_config, PERIOD, cfg)
        cloud = ObstacleCloud(4)
        cloud.set_points(point[None], v)
        out = np.zeros(7)
        assert qp.compute(kin, q, np.zeros(7), TaskRef(), cloud, out) is ControlStatus.OK
        i = qp.body.links.index("panda_hand")
        d, rate = qp.body.soft.distance[i], qp.body.soft.rate[i]
        gain = cfg.xi / (cfg.d_influence - cfg.d_safe)
        bound = gain * (d - cfg.d_safe) + (1.0 + gain * h) * rate
        speeds[h] = _approach_speed(kin, qp, point, out)
        assert rate < -0.4
        assert speeds[h] <= bound + 1e-4
    assert speeds[0.06] < speeds[0.0] - 0.05  # faster retreat with the headway


def test_the_approach_rate_is_held_over_gaps_in_the_estimate(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """A point that loses its velocity (a new or remembered reading) keeps the approach rate
    for a while, decaying with rate_hold_s; with rate_hold_s = 0 it is dropped at once."""
    q = np.array(kin.q)
    p, _ = kin.tool_pose()
    point = p + np.array([0.0, 0.0, -0.16])
    moving = np.array([[0.0, 0.0, 0.5]])
    still = np.zeros((1, 3))
    retreat = {}
    for hold in (0.0, 0.3):
        qp = QpController(kin, limits, ik_config, PERIOD, QpConfig(rate_hold_s=hold))
        cloud = ObstacleCloud(4)
        out = np.zeros(7)
        cloud.set_points(point[None], moving)
        qp.compute(kin, q, np.zeros(7), TaskRef(), cloud, out)
        first = _approach_speed(kin, qp, point, out)
        cloud.set_points(point[None], still)  # the estimate drops out
        qp.compute(kin, q, np.zeros(7), TaskRef(), cloud, out)
        retreat[hold] = _approach_speed(kin, qp, point, out)
        assert first < -0.1
        if hold:
            assert retreat[hold] == pytest.approx(first, abs=0.01)  # held (one period's decay)
            for _ in range(int(3 * hold / PERIOD)):  # three time constants later: faded
                qp.compute(kin, q, np.zeros(7), TaskRef(), cloud, out)
            assert _approach_speed(kin, qp, point, out) >= -1e-4  # 16 cm: no retreat needed
    assert retreat[0.0] >= -1e-4  # at once: a still point at 16 cm demands no retreat


def test_slower_approaches_are_held_once_deep_inside_the_safety_distance(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """A point approaching at 0.2 m/s (between rate_floor_close and rate_floor): its rate is
    held only when the capsule is more than CLOSE_BAND inside d_safe."""
    cfg = QpConfig()
    assert cfg.rate_floor_close < 0.2 < cfg.rate_floor
    q = np.array(kin.q)
    held = {}
    for depth in (0.0, 0.025):  # the point's distance is d_safe - depth
        qp = QpController(kin, limits, ik_config, PERIOD, cfg)
        body = qp.body
        body.update(kin)
        k = body.links.index("panda_hand")
        down = np.array([0.0, 0.0, -1.0])
        # below the hand's capsule (its axis is horizontal in the ready pose), moving up
        point = body.center[k] + (body.radius[k] + cfg.d_safe - depth) * down
        cloud = ObstacleCloud(4)
        cloud.set_points(point[None], -0.2 * down[None])
        out = np.zeros(7)
        qp.compute(kin, q, np.zeros(7), TaskRef(), cloud, out)
        held[depth] = float(qp._held[k])
    assert held[0.0] == 0.0
    assert held[0.025] == pytest.approx(-0.2, abs=0.02)


def test_an_out_of_reach_retreat_comes_as_close_as_the_arm_allows(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """An obstacle faster than the arm can give way: the relaxed problem retreats within half
    the box instead of holding still."""
    qp = QpController(kin, limits, ik_config, PERIOD, QpConfig(rate_hold_s=0.0, headway=0.0))
    q = np.array(kin.q)
    p, _ = kin.tool_pose()
    point = p + np.array([0.0, 0.0, -0.12])
    cloud = ObstacleCloud(4)
    cloud.set_points(point[None], np.array([[0.0, 0.0, 5.0]]))  # coming up at 5 m/s
    out = np.zeros(7)
    assert qp.compute(kin, q, np.zeros(7), TaskRef(), cloud, out) is ControlStatus.OK
    assert qp.relaxations == 1  # the full demand was out of reach
    speed = _approach_speed(kin, qp, point, out)
    assert speed < -0.5  # retreating, not holding
    box = qp.ik.box  # within half the box
    assert np.all(out >= 0.5 * box.lo - 1e-9) and np.all(out <= 0.5 * box.hi + 1e-9)


def test_a_row_out_of_the_boxs_reach_skips_the_hard_problem(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """At 5 m/s no joint velocity in the box meets the hand's row: the hard problem is provably
    infeasible and is not solved, the relaxed one is the only solve; at 0.5 m/s the row is in
    reach and the hard problem answers."""
    p, _ = kin.tool_pose()
    point = p + np.array([0.0, 0.0, -0.12])
    q = np.array(kin.q)
    out = np.zeros(7)
    for speed, beyond in ((5.0, True), (0.5, False)):
        qp = QpController(kin, limits, ik_config, PERIOD, QpConfig(rate_hold_s=0.0, headway=0.0))
        cloud = ObstacleCloud(4)
        cloud.set_points(point[None], np.array([[0.0, 0.0, speed]]))
        assert qp.compute(kin, q, np.zeros(7), TaskRef(), cloud, out) is ControlStatus.OK
        # the test itself: the least C_i x over the box against the bound, per unit row
        C, u, box = qp._C, qp._u, qp.ik.box
        best = np.minimum(C * box.lo, C * box.hi).sum(axis=1)
        assert bool(np.any(best > u)) is beyond
        assert qp.out_of_reach == int(beyond)
        assert qp.relaxations == int(beyond) and qp.solves == 1
        assert _approach_speed(kin, qp, point, out) < -0.3  # either way the hand gives way


def _link_speed(
    kin: Kinematics, qp: QpController, link: str, point: FloatArray, out: FloatArray
) -> float:
    """Speed (m/s) of ``link``'s capsule's closest point towards ``point`` under ``out``."""
    i = qp.body.links.index(link)
    prox = qp.body.closest(point[None], 1)
    J = kin.point_jacobian(kin.frame_id(link), prox.point[i, 0])
    return float(prox.normal[i, 0] @ J @ out)


def test_a_relaxed_problem_in_consecutive_cycles_is_warm_started(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """While the demand stays out of reach, each cycle solves the relaxed problem warm from the
    last cycle's: fewer Newton steps than the cold first, the same answer."""
    qp = QpController(kin, limits, ik_config, PERIOD, QpConfig(rate_hold_s=0.0, headway=0.0))
    q = np.array(kin.q)
    p, _ = kin.tool_pose()
    point = p + np.array([0.0, 0.0, -0.12])
    cloud = ObstacleCloud(4)
    cloud.set_points(point[None], np.array([[0.0, 0.0, 5.0]]))
    out = np.zeros(7)
    steps = []
    answers = []
    for _ in range(3):
        assert qp.compute(kin, q, np.zeros(7), TaskRef(), cloud, out) is ControlStatus.OK
        steps.append(int(qp._relax.results.info.iter))
        answers.append(out.copy())
    assert qp.relaxations == 3 and qp.fallbacks == 0
    assert steps[1] < steps[0] and steps[2] < steps[0]
    np.testing.assert_allclose(answers[1], answers[0], atol=1e-4)
    assert _approach_speed(kin, qp, point, out) < -0.5


def test_a_retreat_in_reach_is_met_in_full_while_another_is_out_of_reach(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """One obstacle out of reach (5 m/s at the hand), one in reach (2 cm beside the elbow,
    still): the relaxed answer meets the elbow's demand in full, it does not trade it away."""
    cfg = QpConfig(rate_hold_s=0.0, headway=0.0)
    qp = QpController(kin, limits, ik_config, PERIOD, cfg)
    q = np.array(kin.q)
    qp.body.update(kin)
    p, _ = kin.tool_pose()
    fast = p + np.array([0.0, 0.0, -0.12])
    i = qp.body.links.index("panda_link4")
    side = np.cross(qp.body.axis[i], [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    still = qp.body.center[i] + side * (qp.body.radius[i] + 0.02)  # d = 2 cm < d_s
    cloud = ObstacleCloud(4)
    cloud.set_points(np.array([fast, still]), np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 0.0]]))
    out = np.zeros(7)
    assert qp.compute(kin, q, np.zeros(7), TaskRef(), cloud, out) is ControlStatus.OK
    assert qp.relaxations == 1
    gain = cfg.xi / (cfg.d_influence - cfg.d_safe)
    demand = gain * (0.02 - cfg.d_safe)  # m/s, < 0: move away at least this fast
    assert _link_speed(kin, qp, "panda_link4", still, out) <= demand + 2e-3
    assert _approach_speed(kin, qp, fast, out) < -0.3  # and the hand still gives way


def test_a_spent_iteration_budget_stops_and_names_the_cause(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """The cycle's Newton steps are bounded: with no room for one inner loop, no solve runs,
    the command is zero (a controlled stop) and the error says why."""
    p, _ = kin.tool_pose()
    cloud = ObstacleCloud(200)
    cloud.set_points(sphere_points(p + np.array([0.0, 0.0, -0.08]), 0.04))  # d < d_s: retreat
    task = TaskRef(np.array([0.0, 0.0, -0.25, 0.0, 0.0, 0.0]), False)  # toward it
    out = np.full(7, 1.0)
    tight = QpController(kin, limits, ik_config, PERIOD, QpConfig(iteration_budget=4))
    status = tight.compute(kin, np.array(kin.q), np.zeros(7), task, cloud, out)
    assert status is ControlStatus.FALLBACK_STOP and np.all(out == 0.0)
    assert tight.solves == 0 and tight.fallbacks == 1
    assert tight.last_error is not None and tight.last_error.status == "ITERATION_BUDGET_SPENT"
    default = QpController(kin, limits, ik_config, PERIOD, QpConfig())
    assert default.compute(kin, np.array(kin.q), np.zeros(7), task, cloud, out) is ControlStatus.OK
    assert default.solves >= 1 and default.fallbacks == 0
