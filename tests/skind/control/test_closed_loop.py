"""Closed-loop kinematic simulation (q += qdot T, pure numpy): a sphere between EE and goal."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from hal.types import FloatArray
from skind.config import IkConfig, QpConfig, RobotConfig
from skind.control.base import Controller, ControlStatus
from skind.control.factory import make_controller
from skind.control.task import TaskRef
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics
from skind.types import ObstacleCloud
from tests.support import PERIOD, sphere_points

RADIUS = 0.06
GAIN, SPEED = 3.0, 0.25


@dataclass
class Run:
    min_clearance: float  # smallest capsule-surface to sphere-surface distance (m)
    reached: bool  # within 1 cm of the goal at some time
    final_error: float  # m
    final_speed: float  # |qdot| at the end (rad/s)
    fallbacks: int


def simulate(
    kind: str, robot: RobotConfig, goal: FloatArray, center: FloatArray, duration: float = 5.0
) -> Run:
    kin = Kinematics(robot.urdf, robot.joints, robot.tool.link, robot.tool.xyz, robot.tool.rpy)
    q = np.array(robot.q_home)
    kin.update(q)
    ctrl: Controller = make_controller(kind, kin, robot.limits, IkConfig(), PERIOD)
    truth = BodyModel(kin)
    cloud = ObstacleCloud(256)
    cloud.set_points(sphere_points(center, RADIUS))
    task = TaskRef(np.zeros(6), False)
    out = np.zeros(7)
    clearance, reached = np.inf, False
    for _ in range(int(duration / PERIOD)):
        kin.update(q)
        p, _ = kin.tool_pose()
        err = goal - p
        v = GAIN * err
        speed = np.linalg.norm(v)
        task.xdot[:3] = v if speed <= SPEED else v * (SPEED / speed)
        status = ctrl.compute(kin, q, np.zeros(7), task, cloud, out)
        assert status is ControlStatus.OK
        truth.update(kin)
        d = truth.distances(center[None])[truth.movable, 0].min() - RADIUS
        clearance = min(clearance, float(d))
        reached |= bool(np.linalg.norm(err) < 0.01)
        q = q + PERIOD * out
    kin.update(q)
    p, _ = kin.tool_pose()
    return Run(
        clearance,
        reached,
        float(np.linalg.norm(goal - p)),
        float(np.linalg.norm(out)),
        ctrl.fallbacks,
    )


@pytest.fixture(scope="module")
def scene(robot: RobotConfig) -> tuple[FloatArray, FloatArray]:
    kin = Kinematics(robot.urdf, robot.joints, robot.tool.link, robot.tool.xyz, robot.tool.rpy)
    kin.update(np.array(robot.q_home))
    p0 = kin.tool_pose()[0].copy()
    goal = p0 + np.array([0.0, 0.5, -0.1])
    return p0, goal


def test_none_goes_through_the_obstacle(
    robot: RobotConfig, scene: tuple[FloatArray, FloatArray]
) -> None:
    p0, goal = scene
    run = simulate("none", robot, goal, p0 + np.array([0.0, 0.25, -0.05]))
    assert run.min_clearance < 0.0 and run.reached


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.04, 0.0, 0.0)])
def test_qp_goes_around_and_keeps_the_safety_distance(
    robot: RobotConfig, scene: tuple[FloatArray, FloatArray], offset: tuple[float, float, float]
) -> None:
    p0, goal = scene
    run = simulate("qp", robot, goal, p0 + np.array([0.0, 0.25, -0.05]) + offset)
    d_s = QpConfig().d_safe
    assert run.min_clearance >= d_s - 0.003  # the cloud samples the sphere every ~1.7 cm
    assert run.reached and run.final_error < 0.005
    assert run.fallbacks == 0


def test_qp_stops_short_of_a_blocked_goal(
    robot: RobotConfig, scene: tuple[FloatArray, FloatArray]
) -> None:
    p0, _ = scene
    center = p0 + np.array([0.0, 0.25, -0.05])
    run = simulate("qp", robot, center, center, duration=4.0)  # the goal is the sphere's centre
    assert run.min_clearance >= QpConfig().d_safe - 0.003
    assert not run.reached and run.final_error > RADIUS
    assert run.final_speed < 0.05  # it has come to rest


def test_flacco_avoids_contact(robot: RobotConfig, scene: tuple[FloatArray, FloatArray]) -> None:
    p0, goal = scene
    run = simulate("flacco", robot, goal, p0 + np.array([0.0, 0.25, -0.05]))
    assert run.min_clearance > 0.0 and run.fallbacks == 0
