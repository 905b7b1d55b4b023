"""The runtime's seams: what the daemon uses of its stages, and what it offers the API server.

Typed as protocols, so the daemon depends on these shapes rather than on the classes that fill
them (:class:`~skind.perception.stage.SkinPerception`,
:class:`~skind.api.server.ZenohInterface`, :class:`~skind.tools.recording.Recorder`); mypy
checks the real classes against them where the builder and the daemon wire them up.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from hal.types import FloatArray

if TYPE_CHECKING:
    from skind.api.goals import Goal
    from skind.model.kinematics import Kinematics


class Mode(enum.StrEnum):
    """The daemon's modes, as published in ``state.mode``."""

    IDLE = "idle"
    MOVING = "moving"
    REACHED = "reached"
    STOPPING = "stopping"
    STOPPED = "stopped"
    FAULT = "fault"


class Perception(Protocol):
    """The perception stage: skin frames in, the obstacle cloud (shared with the controller) out."""

    def open(self) -> None:
        """Open the skin buses (before anything sends on a virtual bus)."""
        ...

    def update(self, t: float, kin: Kinematics) -> None:
        """Drain and decode the skin's frames, localize them at ``kin``'s pose (loop time ``t``)."""
        ...

    @property
    def n_unknown(self) -> int:
        """Sensors without valid data (stale, faulted or never received): goals are refused."""
        ...

    def diagnostics(self) -> dict[str, Any]:
        """Decoder and localizer counters (JSON-able; called off the loop thread)."""
        ...

    def close(self) -> None:
        """Close the buses; safe to call twice."""
        ...


class ApiServer(Protocol):
    """The API server the loop offers its state to; it publishes from its own threads."""

    def open(self) -> None:
        """Open the session and start serving (goals, stops, recover, liveliness)."""
        ...

    def close(self) -> None:
        """Stop serving and close the session; safe to call twice."""
        ...

    def offer_state(
        self,
        t: float,
        seq: int,
        mode: str,
        q: FloatArray | Sequence[float],
        dq: FloatArray | Sequence[float],
        ee_position: FloatArray | Sequence[float],
        ee_orientation: FloatArray | Sequence[float],
        goal_id: str | None,
        min_distance: float | None,
        stale_sensors: int,
        fault: str | None,
        stop_cause: str | None = None,
    ) -> None:
        """Hand the newest state sample over (copied; cheap, never blocks the loop)."""
        ...

    def offer_points(
        self, t: float, points: NDArray[np.float64], sensor_ids: NDArray[np.int64]
    ) -> None:
        """Hand the newest obstacle points (n, 3, base frame) and their sensor ids over."""
        ...


class JointRecorder(Protocol):
    """Records the joint state of every cycle (``skind record``)."""

    def record_joints(self, t: float, q: FloatArray, dq: FloatArray) -> None:
        """Append one sample: loop time ``t`` (s), ``q`` (rad), ``dq`` (rad/s)."""
        ...

    def close(self) -> None:
        """Flush and finish the recording; safe to call twice."""
        ...


class Closable(Protocol):
    """A resource the daemon releases at close (a world, a bus)."""

    def close(self) -> None:
        """Release it; safe to call twice."""
        ...


class DaemonPort(Protocol):
    """What the API server needs from the daemon; no method is called from the loop thread.

    ``mode``, ``submit_goal`` and ``submit_stop`` run in Zenoh callback threads and must be
    thread-safe and must not block (queue the request for the loop thread). ``recover`` runs
    on the server's recovery worker thread, one call at a time, and may block.
    ``diagnostics`` runs on the telemetry thread once per diagnostics period.
    """

    @property
    def mode(self) -> str:
        """The current mode: idle, moving, reached, stopping, stopped or fault."""
        ...

    def submit_goal(self, goal: Goal) -> None:
        """Hand a validated goal to the loop; raise GoalError if refused (``fault``, full queue).

        The port alone decides whether the daemon's state allows a goal: the server does not
        check ``mode`` itself, so there is no window between a check and the submission.
        """
        ...

    def submit_stop(self) -> None:
        """Ask the loop for a controlled stop and hold (in ``fault`` the arm already holds).

        Raises:
            SkindError: the stop is refused (the command queue is full); the text goes to the
                client.

        """
        ...

    def recover(self) -> str:
        """Clear a fault once its cause is gone (blocking); return the resulting mode.

        Raises:
            SkindError: why the fault cannot be cleared; the text goes to the client.

        """
        ...

    def diagnostics(self) -> dict[str, Any]:
        """Loop timing, CAN counters by drop reason, stale sensors, faults (JSON-able)."""
        ...
