"""Controller ``none`` and the joint-velocity box."""

from __future__ import annotations

import numpy as np
import pytest

from hal.types import FloatArray
from skind.config import IkConfig, JointBoxConfig, JointLimits
from skind.control.base import ControlStatus, JointVelocityBox
from skind.control.ik import IkController
from skind.control.task import TaskRef
from skind.model.kinematics import Kinematics
from skind.types import ObstacleCloud
from tests.support import PERIOD, random_q


def joint_range_cost(q: FloatArray, limits: JointLimits) -> float:
    """H = 1/(2n) sum(((q - qmid)/(q_max - q_min))^2) (algorithms.md §2)."""
    lo, hi = np.array(limits.q_min), np.array(limits.q_max)
    return float(np.sum(((q - 0.5 * (lo + hi)) / (hi - lo)) ** 2) / (2 * len(q)))


def test_null_space_motion_decreases_the_joint_range_cost(
    kin: Kinematics, limits: JointLimits
) -> None:
    """Regression (§9 #1): the seed adds the gradient; qdot0 = -k grad H must lower H."""
    ctrl = IkController(limits, IkConfig(null_gain=50.0), PERIOD)
    rng = np.random.default_rng(10)
    cloud = ObstacleCloud(8)
    out = np.zeros(7)
    checked = 0
    for use_orientation in (False, True):
        for _ in range(20):
            q = random_q(rng, limits, inset=0.3)
            kin.update(q)
            task = TaskRef(np.zeros(6), use_orientation)
            assert ctrl.compute(kin, q, np.zeros(7), task, cloud, out) is ControlStatus.OK
            assert joint_range_cost(q + 1e-3 * out, limits) < joint_range_cost(q, limits)
            if ctrl.damping > 1e-9:
                continue  # near a singularity the damped projector leaks by design
            J = kin.tool_jacobian()[: 6 if use_orientation else 3]
            assert np.linalg.norm(out) > 1e-3  # a real null-space motion, not a trivial zero
            assert np.linalg.norm(J @ out) < 1e-9
            checked += 1
    assert checked >= 20


def test_tracks_the_task_twist(kin: Kinematics, limits: JointLimits, ik_config: IkConfig) -> None:
    ctrl = IkController(limits, ik_config, PERIOD)
    rng = np.random.default_rng(11)
    out = np.zeros(7)
    checked = 0
    for use_orientation in (False, True):
        for _ in range(20):
            q = random_q(rng, limits, inset=0.3)
            kin.update(q)
            xdot = np.r_[rng.uniform(-0.1, 0.1, 3), rng.uniform(-0.2, 0.2, 3)]
            task = TaskRef(xdot, use_orientation)
            ctrl.compute(kin, q, np.zeros(7), task, ObstacleCloud(1), out)
            inside = np.all(out < ctrl.box.hi - 1e-9) and np.all(out > ctrl.box.lo + 1e-9)
            if ctrl.damping > 1e-9 or not inside:
                continue
            m = 6 if use_orientation else 3
            np.testing.assert_allclose(kin.tool_jacobian()[:m] @ out, xdot[:m], atol=1e-8)
            checked += 1
    assert checked >= 20


def test_damping_grows_near_singularity(kin: Kinematics, limits: JointLimits) -> None:
    ctrl = IkController(limits, IkConfig(), PERIOD)
    q = np.zeros(7)
    q[3], q[5] = -0.0698, 0.0  # elbow and wrist stretched: singular
    kin.update(q)
    out = np.zeros(7)
    task = TaskRef(np.array([0.2, 0.0, 0.0, 0, 0, 0]), False)
    assert ctrl.compute(kin, q, np.zeros(7), task, ObstacleCloud(1), out) is ControlStatus.OK
    assert ctrl.manipulability < ctrl.w0 and ctrl.damping > 1e-4
    assert np.isfinite(out).all()


def test_nan_task_stops_and_counts(kin: Kinematics, limits: JointLimits) -> None:
    ctrl = IkController(limits, IkConfig(), PERIOD)
    out = np.ones(7)
    task = TaskRef(np.full(6, np.nan), False)
    q = kin.q.copy()
    assert ctrl.compute(kin, q, np.zeros(7), task, ObstacleCloud(1), out) is (
        ControlStatus.FALLBACK_STOP
    )
    assert ctrl.fallbacks == 1 and np.all(out == 0.0)


