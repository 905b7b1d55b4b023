"""Section ``[hal]``: which arm backend runs, and each backend's settings.

The other sections have their own modules (robot, loop, controller, workspace, zenoh); the root
is :mod:`skind.config.root`, loading :mod:`skind.config.loading`.
"""

from __future__ import annotations

from typing import Literal

from skind.config.base import Model, PositiveFloat, Vec7


class PybulletConfig(Model):
    """The pybullet simulation backend."""

    #: ``realtime`` paces the loop by the host clock; ``lockstep`` runs as fast as possible in
    #: simulated time (tests, benchmarks).
    pacing: Literal["realtime", "lockstep"] = "realtime"
    gui: bool = False
    #: joint velocity servo gain of pybullet's motors (N·m per rad/s).
    max_force: Vec7 = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)


class FrankaConfig(Model):
    """The real Franka backend through pylibfranka."""

    ip: str = "172.16.0.2"
    #: ``enforce`` on a real robot; ``ignore`` only for simulators and tests.
    realtime: Literal["enforce", "ignore"] = "enforce"
    #: seconds to wait before trying to reconnect after the link was lost (doubles up to max).
    reconnect_backoff: PositiveFloat = 0.5
    reconnect_backoff_max: PositiveFloat = 8.0
    #: libfranka's low-pass cutoff (Hz); 1000 or more disables the filter.
    cutoff_frequency: PositiveFloat = 1000.0


class ReplayConfig(Model):
    """The replay backend: plays a recorded session back in lockstep."""

    path: str = ""


class HalConfig(Model):
    """Which arm backend to run and its settings."""

    backend: str = "pybullet"
    #: who produces skin frames in this configuration: ``world`` = the emulated skin ray-casts
    #: in the pybullet backend's own world; ``kinematic`` = it ray-casts in a kinematic-only
    #: world that follows the measured joints (a real or remote arm without real skin);
    #: ``off`` = real skin units on the configured buses; ``auto`` = ``world`` for pybullet,
    #: else ``off``.
    skin_emulator: Literal["auto", "world", "kinematic", "off"] = "auto"
    pybullet: PybulletConfig = PybulletConfig()
    franka: FrankaConfig = FrankaConfig()
    replay: ReplayConfig = ReplayConfig()
