"""An arm backend that carries the emulated skin: the simulation moves in ``advance`` only.

:class:`EmulatedSkinArm` wraps any :class:`~hal.interface.ArmBackend` and adds the skin
emulator (the firmware stand-in on the far side of the bus) and, for a backend without a world
of its own, a kinematic-only world that follows the measured joints. Both are stepped in
:meth:`EmulatedSkinArm.advance`, right after the wrapped backend's own ``advance``, so the loop
knows nothing of simulation. The emulator's frames are timed at the world's time after the
step: one period after the state that was read (``t + period``, s).

Everything else (lifecycle, ``read``/``write``, ``recover``, diagnostics, reconnection) is the
wrapped backend's. This module imports pybullet only when it builds a kinematic world.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from hal.interface import ArmBackend, HalStatus, JointState, Lifecycle
from hal.types import FloatArray

if TYPE_CHECKING:
    from hal.sim.emulator import SkinEmulator
    from hal.sim.world import SimWorld

__all__ = ["EmulatedSkinArm", "SkinAttach"]

SkinAttach = Callable[["SimWorld | None"], "SkinEmulator"]
"""Builds the emulated skin in a world (``None``: the wrapped backend has no world).

Given by the caller, who knows the layout; it may raise (e.g. a ConfigError when the skin
needs a world and there is none), which ``configure`` passes on.
"""


class EmulatedSkinArm(ArmBackend):
    """A backend plus its emulated skin, stepped through the one ``advance`` hook.

    Args:
        inner: the wrapped backend (not yet configured).
        attach: builds the emulator once ``inner`` is configured (a pybullet world exists only
            then), in ``inner``'s own ``world`` or, with ``kinematic``, in the kinematic world.
        kinematic: build a kinematic-only world of ``inner.robot`` at configure time whose
            joints are set to the measured state at every ``advance``.

    Attributes:
        inner: the wrapped backend.
        emulator: the emulated skin, None before ``configure``.
        kinematic_world: the kinematic world, None unless ``kinematic`` (and configured).

    """

    def __init__(self, inner: ArmBackend, attach: SkinAttach, kinematic: bool = False) -> None:
        super().__init__(inner.robot)
        self.inner = inner
        self.name = inner.name
        self.clock = inner.clock
        self.emulator: SkinEmulator | None = None
        self.kinematic_world: SimWorld | None = None
        self._attach = attach
        self._kinematic = kinematic
        self._state: JointState | None = None
        self._sim_closed = False

    # -- the wrapped backend's state -----------------------------------------------------------
    @property
    def lifecycle(self) -> Lifecycle:
        """The wrapped backend's lifecycle state (it alone keeps one)."""
        return self.inner.lifecycle

    @lifecycle.setter
    def lifecycle(self, value: Lifecycle) -> None:
        """Ignored: the wrapped backend moves its own state in the calls delegated to it."""

    @property
    def last_error(self) -> str | None:
        """The wrapped backend's last error text."""
        return self.inner.last_error

    @last_error.setter
    def last_error(self, value: str | None) -> None:
        """Ignored: errors are the wrapped backend's."""

    @property
    def world(self) -> SimWorld | None:
        """The wrapped backend's simulated world, if it has one."""
        return self.inner.world

    # -- lifecycle -------------------------------------------------------------------------------
    def _on_configure(self) -> None:
        """Configure the wrapped backend, then build the kinematic world and the emulator."""
        self.inner.configure()
        if self.emulator is not None:
            return
        world = self.world
        if self._kinematic:
            from hal.sim.world import SimWorld

            spec = self.robot
            world = SimWorld(
                spec.urdf, spec.joints, spec.q_home, time_step=spec.period, kinematic=True
            )
            self.kinematic_world = world
        self.emulator = self._attach(world)

    def _on_activate(self) -> None:
        self.inner.activate()

    def _on_deactivate(self) -> None:
        self.inner.deactivate()

    def shutdown(self) -> None:
        """Shut the wrapped backend down, then close the emulator and the kinematic world.

        Safe to call twice and from any state (also once the wrapped backend is finalized).
        """
        self.inner.shutdown()
        self._on_shutdown()

    def _on_shutdown(self) -> None:
        if self._sim_closed:
            return
        self._sim_closed = True
        if self.emulator is not None:
            self.emulator.close()
        if self.kinematic_world is not None:
            self.kinematic_world.close()

    def recover(self) -> str | None:
        """The wrapped backend's recovery."""
        return self.inner.recover()

    def diagnostics(self) -> dict[str, float | int | str | None]:
        """The wrapped backend's diagnostics."""
        return self.inner.diagnostics()

    def poll_reconnect(self, now: float | None = None) -> bool:
        """The wrapped backend's reconnection attempt (fault cycles)."""
        return self.inner.poll_reconnect(now)

    # -- the cycle -------------------------------------------------------------------------------
    def read(self, state: JointState) -> HalStatus:
        """The wrapped backend's read; ``state`` is what :meth:`advance` moves the skin with."""
        self._state = state
        return self.inner.read(state)

    def write(self, dq: FloatArray) -> HalStatus:
        """The wrapped backend's write."""
        return self.inner.write(dq)

    def advance(self) -> None:
        """Advance the wrapped backend, then the kinematic world and the emulated skin.

        The kinematic world takes the joints of the state last read; the emulator ticks at
        that state's time plus one period (s), the world's time after the step.
        """
        self.inner.advance()
        emulator, st = self.emulator, self._state
        if emulator is None or st is None:
            return
        if self.kinematic_world is not None:
            self.kinematic_world.set_joints(st.q, st.dq)
        emulator.tick(st.t + self.robot.period)
