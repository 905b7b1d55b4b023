"""The compiled kernels (numba) against straightforward numpy references on random inputs."""

from __future__ import annotations

import numpy as np
import pytest

from hal.jit import fields
from hal.types import FloatArray
from skind.config import IkConfig, JointLimits, QpConfig
from skind.control.base import JointVelocityBox
from skind.control.ik import LAMBDA_FLOOR, IkController
from skind.control.qp import (
    _SLACK_MAX,
    Cost,
    QpController,
    Relaxed,
    Rows,
    _shortfall,
    _slack_problem,
)
from skind.control.task import TaskRef
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics
from skind.types import ObstacleCloud
from tests.support import PERIOD, random_q


def ref_project(body: BodyModel, pts: FloatArray) -> tuple[FloatArray, FloatArray]:
    """zc (n, N) and |o - c|^2 (n, N) from the segment formula, vectorised in numpy."""
    rel = pts[None, :, :] - body.center[:, None, :]  # (n, N, 3)
    z = np.einsum("inc,ic->in", rel, body.axis)
    zc = np.clip(z, -body.half_length[:, None], body.half_length[:, None])
    diff = rel - zc[:, :, None] * body.axis[:, None, :]
    return zc, np.einsum("inc,inc->in", diff, diff)


def ref_soft(
    body: BodyModel, pts: FloatArray, vel: FloatArray | None, length: float, cutoff: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Soft minimum, nearest distance, wrench and rate of every capsule, in numpy."""
    zc, d2 = ref_project(body, pts)
    c = body.center[:, None, :] + zc[:, :, None] * body.axis[:, None, :]  # (n, N, 3)
    r = np.sqrt(np.maximum(d2, 1e-18))
    n_o = (pts[None] - c) / r[:, :, None]
    rmin = r.min(axis=1)
    near = rmin - body.radius
    e = np.exp(-(r - rmin[:, None]) / length)
    w = e / e.sum(axis=1, keepdims=True)
    soft = near - length * np.log(e.sum(axis=1))
    wrench = np.concatenate(
        [np.einsum("in,inc->ic", w, n_o), np.einsum("in,inc->ic", w, np.cross(c, n_o))], axis=1
    )
    rate = np.zeros(body.n) if vel is None else np.einsum("in,inc,nc->i", w, n_o, vel)
    skip = ~body.movable | ~(near < cutoff + length * np.log(len(pts)))
    soft[skip] = np.inf
    wrench[skip] = 0.0
    rate[skip] = 0.0
    return soft, near, wrench, rate


def random_cloud(rng: np.random.Generator, body: BodyModel, n: int) -> FloatArray:
    """Points around random capsules at mixed scales (some inside, some far)."""
    caps = rng.integers(0, body.n, n)
    scale = rng.choice([0.01, 0.05, 0.2, 0.6], size=(n, 1))
    return np.asarray(body.center[caps] + scale * rng.normal(size=(n, 3)))


@pytest.fixture()
def body(kin: Kinematics) -> BodyModel:
    return BodyModel(kin)


def test_projection_queries_match_numpy(
    kin: Kinematics, limits: JointLimits, body: BodyModel
) -> None:
    rng = np.random.default_rng(30)
    for _ in range(20):
        kin.update(random_q(rng, limits, inset=0.0))
        body.update(kin)
        n_pts = int(rng.integers(1, 300))
        pts = random_cloud(rng, body, n_pts)
        zc_ref, d2_ref = ref_project(body, pts)
        zc, d2 = body.project(pts)
        np.testing.assert_allclose(zc, zc_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(d2, d2_ref, rtol=0, atol=1e-12)
        assert np.all(d2 >= 0.0)
        feat = body.feature_rows(n_pts)
        np.testing.assert_array_equal(feat[:3], pts.T)
        assert np.all(feat[3] == 1.0)
        np.testing.assert_allclose(feat[4], (pts**2).sum(axis=1), rtol=1e-15)
        dist_ref = np.sqrt(d2_ref) - body.radius[:, None]
        np.testing.assert_allclose(body.distances(pts), dist_ref, rtol=0, atol=1e-12)
        near = np.zeros(body.n)
        body.nearest(pts, near)
        np.testing.assert_allclose(near, dist_ref.min(axis=1), rtol=0, atol=1e-12)
        margin = float(rng.uniform(0.0, 0.02))
        inside_ref = (dist_ref <= margin).any(axis=0)
        # points within rounding of a surface may go either way
        edge = (np.abs(dist_ref - margin) < 1e-9).any(axis=0)
        inside = body.points_inside(pts, margin)
        assert inside.dtype == bool and inside.shape == (n_pts,)
        np.testing.assert_array_equal(inside[~edge], inside_ref[~edge])
        np.testing.assert_allclose(body.last_projection[1], d2_ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_closest_matches_numpy(
    kin: Kinematics, limits: JointLimits, body: BodyModel, k: int
) -> None:
    rng = np.random.default_rng(31 + k)
    for _ in range(10):
        kin.update(random_q(rng, limits, inset=0.0))
        body.update(kin)
        n_pts = int(rng.integers(k, 200))
        pts = random_cloud(rng, body, n_pts)
        zc_ref, d2_ref = ref_project(body, pts)
        prox = body.closest(pts, k)
        order = np.argsort(d2_ref, axis=1, kind="stable")[:, :k]
        np.testing.assert_array_equal(prox.index, order)
        assert prox.valid.all()
        rows = np.arange(body.n)[:, None]
        r = np.sqrt(d2_ref[rows, order])
        np.testing.assert_allclose(prox.distance, r - body.radius[:, None], rtol=0, atol=1e-12)
        c = body.center[:, None] + zc_ref[rows, order][:, :, None] * body.axis[:, None]
        np.testing.assert_allclose(prox.point, c, rtol=0, atol=1e-12)
        np.testing.assert_allclose(prox.normal, (pts[order] - c) / r[:, :, None], rtol=0, atol=1e-9)
        # the picked points but the last are marked +inf in the projection, the rest kept
        d2 = body.last_projection[1]
        marked = np.zeros_like(d2, dtype=bool)
        marked[rows, order[:, : k - 1]] = True
        assert np.all(np.isinf(d2[marked]))
        np.testing.assert_allclose(d2[~marked], d2_ref[~marked], rtol=0, atol=1e-12)


def test_soft_closest_matches_numpy(kin: Kinematics, limits: JointLimits, body: BodyModel) -> None:
    rng = np.random.default_rng(35)
    for trial in range(30):
        kin.update(random_q(rng, limits, inset=0.0))
        body.update(kin)
        n_pts = int(rng.integers(1, 200))
        pts = random_cloud(rng, body, n_pts)
        vel = rng.normal(0.0, 0.3, pts.shape) if trial % 2 else None
        length = float(rng.choice([0.001, 0.003, 0.01, 0.05]))
        cutoff = float(rng.choice([np.inf, 0.3, 0.05]))
        ref = ref_soft(body, pts, vel, length, cutoff)
        soft = body.soft_closest(pts, length, vel, cutoff)
        for got, want in zip(
            (soft.distance, soft.nearest, soft.wrench, soft.rate), ref, strict=True
        ):
            assert np.array_equal(np.isinf(got), np.isinf(want))
            fin = np.isfinite(want)
            # relative to 1/r of the nearest point: near the axis the normals are ill-posed
            np.testing.assert_allclose(got[fin], want[fin], rtol=1e-9, atol=1e-9)


def test_soft_closest_ignores_zero_velocities(
    kin: Kinematics, limits: JointLimits, body: BodyModel
) -> None:
    rng = np.random.default_rng(36)
    body.update(kin)
    pts = random_cloud(rng, body, 120)
    a = body.soft_closest(pts, 0.003)
    dist, wrench = a.distance.copy(), a.wrench.copy()
    b = body.soft_closest(pts, 0.003, np.zeros_like(pts))
    np.testing.assert_array_equal(b.distance, dist)
    np.testing.assert_array_equal(b.wrench, wrench)
    assert np.all(b.rate == 0.0)


def test_rows_match_numpy(kin: Kinematics, limits: JointLimits, body: BodyModel) -> None:
    rng = np.random.default_rng(37)
    for _ in range(10):
        kin.update(random_q(rng, limits))
        body.update(kin)
        wrench = rng.normal(size=(body.n, 6))
        out = np.zeros((body.n, body.nv))
        body.jacobian_rows(wrench, body.column_mask, out)
        J = np.asarray(kin.data.J)
        np.testing.assert_allclose(out, (wrench @ J) * body.column_mask, rtol=0, atol=1e-12)
        normal = rng.normal(size=(body.n, 2, 3))[:, 1]  # strided, as prox.normal[:, j]
        point = rng.normal(size=(body.n, 3))
        body.approach_rows(normal, point, body.column_mask, out)
        w = np.concatenate([normal, np.cross(point, normal)], axis=1)
        np.testing.assert_allclose(out, (w @ J) * body.column_mask, rtol=0, atol=1e-12)


def test_non_contiguous_and_float32_points_are_accepted(kin: Kinematics, body: BodyModel) -> None:
    rng = np.random.default_rng(38)
    body.update(kin)
    pts = random_cloud(rng, body, 40)
    ref = body.distances(pts).copy()
    wide = np.zeros((40, 6))
    wide[:, ::2] = pts
    np.testing.assert_allclose(body.distances(wide[:, ::2]), ref, rtol=0, atol=1e-15)
    np.testing.assert_allclose(body.distances(pts.astype(np.float32)), ref, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="capacity"):
        body.project(np.zeros((body.capacity + 1, 3)))


# -- IK, box, QP rows ------------------------------------------------------------------------


def ref_solve(J: FloatArray, xdot: FloatArray, q0: FloatArray, cfg: IkConfig) -> FloatArray:
    A = J @ J.T
    w = np.sqrt(max(np.linalg.det(A), 0.0))
    lam = cfg.damping_lambda0 * (1 - w / cfg.damping_w0) ** 2 if w < cfg.damping_w0 else 0.0
    lam += LAMBDA_FLOOR
    return np.asarray(q0 + J.T @ np.linalg.solve(A + lam * np.eye(len(J)), xdot - J @ q0))


@pytest.mark.parametrize("m", [3, 6])
def test_damped_solve_matches_numpy(m: int, ik_config: IkConfig, limits: JointLimits) -> None:
    ik = IkController(limits, ik_config, PERIOD)
    rng = np.random.default_rng(40 + m)
    out = np.zeros(7)
    for trial in range(200):
        J = rng.normal(size=(m, 7))
        if trial % 4 == 0:  # near a singularity: the damping matters
            J[-1] = J[0] * (1 + 1e-4 * rng.normal()) + 1e-4 * rng.normal(size=7)
        J *= 10.0 ** rng.uniform(-2, 0)
        xdot, q0 = rng.normal(size=m), rng.normal(size=7)
        assert ik.solve_task(J, xdot, q0, out)
        np.testing.assert_allclose(out, ref_solve(J, xdot, q0, ik_config), rtol=1e-7, atol=1e-9)
        # det(J J^T) = w^2 up to its rounding, which grows with |J J^T|^m near a singularity
        A = J @ J.T
        det_ref = max(np.linalg.det(A), 0.0)
        scale = float(np.linalg.norm(A, 2) ** m)
        assert ik.manipulability**2 == pytest.approx(det_ref, rel=1e-9, abs=1e-13 * scale)
    assert not ik.solve_task(J, np.full(m, np.nan), q0, out)


def test_singular_6x6_system_fails_like_lapack(ik_config: IkConfig, limits: JointLimits) -> None:
    ik = IkController(limits, IkConfig(damping_lambda0=0.0), PERIOD)
    J = np.zeros((6, 7))
    out = np.zeros(7)
    # J J^T = 0 and lambda = 1e-12: invertible, so it solves
    assert ik.solve_task(J, np.zeros(6), np.ones(7), out)
    np.testing.assert_array_equal(out, np.ones(7))


def ref_box(box: JointVelocityBox, q: FloatArray) -> tuple[FloatArray, FloatArray]:
    up = np.maximum(box.q_max - q, 0.0)
    down = np.maximum(q - box.q_min, 0.0)
    hi = np.minimum.reduce([up / box.period, np.sqrt(2 * box.accel * up), box.v_max])
    lo = -np.minimum.reduce([down / box.period, np.sqrt(2 * box.accel * down), box.v_max])
    return lo, hi


def test_box_matches_numpy(limits: JointLimits) -> None:
    box = JointVelocityBox(limits, PERIOD)
    rng = np.random.default_rng(45)
    lo_q, hi_q = np.array(limits.q_min), np.array(limits.q_max)
    for _ in range(200):
        q = rng.uniform(lo_q - 0.1, hi_q + 0.1)
        box.update(q)
        lo, hi = ref_box(box, q)
        np.testing.assert_allclose(box.lo, lo, rtol=1e-15, atol=0)
        np.testing.assert_allclose(box.hi, hi, rtol=1e-15, atol=0)
        v = rng.normal(size=7) * rng.choice([0.1, 1.0, 5.0])
        peak = np.max(np.abs(v) / box.v_max)
        want = np.clip(v / peak if peak > 1.0 else v, lo, hi)
        box.saturate(v)
        np.testing.assert_allclose(v, want, rtol=1e-15, atol=0)


def test_ik_compute_is_solve_then_box(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    ik = IkController(limits, ik_config, PERIOD)
    rng = np.random.default_rng(46)
    out = np.zeros(7)
    for trial in range(40):
        q = random_q(rng, limits, inset=0.0)
        kin.update(q)
        task = TaskRef(rng.normal(0, 0.3, 6), trial % 2 == 1)
        ik.compute(kin, q, np.zeros(7), task, ObstacleCloud(1), out)
        m = 6 if task.use_orientation else 3
        J = kin.tool_jacobian()[:m]
        q0 = -ik.null_gain * (q - ik.q_mid) / (7 * (ik.box.q_max - ik.box.q_min) ** 2)
        want = ref_solve(J, task.xdot[:m], q0, ik_config)
        lo, hi = ref_box(ik.box, q)
        peak = np.max(np.abs(want) / ik.box.v_max)
        want = np.clip(want / peak if peak > 1.0 else want, lo, hi)
        np.testing.assert_allclose(out, want, rtol=1e-7, atol=1e-10)


def test_qp_rows_match_numpy(kin: Kinematics, limits: JointLimits, ik_config: IkConfig) -> None:
    """The damper rows, bounds and cost the QP is built from, against numpy."""
    cfg = QpConfig(floor=False)  # the cloud's rows only (random poses come near the floor)
    qp = QpController(kin, limits, ik_config, PERIOD, cfg)
    body = qp.body
    rng = np.random.default_rng(47)
    cloud = ObstacleCloud(256)
    out = np.zeros(7)
    solved = 0
    for _ in range(80):
        q = random_q(rng, limits)
        kin.update(q)
        body.update(kin)
        pts = random_cloud(rng, body, 150)
        pts = pts[~body.points_inside(pts)]
        vel = rng.normal(0.0, 0.2, pts.shape)
        cloud.set_points(pts, vel)
        before, relaxed = qp.solves, qp.relaxations
        qp.compute(kin, q, np.zeros(7), TaskRef(rng.normal(0, 0.2, 6), False), cloud, out)
        d, near, wrench, rate = ref_soft(body, pts, vel, cfg.smoothing, cfg.d_influence)
        active = d < cfg.d_influence
        assert qp.active_constraints == int(active.sum())
        assert qp.min_distance == pytest.approx(near[body.movable].min(), abs=1e-12)
        C = (wrench @ np.asarray(kin.data.J)) * body.column_mask
        gain = cfg.xi / (cfg.d_influence - cfg.d_safe)
        u = np.where(active, (d - cfg.d_safe) * gain + rate, np.inf)
        viol = C @ qp.nominal - u
        if qp.solves == before:
            assert not viol.max() > 1e-9
            np.testing.assert_array_equal(out, qp.nominal)
            continue
        assert viol.max() > -1e-9
        solved += 1
        # the QP got unit rows: undo the normalisation and compare
        norm = np.linalg.norm(np.where(active[:, None], C, 0.0), axis=1)
        live = active & (norm >= 1e-6)
        np.testing.assert_allclose(qp._norm[live], norm[live], rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(qp._C[live] * norm[live, None], C[live], rtol=0, atol=1e-9)
        assert np.all(qp._C[~active] == 0.0) and np.all(np.isinf(qp._u[~live]))
        if qp.relaxations == relaxed:
            np.testing.assert_allclose(qp._u[live] * norm[live], u[live], rtol=0, atol=1e-9)
        J = qp.ik.jacobian
        H = cfg.task_weight * J.T @ J + cfg.regularization * np.eye(7)
        np.testing.assert_allclose(qp._H, H, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(qp._g, -H @ qp.nominal, rtol=1e-10, atol=1e-12)
    assert solved > 5


def test_relaxed_problem_matches_numpy() -> None:
    """The relaxed (slack) problem's blocks, bounds and box, and the shortfall, against numpy."""
    rng = np.random.default_rng(5)
    nv, m = 7, 10
    nz = nv + m
    for _ in range(50):
        A = rng.normal(size=(nv, nv))
        H = A @ A.T + np.eye(nv)
        g = rng.normal(size=nv)
        C = rng.normal(size=(m, nv))
        norm = np.linalg.norm(C, axis=1)
        C /= norm[:, None]
        u = rng.normal(0.0, 0.3, m)
        u[rng.random(m) < 0.3] = np.inf  # inactive rows
        lo = -rng.uniform(0.5, 2.0, nv)
        hi = rng.uniform(0.5, 2.0, nv)
        lo[0] = 0.2  # out of a position limit: a bound of the wrong sign
        Hz, gz, Cz = np.full((nz, nz), 7.0), np.full(nz, 7.0), np.full((m, nz), 7.0)
        uz, lz, hz = np.zeros(m), np.full(nz, 7.0), np.full(nz, 7.0)
        rows = Rows(C, u, np.zeros(m), norm, np.zeros(m, dtype=bool))
        relaxed = fields(Relaxed(Hz, gz, Cz, uz, lz, hz))
        _slack_problem(fields(Cost(H, g)), fields(rows), lo, hi, 0.5, relaxed)
        np.testing.assert_array_equal(Hz[:nv, :nv], H)
        np.testing.assert_array_equal(gz[:nv], g)
        np.testing.assert_array_equal(Cz[:, :nv], C)
        np.testing.assert_array_equal(uz, np.minimum(u, _SLACK_MAX))
        np.testing.assert_array_equal(lz[:nv], np.minimum(0.5 * lo, hi))
        np.testing.assert_array_equal(hz[:nv], np.maximum(0.5 * hi, lo))
        # the slack blocks are the constructor's: left as they are
        assert np.all(Hz[nv:, :] == 7.0) and np.all(Cz[:, nv:] == 7.0) and np.all(lz[nv:] == 7.0)
        x = rng.normal(0.0, 0.5, nv)
        short2, hold2 = _shortfall(fields(rows), x)
        s = np.maximum(C @ x - u, 0.0) * norm
        h = np.maximum(-u, 0.0) * norm
        assert short2 == pytest.approx(s @ s, rel=1e-12, abs=1e-15)
        assert hold2 == pytest.approx(h @ h, rel=1e-12, abs=1e-15)


# -- flacco: SNS, body bounds, end-effector repulsion ------------------------------------------


def ref_sns(
    J: FloatArray,
    xd: FloatArray,
    q_null: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    damping: float,
) -> tuple[FloatArray, float, int]:
    """Saturation in the Null Space, the plain numpy listing."""
    m, n = J.shape
    tol = 1e-9

    def parts(W: FloatArray, qn: FloatArray) -> tuple[FloatArray, FloatArray]:
        JW = J * W
        y = np.linalg.solve(JW @ JW.T + damping * np.eye(m), np.stack([xd, J @ qn], axis=1))
        p = JW.T @ y
        return p[:, 0], qn - p[:, 1]

    def task_scale(a: FloatArray, b: FloatArray) -> tuple[float, int]:
        with np.errstate(divide="ignore", invalid="ignore"):
            pos, neg = a > 1e-12, a < -1e-12
            upper = np.where(pos, (hi - b) / a, np.where(neg, (lo - b) / a, np.inf))
            lower = np.where(pos, (lo - b) / a, np.where(neg, (hi - b) / a, -np.inf))
        j = int(np.argmin(upper))
        if lower.max() > upper[j] or upper[j] < 0.0 or lower.max() > 1.0:
            return 0.0, int(np.argmax(np.maximum(b + a - hi, lo - b - a)))
        return min(float(upper[j]), 1.0), j

    W = np.ones(n)
    qn = np.clip(q_null, lo, hi)
    best = (0.0, W.copy(), qn.copy())
    for _ in range(n + 1):
        a, b = parts(W, qn)
        qd = a + b
        if not ((qd > hi + tol).any() or (qd < lo - tol).any()):
            return np.clip(qd, lo, hi), 1.0, n - int(W.sum())
        s, j = task_scale(a, b)
        if s > best[0]:
            best = (s, W.copy(), qn.copy())
        W[j] = 0.0
        qn[j] = hi[j] if qd[j] > hi[j] else lo[j]
        if int(W.sum()) < m:
            s, Wb, qnb = best
            a, b = parts(Wb, qnb)
            return np.clip(s * a + b, lo, hi), s, int(n - Wb.sum())
    raise AssertionError("unreachable")


def test_sns_matches_numpy() -> None:
    from skind.control.flacco import sns

    rng = np.random.default_rng(60)
    out = np.zeros(7)
    saturating = 0
    for _ in range(400):
        m = 3 if rng.random() < 0.5 else 6
        J = rng.normal(size=(m, 7))
        xd = rng.normal(size=m) * rng.uniform(0.1, 3.0)
        hi = rng.uniform(0.0, 1.0, 7)
        lo = -rng.uniform(0.0, 1.0, 7)
        q_null = rng.normal(size=7) * 0.1
        damping = float(rng.choice([0.0, 1e-6, 1e-3]))
        want, s_ref, _ = ref_sns(J, xd, q_null, lo, hi, damping)
        s, sat = sns(J, xd, q_null, lo, hi, damping, out)
        assert s == pytest.approx(s_ref, rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(out, want, rtol=1e-9, atol=1e-12)
        saturating += sat > 0
    assert saturating > 100


def test_sns_of_a_singular_system_raises_as_numpy() -> None:
    from skind.control.flacco import sns

    J = np.zeros((3, 7))
    J[:, 0] = 1.0  # rank one: J J^T is singular without damping
    out = np.zeros(7)
    with pytest.raises(np.linalg.LinAlgError):
        sns(J, np.ones(3), np.zeros(7), -np.ones(7), np.ones(7), 0.0, out)


def test_flacco_bounds_and_repulsion_match_numpy(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    from skind.config import FlaccoConfig
    from skind.control.flacco import FlaccoController, flacco_magnitude

    cfg = FlaccoConfig()
    ctrl = FlaccoController(kin, limits, ik_config, PERIOD, cfg)
    body = ctrl.body
    vj = cfg.joint_speed_fraction * np.array(limits.dq_max)
    ee = [i for i, link in enumerate(body.links) if link in cfg.ee_links]
    rng = np.random.default_rng(61)
    cloud = ObstacleCloud(256)
    out = np.zeros(7)
    repelled = 0
    for _ in range(40):
        q = random_q(rng, limits)
        kin.update(q)
        body.update(kin)
        pts = random_cloud(rng, body, 120)
        pts = pts[~body.points_inside(pts)]
        cloud.set_points(pts)
        ctrl.compute(kin, q, np.zeros(7), TaskRef(), cloud, out)
        # body bounds (Eqs. 8-10)
        zc, d2 = ref_project(body, pts)
        order = d2.argmin(axis=1)
        rows_ = np.arange(body.n)
        r = np.sqrt(d2[rows_, order])
        d = np.where(body.movable, r - body.radius, np.inf)
        c = body.center + zc[rows_, order][:, None] * body.axis
        n_o = (pts[order] - c) / r[:, None]
        w = np.concatenate([n_o, np.cross(c, n_o)], axis=1)
        rows = (w @ np.asarray(kin.data.J)) * body.column_mask
        risk = flacco_magnitude(d, cfg.v_max, cfg.rho, cfg.alpha) / cfg.v_max
        bound = np.where((d < cfg.rho)[:, None], vj * (1 - risk[:, None]), np.inf)
        tol = cfg.sign_tolerance
        hi = np.minimum(ctrl.ik.box.hi, np.where(rows > tol, bound, np.inf).min(axis=0))
        lo = np.maximum(ctrl.ik.box.lo, -np.where(rows < -tol, bound, np.inf).min(axis=0))
        np.testing.assert_allclose(ctrl.hi, hi, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ctrl.lo, lo, rtol=1e-12, atol=1e-12)
        assert ctrl.active_constraints == int((d < cfg.rho).sum())
        # end-effector repulsion: -v(nearest) times the direction of sum v(d_o) n_o
        rep = np.zeros(3)
        if (d[ee] < cfg.rho).any():
            dd = np.sqrt(d2[ee]) - body.radius[ee][:, None]
            v = flacco_magnitude(dd, cfg.v_max, cfg.rho, cfg.alpha)
            cc = body.center[ee][:, None] + zc[ee][:, :, None] * body.axis[ee][:, None]
            nn = (pts[None] - cc) / np.sqrt(d2[ee])[:, :, None]
            total = np.einsum("in,inc->c", v, nn)
            if v.max() > 0.0 and np.linalg.norm(total) > 1e-12:
                rep = -v.max() * total / np.linalg.norm(total)
                repelled += 1
        np.testing.assert_allclose(ctrl.repulsion, rep, rtol=1e-9, atol=1e-12)
    assert repelled > 5