# -- the joint-velocity box (algorithms.md §2) ---------------------------------------------------


def test_box_upper_bound_uses_the_distance_to_the_upper_limit(limits: JointLimits) -> None:
    """Regression (§9 #5): the upper bound is sqrt(2A(q_max - q)), not sqrt(2A(q - q_min))."""
    box = JointVelocityBox(limits, PERIOD, JointBoxConfig(accel_fraction=0.5))
    q_max, q_min = np.array(limits.q_max), np.array(limits.q_min)
    a = 0.5 * np.array(limits.ddq_max)
    q = q_max - 0.01
    box.update(q)
    np.testing.assert_allclose(box.hi, np.sqrt(2 * a * 0.01))
    np.testing.assert_allclose(box.lo, -np.array(limits.dq_max))
    q = q_min + 0.01
    box.update(q)
    np.testing.assert_allclose(box.lo, -np.sqrt(2 * a * 0.01))
    np.testing.assert_allclose(box.hi, np.array(limits.dq_max))


def test_box_limits_are_not_swapped(limits: JointLimits) -> None:
    """Regression (§9 #6): QPAvoidance swapped q_min and q_max."""
    box = JointVelocityBox(limits, PERIOD)
    q = np.array(limits.q_max) - 1e-4
    box.update(q)
    assert np.all(box.hi < 0.5) and np.all(box.lo < -1.0)
    q = np.array(limits.q_min) + 1e-4
    box.update(q)
    assert np.all(box.lo > -0.5) and np.all(box.hi > 1.0)


def test_box_contains_zero_and_never_nan(limits: JointLimits) -> None:
    box = JointVelocityBox(limits, PERIOD)
    rng = np.random.default_rng(12)
    lo, hi = np.array(limits.q_min), np.array(limits.q_max)
    for _ in range(200):
        q = rng.uniform(lo - 0.3, hi + 0.3)  # also outside the limits
        box.update(q)
        assert np.isfinite(box.lo).all() and np.isfinite(box.hi).all()
        assert np.all(box.lo <= 0.0) and np.all(box.hi >= 0.0)
        above, below = q > hi, q < lo
        assert np.all(box.hi[above] == 0.0) and np.all(box.lo[below] == 0.0)
    box.update(np.array(limits.q_max) - 1e-6)
    np.testing.assert_allclose(box.hi, 1e-6 / PERIOD)  # the one-period term near the limit


def test_saturate_scales_for_speed_and_clips_at_position_limits(limits: JointLimits) -> None:
    box = JointVelocityBox(limits, PERIOD)
    box.update(np.array(limits.q_min) + 1.0)
    v = np.array([4.0, 1.0, -1.0, 0.5, 0.0, 0.0, 0.0])
    w = v.copy()
    box.saturate(w)
    np.testing.assert_allclose(w, v * limits.dq_max[0] / 4.0)  # direction kept
    q = 0.5 * (np.array(limits.q_min) + np.array(limits.q_max))
    q[1] = limits.q_max[1] - 1e-3
    box.update(q)
    w = np.full(7, 0.5)
    box.saturate(w)
    assert w[1] == pytest.approx(box.hi[1]) and np.all(w[[0, 2, 3, 4, 5, 6]] == 0.5)


def test_ik_command_never_drives_past_a_limit(kin: Kinematics, limits: JointLimits) -> None:
    ctrl = IkController(limits, IkConfig(), PERIOD)
    rng = np.random.default_rng(13)
    lo, hi = np.array(limits.q_min), np.array(limits.q_max)
    out = np.zeros(7)
    for _ in range(50):
        q = np.where(
            rng.random(7) < 0.5, lo + rng.uniform(0, 0.02, 7), hi - rng.uniform(0, 0.02, 7)
        )
        kin.update(q)
        task = TaskRef(rng.uniform(-0.5, 0.5, 6), bool(rng.random() < 0.5))
        ctrl.compute(kin, q, np.zeros(7), task, ObstacleCloud(1), out)
        q_next = q + PERIOD * out
        assert np.all(q_next >= lo - 1e-12) and np.all(q_next <= hi + 1e-12)
        assert np.all(np.abs(out) <= np.array(limits.dq_max) + 1e-12)


def test_box_refuses_a_non_positive_period(limits: JointLimits) -> None:
    with pytest.raises(ValueError, match="period must be positive, got 0"):
        JointVelocityBox(limits, 0.0)
