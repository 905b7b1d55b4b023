"""robot_spec: the HAL's description of the arm names the simulators' URDF."""

from __future__ import annotations

import sys

import pytest

from skind.config import SkindConfig
from skind.model.kinematics import resolve_urdf
from skind.runtime.builder import robot_spec


def test_spec_carries_the_resolved_sim_urdf_and_the_configured_limits() -> None:
    pytest.importorskip("pybullet_data")
    cfg = SkindConfig()
    spec = robot_spec(cfg)
    assert spec.urdf == resolve_urdf(cfg.robot.sim_urdf)
    assert spec.urdf != resolve_urdf(cfg.robot.urdf)
    assert spec.joints == cfg.robot.joints and spec.q_home == cfg.robot.q_home
    assert spec.q_min == cfg.robot.limits.q_min and spec.dddq_max == cfg.robot.limits.dddq_max
    assert spec.period == cfg.loop.period


def test_without_pybullet_data_the_reference_is_passed_on(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A robot PC (no sim extra) still gets its spec; only a simulator would need the file."""
    monkeypatch.setitem(sys.modules, "pybullet_data", None)  # import raises ModuleNotFoundError
    cfg = SkindConfig()
    with pytest.raises(ModuleNotFoundError):
        resolve_urdf(cfg.robot.sim_urdf)
    assert robot_spec(cfg).urdf == "pybullet_data:franka_panda/panda.urdf"
