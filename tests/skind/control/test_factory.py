"""The controller factory and the common contract of the three controllers."""

from __future__ import annotations

import numpy as np
import pytest

from skind.config import IkConfig, JointLimits, QpConfig
from skind.control.base import ControlStatus
from skind.control.factory import CONTROLLER_KINDS, make_controller
from skind.control.task import TaskRef
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics
from skind.types import ObstacleCloud
from tests.support import PERIOD, sphere_points


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
def test_every_kind_follows_the_contract(
    kind: str, kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    body = BodyModel(kin)
    # qp without its floor points: the contract is about the cloud (test_floor.py has the floor)
    qp = QpConfig(floor=False)
    ctrl = make_controller(kind, kin, limits, ik_config, PERIOD, qp=qp, body=body)
    assert ctrl.name == kind and ctrl.fallbacks == 0
    p, _ = kin.tool_pose()
    cloud = ObstacleCloud(200)
    cloud.set_points(sphere_points(p + np.array([0.15, 0.0, 0.0]), 0.03))
    out = np.full(7, np.nan)
    task = TaskRef(np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0]), False)
    assert ctrl.compute(kin, np.array(kin.q), np.zeros(7), task, cloud, out) is ControlStatus.OK
    assert np.isfinite(out).all()
    body.update(kin)
    expected = body.distances(cloud.valid_points)[body.movable].min()
    assert ctrl.min_distance == pytest.approx(expected, abs=1e-9)
    cloud.clear()
    ctrl.compute(kin, np.array(kin.q), np.zeros(7), task, cloud, out)
    assert ctrl.min_distance is None and ctrl.active_constraints == 0


def test_unknown_kind_lists_the_valid_ones(
    kin: Kinematics, limits: JointLimits, ik_config: IkConfig
) -> None:
    with pytest.raises(ValueError, match=r"unknown controller 'magic'.*'none', 'qp', 'flacco'"):
        make_controller("magic", kin, limits, ik_config, PERIOD)
