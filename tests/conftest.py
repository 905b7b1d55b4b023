"""Fixtures shared by every test: the Panda model, real worlds and buses, and leak checks."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import numpy as np
import pytest
from can.interfaces import virtual

from hal.sim.world import SimWorld
from skind.config import BodyConfig, IkConfig, JointLimits, RobotConfig
from skind.config.skin import SkinConfig
from skind.model.kinematics import Kinematics, resolve_urdf
from skind.runtime.simulation import sensing_proxy
from tests.support import JOINTS, Q_HOME, SIM_URDF, unique_channels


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
    """The configured Panda (Franka's tool frame), posed at ``q_home``."""
    k = Kinematics(robot.urdf, robot.joints, robot.tool.link, robot.tool.xyz, robot.tool.rpy)
    k.update(np.array(robot.q_home))
    return k


@pytest.fixture
def tag() -> str:
    return uuid.uuid4().hex[:12]


@pytest.fixture
def skin_cfg(tag: str) -> SkinConfig:
    """The default 162-sensor layout on unique channels."""
    return unique_channels(SkinConfig(), tag)


@pytest.fixture(params=["sensing", "meshes"])
def rays(request: pytest.FixtureRequest) -> str:
    """Where the emulator casts its rays: the sensing world (default) or the real meshes."""
    return str(request.param)


@pytest.fixture
def world(kin: Kinematics) -> Iterator[SimWorld]:
    """A kinematic world with a sensing world whose robot is the daemon's capsule proxy."""
    w = SimWorld(resolve_urdf(SIM_URDF), JOINTS, Q_HOME.tolist(), kinematic=True)
    w.enable_sensing(sensing_proxy(BodyConfig(), kin, w.link_index))
    try:
        yield w
    finally:
        w.close()


@pytest.fixture(autouse=True)
def no_leaked_buses(tag: str) -> Iterator[None]:
    """Every virtual bus a test opened on its own channels is shut down by its end."""
    yield
    leaked = [ch for ch in list(virtual.channels) if isinstance(ch, str) and tag in ch]
    assert not leaked, f"virtual CAN channels left open: {leaked}"
