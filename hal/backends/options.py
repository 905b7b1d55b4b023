"""Options of the built-in backends (their ``[hal.pybullet]``, ``[hal.franka]``, ``[hal.replay]``).

Kept apart from the backends so validating a configuration imports neither pybullet nor
pylibfranka.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from hal.options import BackendOptions

PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
Vec7 = tuple[float, float, float, float, float, float, float]


class PybulletOptions(BackendOptions):
    """The pybullet simulation backend."""

    #: ``realtime`` paces the loop by the host clock; ``lockstep`` runs as fast as possible in
    #: simulated time (tests, benchmarks).
    pacing: Literal["realtime", "lockstep"] = "realtime"
    gui: bool = False
    #: joint velocity servo gain of pybullet's motors (N·m per rad/s).
    max_force: Vec7 = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)


class FrankaOptions(BackendOptions):
    """The real Franka backend through pylibfranka."""

    ip: str = "172.16.0.2"
    #: ``enforce`` on a real robot; ``ignore`` only for simulators and tests.
    realtime: Literal["enforce", "ignore"] = "enforce"
    #: seconds to wait before trying to reconnect after the link was lost (doubles up to max).
    reconnect_backoff: PositiveFloat = 0.5
    reconnect_backoff_max: PositiveFloat = 8.0
    #: libfranka's low-pass cutoff (Hz); 1000 or more disables the filter.
    cutoff_frequency: PositiveFloat = 1000.0


class ReplayOptions(BackendOptions):
    """The replay backend: plays a recorded session back in lockstep."""

    #: the session directory written by ``skind record``.
    path: str = ""
