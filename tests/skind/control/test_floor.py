"""The floor plane's control points (skind.control.floor) and the ``qp`` keeping links above it."""

from __future__ import annotations

import numpy as np
import pytest

from skind.config import IkConfig, JointLimits, QpConfig
from skind.control.base import ControlStatus
from skind.control.floor import FLOOR_ID, FloorPoints
from skind.control.qp import QpController
from skind.control.task import TaskRef
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics
from skind.types import ObstacleCloud
from tests.support import PERIOD, random_q, sphere_points

#: the wrist (link 6) 1-2 cm above the floor, the hand pointing up (seen in a stress scenario)
WRIST_LOW = np.array([0.461, 1.28, 0.268, -1.24, 2.266, 0.153, 1.053])


def lowest(body: BodyModel) -> np.ndarray:
    """Height (m) of each capsule's lowest surface point, from its segment ends."""
    return np.asarray(np.minimum(body.a[:, 2], body.b[:, 2]) - body.radius)


def test_one_point_under_each_movable_capsule_near_the_floor(
    kin: Kinematics, limits: JointLimits
) -> None:
    body = BodyModel(kin)
    q_home = np.array(kin.q)
    floor = FloorPoints(body, kin, z=0.0, clearance=0.01, depth=0.04, reach=0.30, capacity=64)
    np.testing.assert_array_equal(kin.q, q_home)  # sampled, then restored
    # the base, and links 1 and 2 (turning about the shoulder, at least 11 cm up) get none
    assert body.links[:3] == ("panda_link0", "panda_link1", "panda_link2")
    np.testing.assert_array_equal(floor.guarded, [False] * 3 + [True] * (body.n - 3))
    perceived = ObstacleCloud(64)
    perceived.set_points(np.array([[0.5, 0.0, 0.5], [0.4, 0.2, 0.3]]), np.ones((2, 3)))
    perceived.sensor_ids[:2] = (7, 9)
    rng = np.random.default_rng(3)
    seen_low = deep = 0
    for _ in range(200):
        kin.update(random_q(rng, limits))
        body.update(kin)
        out = floor.apply(perceived)
        h = lowest(body)
        near = floor.guarded & (h + 0.04 < 0.30)
        assert h[1:3].min() > 0.10  # the shoulder links never come near
        if not near.any():
            assert out is perceived and floor.added == 0
            continue
        seen_low += 1
        assert out is floor.cloud and floor.added == near.sum() and out.n == 2 + near.sum()
        np.testing.assert_array_equal(out.points[:2], perceived.points[:2])
        np.testing.assert_array_equal(out.velocities[:2], perceived.velocities[:2])
        np.testing.assert_array_equal(out.sensor_ids[:2], [7, 9])
        extra = out.points[2 : out.n]
        assert (out.sensor_ids[2 : out.n] == FLOOR_ID).all()
        np.testing.assert_array_equal(out.velocities[2 : out.n], 0.0)  # static
        # each point is its capsule's nearest point of the plane z = -0.04: its distance is
        # the capsule's height above the floor plus the depth
        d = body.distances(extra)[near, np.arange(near.sum())]
        end = (np.minimum(body.a[:, 2], body.b[:, 2]))[near]
        above = end > -0.04
        np.testing.assert_allclose(extra[above, 2], -0.04)
        np.testing.assert_allclose(d[above], h[near][above] + 0.04, atol=1e-9)
        # a segment end below that level (deep in the floor): the point is just under it,
        # inside the capsule, so the damper's normal (capsule to point) points down: pushed up
        np.testing.assert_allclose(extra[~above, 2], end[~above] - 1e-3)
        assert (d[~above] < 0.0).all()
        deep += int((~above).sum())
    assert seen_low > 20 and deep > 0
    # the ready pose: no capsule within 5 cm of the floor, so nothing is added or copied
    kin.update(np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]))
    body.update(kin)
    assert lowest(body)[body.movable].min() > 0.05
    high = FloorPoints(body, kin, z=0.0, clearance=0.01, depth=0.0, reach=0.05, capacity=64)
    assert high.apply(perceived) is perceived and high.added == 0


def test_the_qp_keeps_a_low_wrist_off_the_floor(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    """A task straight down with the wrist 1-2 cm above the floor and nothing perceived.

    Without the floor the command drives link 6 down; with it, link 6's lowest point may
    descend no faster than its damper allows, and the telemetry's distance stays None (nothing
    is perceived).
    """
    cfg = QpConfig()
    kin.update(WRIST_LOW)
    body = BodyModel(kin)
    body.update(kin)
    k = body.links.index("panda_link6")
    h = lowest(body)[k]
    assert 0.0 < h < cfg.floor_clearance + 0.01
    task = TaskRef(np.array([0.0, 0.0, -0.2, 0.0, 0.0, 0.0]), False)
    empty = ObstacleCloud(8)
    descent = {}
    for on in (False, True):
        qp = QpController(kin, limits, ik_config, PERIOD, QpConfig(floor=on), body=body)
        out = np.zeros(7)
        assert qp.compute(kin, WRIST_LOW, np.zeros(7), task, empty, out) is ControlStatus.OK
        assert qp.min_distance is None
        # vertical speed of link 6's lowest segment end, by finite differences of the body
        q1 = WRIST_LOW + 1e-6 * out
        kin.update(q1)
        body.update(kin)
        h1 = lowest(body)[k]
        kin.update(WRIST_LOW)
        body.update(kin)
        descent[on] = (h - h1) / 1e-6  # m/s, > 0 downward
    gain = cfg.xi / (cfg.d_influence - cfg.d_safe)
    allowed = gain * (h - cfg.floor_clearance)  # negative: it must rise
    assert descent[False] > 0.05
    assert descent[True] <= allowed + 1e-3


def test_perceived_distance_is_reported_without_the_floor(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    kin.update(WRIST_LOW)
    qp = QpController(kin, limits, ik_config, PERIOD, QpConfig())
    body = qp.body
    body.update(kin)
    p, _ = kin.tool_pose()
    cloud = ObstacleCloud(200)
    cloud.set_points(sphere_points(p + np.array([0.0, 0.25, 0.0]), 0.03))
    out = np.zeros(7)
    task = TaskRef(np.zeros(6), False)
    assert qp.compute(kin, WRIST_LOW, np.zeros(7), task, cloud, out) is ControlStatus.OK
    assert qp.floor is not None and qp.floor.added > 0
    expected = body.distances(cloud.valid_points)[body.movable].min()
    assert qp.min_distance == pytest.approx(expected, abs=1e-9)


def test_floor_clearance_must_not_exceed_the_safety_distance() -> None:
    with pytest.raises(ValueError, match="floor_clearance"):
        QpConfig(floor_clearance=0.06, d_safe=0.05)
