"""Robot data: the packaged robot.toml gives the seed's tables as the schema's defaults."""

from __future__ import annotations

import math

import pytest

from skind.config import (
    PANDA_CAPSULES,
    PANDA_DDDQ_MAX,
    PANDA_DDQ_MAX,
    PANDA_DQ_MAX,
    PANDA_JOINTS,
    PANDA_Q_MAX,
    PANDA_Q_MIN,
    PANDA_Q_READY,
    RobotConfig,
)
from skind.model.robots import robot_data, robot_file, robots, urdf_path


def test_limits_and_ready_pose_are_the_seed_tables() -> None:
    # seed tables 3.2 plus Franka's jerk limits, and Franka's "ready" pose
    assert PANDA_Q_MIN == (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
    assert PANDA_Q_MAX == (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
    assert PANDA_DQ_MAX == (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
    assert PANDA_DDQ_MAX == (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)
    assert PANDA_DDDQ_MAX == (7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0)
    assert PANDA_Q_READY == (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
    assert PANDA_JOINTS == tuple(f"panda_joint{i}" for i in range(1, 8))


def test_robot_defaults_come_from_the_data() -> None:
    r = RobotConfig()
    assert r.joints == PANDA_JOINTS
    assert r.q_home == PANDA_Q_READY
    assert r.limits.q_min == PANDA_Q_MIN and r.limits.dddq_max == PANDA_DDDQ_MAX
    assert r.tool.link == "panda_link8"
    assert r.tool.xyz == (0.0, 0.0, 0.1034)
    assert r.tool.rpy == (0.0, 0.0, -math.pi / 4)
    assert r.body.capsules == PANDA_CAPSULES


def test_capsules_are_the_fitted_table() -> None:
    table = [
        ("panda_link0", (-0.001, 0.000, 0.051), (-0.057, 0.000, 0.020), 0.109),
        ("panda_link1", (0.000, -0.054, 0.003), (0.000, 0.000, -0.140), 0.080),
        ("panda_link2", (0.000, -0.001, 0.053), (0.000, -0.140, 0.000), 0.081),
        ("panda_link3", (0.083, 0.043, 0.001), (-0.001, 0.000, -0.081), 0.073),
        ("panda_link4", (0.007, -0.007, 0.046), (-0.083, 0.084, 0.001), 0.073),
        ("panda_link5", (0.001, 0.011, -0.245), (0.000, 0.066, 0.015), 0.071),
        ("panda_link6", (0.084, 0.007, 0.001), (0.018, 0.015, 0.002), 0.079),
        ("panda_link7", (0.034, 0.034, 0.077), (-0.005, -0.005, 0.074), 0.053),
        ("panda_hand", (-0.001, -0.074, 0.022), (0.000, 0.060, 0.031), 0.053),
        ("panda_hand", (0.000, -0.059, 0.084), (0.000, 0.059, 0.084), 0.032),
    ]
    assert [(c.link, c.a, c.b, c.radius) for c in PANDA_CAPSULES] == table


def test_packaged_robots_and_missing_files_are_named() -> None:
    assert "panda" in robots()
    assert robot_data("panda") is robot_data("panda")  # parsed once
    assert robot_file("panda", "robot.toml").is_file()
    with pytest.raises(FileNotFoundError, match=r"robot 'ur5'.*packaged robots: .*panda"):
        urdf_path("ur5")
