"""The loop's small compiled kernels against numpy references: monitor, limiter, tracker."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from skind.config import (
    PANDA_DDDQ_MAX,
    PANDA_DDQ_MAX,
    PANDA_DQ_MAX,
    GoalConfig,
    IkConfig,
    RobotConfig,
)
from skind.control.limiter import CommandMonitor, Limiter
from skind.control.tracking import GoalTracker, quat_to_matrix
from skind.model.kinematics import Kinematics
from skind.runtime.cycle import max_abs

T = 0.001


def test_command_monitor_matches_numpy() -> None:
    rng = np.random.default_rng(50)
    mon = CommandMonitor(PANDA_DQ_MAX, PANDA_DDQ_MAX, PANDA_DDDQ_MAX, T)
    V, A, J = (np.array(x) for x in (PANDA_DQ_MAX, PANDA_DDQ_MAX, PANDA_DDDQ_MAX))
    best = np.zeros(3)
    for _ in range(3):
        start = rng.normal(0.0, 0.5, 7)
        mon.reset(start)
        stream = start + np.cumsum(rng.normal(0.0, 1e-3, (300, 7)), axis=0)
        for v in stream:
            mon.observe(v)
        full = np.vstack([start, stream])
        dv = np.diff(full, axis=0)
        ddv = np.diff(dv, axis=0)
        best[0] = max(best[0], (np.abs(stream) / V).max())
        best[1] = max(best[1], (np.abs(dv[1:]) / (A * T)).max())  # from the second sample
        best[2] = max(best[2], (np.abs(ddv[2:]) / (J * T * T)).max())  # from the third
        assert mon.samples == len(stream)
        got = mon.as_dict()
        np.testing.assert_allclose(
            [got["max_velocity_ratio"], got["max_acceleration_ratio"], got["max_jerk_ratio"]],
            best,
            rtol=1e-12,
        )


def test_limiter_target_is_clipped_to_the_velocity_limit() -> None:
    lim = Limiter(PANDA_DQ_MAX, PANDA_DDQ_MAX, PANDA_DDDQ_MAX, T)
    rng = np.random.default_rng(51)
    for _ in range(50):
        target = rng.uniform(-2.0, 2.0, 7) * np.array(PANDA_DQ_MAX)
        lim.step(target)
        np.testing.assert_array_equal(lim._target, np.clip(target, -lim.v_max, lim.v_max))
    for bad in (np.inf, -np.inf, np.nan):
        target = np.full(7, 0.1)
        target[3] = bad
        lim.step(target)
        assert np.all(lim._target == 0.0)


def test_at_rest_matches_numpy() -> None:
    lim = Limiter(PANDA_DQ_MAX, PANDA_DDQ_MAX, PANDA_DDDQ_MAX, T)
    rng = np.random.default_rng(52)
    for _ in range(200):
        lim.velocity[:] = rng.choice([0.0, 1e-7, 1e-5], 7) * rng.choice([-1.0, 1.0], 7)
        lim.acceleration[:] = rng.choice([0.0, 1e-7, 1e-5], 7)
        want = np.all(np.abs(lim.velocity) <= 1e-6) and np.all(np.abs(lim.acceleration) <= 1e-6)
        assert lim.at_rest() == want


def ref_twist(tr: GoalTracker, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, float, float]:
    e = tr.position - p
    err = float(np.linalg.norm(e))
    g = tr.ik.position_gain
    v = e * (tr.speed / err) if err * g > tr.speed else e * g
    w, ang = np.zeros(3), 0.0
    if tr.has_orientation:
        rot = pin.log3(tr.rotation @ R.T)
        ang = float(np.linalg.norm(rot))
        og, wmax = tr.ik.orientation_gain, tr.ik.max_angular_speed
        w = rot * (wmax / ang) if ang * og > wmax else rot * og
    return np.r_[v, w], err, ang


@pytest.mark.parametrize("orientation", [False, True])
def test_tracker_twist_matches_numpy(orientation: bool) -> None:
    tr = GoalTracker(IkConfig(), GoalConfig())
    rng = np.random.default_rng(53)
    for _ in range(100):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        tr.set_goal(rng.normal(0.0, 0.3, 3).tolist(), quat.tolist() if orientation else None, 0.25)
        p = tr.position + rng.normal(0.0, 1.0, 3) * rng.choice([1e-3, 0.05, 0.5])
        q2 = quat + rng.normal(0.0, rng.choice([0.01, 0.5]), 4)
        R = quat_to_matrix((q2 / np.linalg.norm(q2)).tolist())
        want, err, ang = ref_twist(tr, p, R)
        got = tr.update(p, R)
        assert got is tr.xdot
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
        assert tr.position_error == pytest.approx(err, rel=1e-14)
        assert tr.rotation_error == pytest.approx(ang, rel=1e-12, abs=1e-15)


def test_max_abs_matches_numpy() -> None:
    rng = np.random.default_rng(54)
    for _ in range(100):
        x = rng.normal(size=int(rng.integers(1, 10)))
        assert max_abs(x) == float(np.max(np.abs(x)))
    assert np.isnan(max_abs(np.array([0.1, np.nan, 5.0])))
    assert np.isnan(max_abs(np.array([np.nan, 0.1])))


def test_tool_pose_views_follow_the_kinematics() -> None:
    r = RobotConfig()
    kin = Kinematics(r.urdf, r.joints, r.tool.link, r.tool.xyz, r.tool.rpy)
    rng = np.random.default_rng(55)
    p, _ = kin.tool_pose()
    for _ in range(5):
        kin.update(rng.uniform(r.limits.q_min, r.limits.q_max))
        fp, fR = kin.frame_pose(kin.tool_id)
        tp, tR = kin.tool_pose()
        np.testing.assert_array_equal(tp, fp)
        np.testing.assert_array_equal(tR, fR)
        np.testing.assert_array_equal(p, fp)  # the first views are live too
    kin.data = kin.model.createData()  # a new data object: the views are made anew
    kin.update(np.zeros(7))
    tp, _ = kin.tool_pose()
    np.testing.assert_array_equal(tp, kin.frame_pose(kin.tool_id)[0])
