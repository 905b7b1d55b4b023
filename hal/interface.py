"""The HAL contract: an arm backend with an explicit lifecycle and non-raising read/write.

Lifecycle (ros2_control style)::

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE
    ACTIVE --deactivate()--> INACTIVE --shutdown()--> FINALIZED

``configure``/``activate`` may raise :class:`HardwareInitError`; inside the loop ``read`` and
``write`` never raise: they return a :class:`HalStatus` and keep the error text in
``last_error``. All quantities are SI (rad, rad/s, N·m, s) in joint order 1..n.

A backend builds itself from its configuration table (:attr:`ArmBackend.options`,
:meth:`ArmBackend.from_options`) and declares its optional capabilities by overriding the
defaults: :attr:`ArmBackend.world` (a simulated world), :meth:`ArmBackend.poll_reconnect`
(background reconnection), :meth:`ArmBackend.recover`, :meth:`ArmBackend.advance`.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, Self

import numpy as np

from hal.errors import HardwareInitError
from hal.options import BackendOptions, expect_options
from hal.types import FloatArray

if TYPE_CHECKING:  # the simulator's type only: this module never imports pybullet
    from hal.sim.world import SimWorld


class HalStatus(enum.IntEnum):
    """Outcome of one read or write."""

    OK = 0
    #: no new state this cycle (the robot's packet was late); the loop keeps its rate.
    TIMEOUT = 1
    #: the backend hit an error it reports in ``last_error``; the daemon goes to ``fault``.
    ERROR = 2
    #: the link to the robot is lost; the backend may come back after ``recover``.
    DISCONNECTED = 3


class Lifecycle(enum.Enum):
    """Lifecycle states of a backend."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"


class ClockKind(enum.Enum):
    """Who paces the loop."""

    #: ``read`` blocks until the robot's next packet (libfranka's readOnce): the HAL's clock.
    HAL = "hal"
    #: simulated time advanced by ``write`` (lockstep): the loop never sleeps.
    SIM = "sim"
    #: the loop paces itself with the host's monotonic clock (hybrid sleep-then-spin timer).
    HOST = "host"


@dataclass(frozen=True)
class RobotSpec:
    """What a backend must know of the arm, in plain types (built by skind from its config).

    Attributes:
        name: robot name (e.g. ``panda``).
        urdf: the URDF the simulators load (meshes included), an absolute path (the unresolved
            reference when the package it names is not installed).
        joints: controlled joint names in order.
        q_min, q_max, dq_max, ddq_max, dddq_max: limits per joint (rad, rad/s, rad/s^2, rad/s^3).
        q_home: start configuration (rad).
        period: control period (s).
    """

    name: str
    urdf: str
    joints: tuple[str, ...]
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    dq_max: tuple[float, ...]
    ddq_max: tuple[float, ...]
    dddq_max: tuple[float, ...]
    q_home: tuple[float, ...]
    period: float = 0.001


@dataclass
class JointState:
    """One joint-space sample, filled in place by ``read`` (no allocation in the loop)."""

    n: int = 7
    #: timestamp (s) on the backend's clock (simulated time for SIM clocks).
    t: float = 0.0
    q: FloatArray = field(default_factory=lambda: np.zeros(7))
    dq: FloatArray = field(default_factory=lambda: np.zeros(7))
    #: measured joint torques (N·m), zeros when the backend has none.
    tau: FloatArray = field(default_factory=lambda: np.zeros(7))
    #: backend-specific robot mode text (e.g. libfranka's RobotMode), "" if none.
    robot_mode: str = ""

    @classmethod
    def zeros(cls, n: int) -> JointState:
        """A state of ``n`` joints, all zero."""
        return cls(n=n, q=np.zeros(n), dq=np.zeros(n), tau=np.zeros(n))


