"""The packaged Panda URDF: generated from the DH table, placed like pybullet_data's Panda."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from skind.config import SkindConfig
from skind.model.kinematics import Kinematics, resolve_urdf
from skind.model.robots import urdf_path
from skind.model.robots.make_panda_urdf import panda_urdf
from skind.runtime.builder import robot_spec
from tests.support import SIM_URDF


def _sim_urdf() -> str:
    pytest.importorskip("pybullet_data")
    return resolve_urdf(SIM_URDF)


def test_shipped_file_is_the_generators_output() -> None:
    assert urdf_path("panda").read_text(encoding="utf-8") == panda_urdf()
    assert resolve_urdf("skind:panda") == str(urdf_path("panda"))


def test_no_meshes_and_an_unknown_robot_is_named() -> None:
    assert "<mesh" not in panda_urdf() and "<inertial" not in panda_urdf()
    with pytest.raises(FileNotFoundError, match=r"no ur5\.urdf for robot 'ur5'"):
        resolve_urdf("skind:ur5")


def test_every_frame_is_placed_as_in_pybullet_data() -> None:
    """Same frame names, same joint limits, same placement (1e-9) at 200 random q."""
    ours = pin.buildModelFromUrdf(str(urdf_path("panda")))
    theirs = pin.buildModelFromUrdf(_sim_urdf())
    names = [f.name for f in theirs.frames]
    assert sorted(f.name for f in ours.frames) == sorted(names)
    assert list(ours.names) == list(theirs.names)
    for attr in ("lowerPositionLimit", "upperPositionLimit", "velocityLimit", "effortLimit"):
        np.testing.assert_allclose(getattr(ours, attr), getattr(theirs, attr), atol=1e-12)
    d_ours, d_theirs = ours.createData(), theirs.createData()
    rng = np.random.default_rng(11)
    lo, hi = theirs.lowerPositionLimit, theirs.upperPositionLimit
    for _ in range(200):
        q = rng.uniform(lo, hi)
        pin.framesForwardKinematics(ours, d_ours, q)
        pin.framesForwardKinematics(theirs, d_theirs, q)
        for name in names:
            a = d_ours.oMf[ours.getFrameId(name)].homogeneous
            b = d_theirs.oMf[theirs.getFrameId(name)].homogeneous
            np.testing.assert_allclose(a, b, atol=1e-9, err_msg=name)


def test_the_daemons_kinematics_are_unchanged() -> None:
    """Tool pose and Jacobian, and every link the capsules and skin ride on, as before."""
    r = SkindConfig().robot
    ours = Kinematics(r.urdf, r.joints, r.tool.link, r.tool.xyz, r.tool.rpy)
    theirs = Kinematics(_sim_urdf(), r.joints, r.tool.link, r.tool.xyz, r.tool.rpy)
    links = sorted({c.link for c in r.body.capsules} | {"panda_link8", "panda_hand"})
    rng = np.random.default_rng(12)
    for _ in range(100):
        q = rng.uniform(r.limits.q_min, r.limits.q_max)
        ours.update(q)
        theirs.update(q)
        for a, b in zip(ours.tool_pose(), theirs.tool_pose(), strict=True):
            np.testing.assert_allclose(a, b, atol=1e-9)
        np.testing.assert_allclose(ours.tool_jacobian(), theirs.tool_jacobian(), atol=1e-9)
        for link in links:
            np.testing.assert_allclose(
                ours.frame_transform(ours.frame_id(link)),
                theirs.frame_transform(theirs.frame_id(link)),
                atol=1e-9,
                err_msg=link,
            )


def test_simulators_load_sim_urdf_kinematics_load_urdf() -> None:
    cfg = SkindConfig()
    assert cfg.robot.urdf == "skind:panda"
    assert cfg.robot.sim_urdf == "pybullet_data:franka_panda/panda.urdf"
    assert robot_spec(cfg).urdf == _sim_urdf()
