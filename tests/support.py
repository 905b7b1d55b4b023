"""Plain helpers shared by the tests (fixtures live in ``tests/conftest.py``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hal.types import FloatArray
from skind.config import PANDA_Q_READY, JointLimits
from skind.config.skin import SkinConfig

#: the repository's root and the recorded test data
ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"

#: control period of the tests (s)
PERIOD = 0.001
#: the kinematic model the daemon uses, and the URDF (with meshes) the simulators load
URDF = "skind:panda"
SIM_URDF = "pybullet_data:franka_panda/panda.urdf"
JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
Q_HOME = np.array(PANDA_Q_READY)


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


def unique_channels(cfg: SkinConfig, tag: str) -> SkinConfig:
    """``cfg`` with every bus on a channel nobody else uses (virtual buses are per process)."""
    buses = tuple(b.model_copy(update={"channel": f"{b.channel}-{tag}"}) for b in cfg.buses)
    return cfg.model_copy(update={"buses": buses})
