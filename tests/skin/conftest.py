"""Fixtures for the skin tests: a real pybullet world, real python-can virtual buses."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import numpy as np
import pytest
from can.interfaces import virtual

from hal.sim_world import SimWorld
from skind.builder import sensing_proxy
from skind.config import PANDA_Q_READY
from skind.control.params import BodyConfig
from skind.kinematics import Kinematics, resolve_urdf
from skind.skin_layout import SkinConfig

URDF = "pybullet_data:franka_panda/panda.urdf"
JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
Q_HOME = np.array(PANDA_Q_READY)


def unique_channels(cfg: SkinConfig, tag: str) -> SkinConfig:
    """``cfg`` with every bus on a channel nobody else uses (virtual buses are per process)."""
    buses = tuple(b.model_copy(update={"channel": f"{b.channel}-{tag}"}) for b in cfg.buses)
    return cfg.model_copy(update={"buses": buses})


@pytest.fixture
def tag() -> str:
    return uuid.uuid4().hex[:12]


@pytest.fixture
def skin_cfg(tag: str) -> SkinConfig:
    """The default 162-sensor layout on unique channels."""
    return unique_channels(SkinConfig(), tag)


@pytest.fixture(scope="session")
def kin() -> Kinematics:
    return Kinematics(URDF, JOINTS)


@pytest.fixture(params=["sensing", "meshes"])
def rays(request: pytest.FixtureRequest) -> str:
    """Where the emulator casts its rays: the sensing world (default) or the real meshes."""
    return str(request.param)


@pytest.fixture
def world(kin: Kinematics) -> Iterator[SimWorld]:
    """A kinematic world with a sensing world whose robot is the daemon's capsule proxy."""
    w = SimWorld(resolve_urdf(URDF), JOINTS, Q_HOME.tolist(), kinematic=True)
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
