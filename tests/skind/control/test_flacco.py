"""Controller ``flacco``: the sigmoid magnitude, the body bounds and SNS."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skind.config import FlaccoConfig, IkConfig, JointLimits
from skind.control.base import ControlStatus
from skind.control.flacco import FlaccoController, flacco_magnitude, sns
from skind.control.ik import IkController
from skind.control.task import TaskRef
from skind.model.kinematics import Kinematics
from skind.types import ObstacleCloud
from tests.support import PERIOD, random_q, sphere_points

V, RHO, ALPHA = 0.21, 0.4, 6.0


def test_magnitude_reference_values() -> None:
    v = flacco_magnitude(np.array([0.0, RHO / 2, RHO - 1e-9, RHO, RHO + 0.1]), V, RHO, ALPHA)
    assert v[0] == pytest.approx(0.9975 * V, rel=1e-4)  # V/(1 + e^-6), not exactly V
    assert v[1] == pytest.approx(V / 2)
    assert v[2] == pytest.approx(V / (1 + np.exp(ALPHA)), rel=1e-6)  # 0.0025 V just inside rho
    assert v[3] == 0.0 and v[4] == 0.0  # regression (§9 #9): clipped beyond rho


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 2 * RHO), st.floats(0.0, 2 * RHO))
def test_magnitude_is_monotone_decreasing(a: float, b: float) -> None:
    va, vb = flacco_magnitude(np.array([a, b]), V, RHO, ALPHA)
    if a < b:
        assert va >= vb
        if b < RHO and b - a > 1e-6:
            assert va > vb


def test_sns_keeps_bounds_and_scales_the_task() -> None:
    rng = np.random.default_rng(30)
    for _ in range(300):
        m = 3 if rng.random() < 0.5 else 6
        J = rng.normal(size=(m, 7))
        xd = rng.normal(size=m) * rng.uniform(0.1, 3.0)
        hi = rng.uniform(0.0, 1.0, 7)
        lo = -rng.uniform(0.0, 1.0, 7)
        q_null = rng.normal(size=7) * 0.05
        out = np.zeros(7)
        s, _ = sns(J, xd, q_null, lo, hi, 0.0, out)
        assert 0.0 <= s <= 1.0
        assert np.all(out >= lo - 1e-9) and np.all(out <= hi + 1e-9)
        if s > 0.0 and np.all(q_null >= lo) and np.all(q_null <= hi):
            np.testing.assert_allclose(J @ out, s * xd, atol=1e-6)


def test_sns_without_active_bounds_is_the_projected_ik() -> None:
    rng = np.random.default_rng(31)
    J = rng.normal(size=(3, 7))
    xd = np.array([0.1, -0.05, 0.02])
    q_null = rng.normal(size=7) * 0.01
    out = np.zeros(7)
    s, sat = sns(J, xd, q_null, -np.full(7, 10.0), np.full(7, 10.0), 0.0, out)
    pinv = np.linalg.pinv(J)
    np.testing.assert_allclose(out, pinv @ xd + (np.eye(7) - pinv @ J) @ q_null, atol=1e-12)
    assert s == 1.0 and sat == 0


def test_bounds_tighten_only_for_joints_moving_toward_the_obstacle(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """Eqs. 8-10 per capsule, tightest over capsules; a joint no capsule approaches is free."""
    ctrl = FlaccoController(kin, limits, ik_config, PERIOD)
    rng = np.random.default_rng(34)
    vj = np.array(limits.dq_max)
    out = np.zeros(7)
    touched = untouched = 0
    for _ in range(20):
        q = random_q(rng, limits, inset=0.2)
        kin.update(q)
        body = ctrl.body
        body.update(kin)
        point = body.center[rng.integers(1, body.n)] + rng.normal(0, 0.12, 3)
        if body.points_inside(point[None])[0]:
            continue
        cloud = ObstacleCloud(4)
        cloud.set_points(point[None])
        assert ctrl.compute(kin, q, np.zeros(7), TaskRef(), cloud, out) is ControlStatus.OK
        box = ctrl.ik.box
        hi, lo = box.hi.copy(), box.lo.copy()
        for i, link in enumerate(body.links):
            if not body.movable[i]:
                continue
            prox = body.closest(point[None], 1)
            d = prox.distance[i, 0]
            if d >= RHO:
                continue
            s = prox.normal[i, 0] @ kin.point_jacobian(kin.frame_id(link), prox.point[i, 0])
            r = float(flacco_magnitude(np.array(d), V, RHO, ALPHA)) / V
            hi = np.where(s > 1e-6, np.minimum(hi, vj * (1 - r)), hi)
            lo = np.where(s < -1e-6, np.maximum(lo, -vj * (1 - r)), lo)
        np.testing.assert_allclose(ctrl.hi, hi, atol=1e-12)
        np.testing.assert_allclose(ctrl.lo, lo, atol=1e-12)
        touched += int(np.sum(hi < box.hi) + np.sum(lo > box.lo))
        untouched += int(np.sum(hi == box.hi) + np.sum(lo == box.lo))
        assert np.all(out >= ctrl.lo - 1e-12) and np.all(out <= ctrl.hi + 1e-12)
    assert touched > 20 and untouched > 20  # both cases occurred


def test_far_obstacle_gives_the_full_speed_bounds(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    ctrl = FlaccoController(kin, limits, ik_config, PERIOD)
    cloud = ObstacleCloud(4)
    cloud.set_points(np.array([[1.5, 1.5, 1.5]]))
    out = np.zeros(7)
    ctrl.compute(kin, np.array(kin.q), np.zeros(7), TaskRef(), cloud, out)
    np.testing.assert_array_equal(ctrl.lo, ctrl.ik.box.lo)
    np.testing.assert_array_equal(ctrl.hi, ctrl.ik.box.hi)
    assert ctrl.active_constraints == 0 and np.all(ctrl.repulsion == 0.0)


def test_an_extra_farther_obstacle_never_loosens_a_bound(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    ctrl = FlaccoController(kin, limits, ik_config, PERIOD)
    rng = np.random.default_rng(32)
    out = np.zeros(7)
    for _ in range(30):
        q = random_q(rng, limits, inset=0.2)
        kin.update(q)
        ctrl.body.update(kin)
        near = ctrl.body.center[rng.integers(1, ctrl.body.n)] + rng.normal(0, 0.15, 3)
        cloud = ObstacleCloud(8)
        cloud.set_points(near[None])
        ctrl.compute(kin, q, np.zeros(7), TaskRef(), cloud, out)
        lo1, hi1 = ctrl.lo.copy(), ctrl.hi.copy()
        d_near = ctrl.body.distances(near[None])[:, 0].copy()
        far = near + rng.normal(0, 0.3, 3)
        if np.any(ctrl.body.distances(far[None])[:, 0] < d_near):
            continue  # not farther for some capsule
        cloud.set_points(np.vstack([near, far]))
        ctrl.compute(kin, q, np.zeros(7), TaskRef(), cloud, out)
        assert np.all(ctrl.hi <= hi1 + 1e-12) and np.all(ctrl.lo >= lo1 - 1e-12)


def test_end_effector_repulsion_points_away_from_the_obstacle(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    ctrl = FlaccoController(kin, limits, ik_config, PERIOD)
    p, _ = kin.tool_pose()
    center = p + np.array([0.15, 0.0, 0.0])
    cloud = ObstacleCloud(200)
    cloud.set_points(sphere_points(center, 0.03))
    out = np.zeros(7)
    ctrl.compute(kin, np.array(kin.q), np.zeros(7), TaskRef(), cloud, out)
    rep = ctrl.repulsion
    assert np.linalg.norm(rep) > 0.0
    assert rep @ (center - p) < 0.0  # away from the obstacle
    ee = [i for i, link in enumerate(ctrl.body.links) if link == "panda_hand"]
    d = ctrl.body.distances(cloud.valid_points)[ee].min()
    assert np.linalg.norm(rep) == pytest.approx(
        float(flacco_magnitude(np.array(d), V, RHO, ALPHA)), rel=1e-6
    )


def test_without_obstacles_flacco_equals_none_away_from_limits(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    flacco = FlaccoController(kin, limits, ik_config, PERIOD)
    ik = IkController(limits, ik_config, PERIOD)
    rng = np.random.default_rng(33)
    a, b = np.zeros(7), np.zeros(7)
    checked = 0
    for _ in range(30):
        q = random_q(rng, limits, inset=0.3)
        kin.update(q)
        task = TaskRef(np.r_[rng.uniform(-0.1, 0.1, 3), np.zeros(3)], False)
        ik.compute(kin, q, np.zeros(7), task, ObstacleCloud(1), a)
        flacco.compute(kin, q, np.zeros(7), task, ObstacleCloud(1), b)
        if flacco.saturated == 0:
            np.testing.assert_allclose(b, a, atol=1e-9)
            checked += 1
    assert checked > 10


def test_unknown_end_effector_links_are_refused(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    with pytest.raises(ValueError, match=r"\['gripper'\].*panda_hand"):
        FlaccoController(kin, limits, ik_config, PERIOD, FlaccoConfig(ee_links=("gripper",)))


def test_random_inputs_never_nan_and_stay_in_bounds(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    ctrl = FlaccoController(kin, limits, ik_config, PERIOD)
    rng = np.random.default_rng(35)
    cloud = ObstacleCloud(256)
    out = np.zeros(7)
    for _ in range(100):
        q = random_q(rng, limits, inset=0.0)
        kin.update(q)
        ctrl.body.update(kin)
        caps = rng.integers(1, ctrl.body.n, 162)
        pts = ctrl.body.center[caps] + rng.normal(0.0, 0.2, (162, 3))
        cloud.set_points(pts)
        task = TaskRef(
            np.r_[rng.uniform(-0.25, 0.25, 3), rng.uniform(-0.5, 0.5, 3)], bool(rng.random() < 0.5)
        )
        assert ctrl.compute(kin, q, np.zeros(7), task, cloud, out) is ControlStatus.OK
        assert np.isfinite(out).all()
        assert np.all(out >= ctrl.lo - 1e-12) and np.all(out <= ctrl.hi + 1e-12)
        assert 0.0 <= ctrl.task_scale <= 1.0
