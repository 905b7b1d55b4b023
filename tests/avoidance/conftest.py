"""Shared fixtures and helpers of the avoidance tests: the Panda model and random inputs."""

from __future__ import annotations

import numpy as np
import pytest

from skind.config import IkConfig, JointLimits, RobotConfig
from skind.kinematics import Kinematics
from skind.types import FloatArray

PERIOD = 0.001


@pytest.fixture(scope="session")
def robot() -> RobotConfig:
    return RobotConfig()


@pytest.fixture(scope="session")
def limits(robot: RobotConfig) -> JointLimits:
    return robot.limits


@pytest.fixture(scope="session")
def ik_config() -> IkConfig:
    return IkConfig()


@pytest.fixture()
def kin(robot: RobotConfig) -> Kinematics:
    k = Kinematics(robot.urdf, robot.joints, robot.tool.link, robot.tool.xyz, robot.tool.rpy)
    k.update(np.array(robot.q_home))
    return k


def random_q(rng: np.random.Generator, limits: JointLimits, inset: float = 0.1) -> FloatArray:
    """A configuration inside the position limits, ``inset`` (rad) away from them."""
    lo = np.array(limits.q_min) + inset
    hi = np.array(limits.q_max) - inset
    return np.asarray(rng.uniform(lo, hi))


def sphere_points(center: FloatArray, radius: float, n: int = 162) -> FloatArray:
    """``n`` points spread evenly over a sphere (Fibonacci lattice), m."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / n)
    theta = np.pi * (1.0 + 5.0**0.5) * i
    dirs = np.c_[np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)]
    return np.asarray(center + radius * dirs)