class ArmBackend(ABC):
    """A joint-velocity-controlled arm.

    Subclasses implement the ``_on_*`` hooks and ``read``/``write``; the public lifecycle methods
    keep the state machine and make ``shutdown`` idempotent.
    """

    #: registry name of the backend.
    name: str = "abstract"
    #: who paces the loop when this backend runs.
    clock: ClockKind = ClockKind.HOST
    #: the model of this backend's ``[hal.<name>]`` table (see :mod:`hal.options`).
    options: ClassVar[type[BackendOptions]] = BackendOptions

    def __init__(self, robot: RobotSpec) -> None:
        self.robot = robot
        self.n_dof = len(robot.joints)
        self.lifecycle = Lifecycle.UNCONFIGURED
        self.last_error: str | None = None

    @classmethod
    def from_options(
        cls,
        robot: RobotSpec,
        options: BackendOptions,
        *,
        skin_channels: Mapping[str, str] | None = None,
    ) -> Self:
        """Build the backend (not yet configured) from its validated options table.

        The default passes the options' fields to the constructor as keyword arguments, which
        suits a backend whose constructor takes exactly its options.

        Args:
            robot: the arm.
            options: an instance of :attr:`options`.
            skin_channels: skin bus name -> the channel the configured skin listens on (a
                backend that plays skin frames sends them there).

        Raises:
            HardwareInitError: ``options`` is not this backend's model, or is refused.
        """
        return cls(robot, **dict(expect_options(options, cls.options, cls.name)))

    # -- lifecycle ---------------------------------------------------------------------------
    def configure(self) -> None:
        """Open connections and allocate; after it, ``read`` works. Raises HardwareInitError."""
        if self.lifecycle is not Lifecycle.UNCONFIGURED:
            raise HardwareInitError(f"{self.name}: configure() in state {self.lifecycle.value}")
        self._on_configure()
        self.lifecycle = Lifecycle.INACTIVE

    def activate(self) -> None:
        """Start accepting motion commands. Raises HardwareInitError."""
        if self.lifecycle is not Lifecycle.INACTIVE:
            raise HardwareInitError(f"{self.name}: activate() in state {self.lifecycle.value}")
        self._on_activate()
        self.lifecycle = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        """Stop accepting motion commands (the caller has brought the arm to rest)."""
        if self.lifecycle is Lifecycle.ACTIVE:
            self.lifecycle = Lifecycle.INACTIVE
            self._on_deactivate()

    def shutdown(self) -> None:
        """Release everything; safe to call twice and from any state."""
        if self.lifecycle is Lifecycle.FINALIZED:
            return
        self.deactivate()
        self.lifecycle = Lifecycle.FINALIZED
        self._on_shutdown()

    def recover(self) -> str | None:
        """Try to clear a fault (e.g. run the arm's error recovery).

        Returns:
            None on success, else the reason it could not recover.
        """
        return None

    def diagnostics(self) -> dict[str, float | int | str | None]:
        """Backend-specific figures for the diagnostics publication (called off the hot path)."""
        return {}

    # -- capabilities (defaults for backends without them) ---------------------------------
    @property
    def world(self) -> SimWorld | None:
        """The simulated world the arm moves in, or None (real hardware, replay).

        A simulating backend overrides this; the emulated skin ray-casts in that world.
        """
        return None

    def poll_reconnect(self, now: float | None = None) -> bool:
        """Background reconnection while in fault; cheap when nothing is due.

        A backend whose link can drop (e.g. the robot's network) overrides this to reconnect
        with backoff; the fault still needs an operator's ``recover``. The default has no link
        to lose and does nothing.

        Args:
            now: current time on ``time.monotonic``'s clock (s); None reads it.

        Returns:
            True if the backend is connected.
        """
        return True

    # -- hooks -------------------------------------------------------------------------------
    @abstractmethod
    def _on_configure(self) -> None: ...

    def _on_activate(self) -> None:  # noqa: B027 - optional hook
        """Default: nothing to do."""

    def _on_deactivate(self) -> None:  # noqa: B027 - optional hook
        """Default: nothing to do."""

    @abstractmethod
    def _on_shutdown(self) -> None: ...

    # -- the cycle ---------------------------------------------------------------------------
    @abstractmethod
    def read(self, state: JointState) -> HalStatus:
        """Fill ``state`` with the latest joint state. Never raises."""

    @abstractmethod
    def write(self, dq: FloatArray) -> HalStatus:
        """Command joint velocities ``dq`` (rad/s) for the next period. Never raises."""

    def advance(self) -> None:  # noqa: B027 - optional hook
        """Let the world move one period after ``write`` (a simulator steps its physics).

        Called by the loop after the cycle's compute time is taken, so simulation cost is not
        counted as control time. Real hardware moves by itself: the default does nothing.
        """
