"""One contract for every ArmBackend, re-run per backend (the ``Test*Contract`` subclasses).

A subclass provides the ``arm`` fixture (a new, unconfigured backend; the fixture shuts it
down) and declares where its backend differs within the contract: the statuses of a ``read`` or
a ``write`` before ``configure``, of a ``write`` before ``activate`` and of a ``read`` after
``shutdown``. Whatever the status, ``read`` and ``write`` never raise, and a status other than
OK comes with the reason in ``last_error``.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
import pytest

from hal.errors import HardwareInitError
from hal.interface import ArmBackend, ClockKind, HalStatus, JointState, Lifecycle
from hal.registry import backend_class, backend_options


def lifecycle(arm: ArmBackend) -> Lifecycle:
    """The backend's lifecycle state, read afresh (each call may change it)."""
    return arm.lifecycle


class ArmBackendContract:
    """The lifecycle, statuses, capabilities and error behaviour every backend shares."""

    #: registry name of the backend under test.
    name: ClassVar[str]
    #: who paces the loop with this backend (as configured by the fixture).
    clock: ClassVar[ClockKind]
    #: the backend moves in a simulated world (``arm.world`` once configured).
    simulated: ClassVar[bool] = False
    #: status of ``read`` before ``configure``.
    read_unconfigured: ClassVar[HalStatus] = HalStatus.ERROR
    #: status of ``write`` before ``configure``.
    write_unconfigured: ClassVar[HalStatus] = HalStatus.ERROR
    #: status of ``write`` while configured but not active.
    write_inactive: ClassVar[HalStatus] = HalStatus.ERROR
    #: status of ``read`` after ``shutdown``.
    read_finalized: ClassVar[HalStatus] = HalStatus.ERROR

    @pytest.fixture
    def arm(self) -> ArmBackend:
        """A new, unconfigured backend (each subclass overrides this fixture)."""
        raise NotImplementedError

    # -- helpers -------------------------------------------------------------------------------
    @staticmethod
    def check_status(arm: ArmBackend, status: object, expected: HalStatus) -> None:
        """``status`` is ``expected``; a status other than OK carries its reason."""
        assert isinstance(status, HalStatus)
        assert status is expected, (status, arm.last_error)
        if status is not HalStatus.OK:
            assert isinstance(arm.last_error, str) and arm.last_error

    @staticmethod
    def check_state(arm: ArmBackend, st: JointState) -> None:
        """A read filled a finite joint state of the arm's size."""
        for v in (st.q, st.dq, st.tau):
            assert v.shape == (arm.n_dof,) and np.all(np.isfinite(v))
        assert math.isfinite(st.t)
        assert isinstance(st.robot_mode, str) and st.robot_mode

    # -- the contract --------------------------------------------------------------------------
    def test_identity_and_options_match_the_registry(self, arm: ArmBackend) -> None:
        assert arm.name == self.name
        assert backend_class(self.name) is type(arm)
        assert type(arm).options is backend_options(self.name)
        assert arm.clock is self.clock
        assert lifecycle(arm) is Lifecycle.UNCONFIGURED and arm.last_error is None
        assert arm.n_dof == len(arm.robot.joints)

    def test_refuses_out_of_order_lifecycle_calls(self, arm: ArmBackend) -> None:
        with pytest.raises(HardwareInitError, match=r"activate\(\) in state unconfigured"):
            arm.activate()
        arm.deactivate()  # nothing to stop: a no-op
        assert lifecycle(arm) is Lifecycle.UNCONFIGURED
        arm.configure()
        with pytest.raises(HardwareInitError, match=r"configure\(\) in state inactive"):
            arm.configure()
        arm.activate()
        with pytest.raises(HardwareInitError, match=r"activate\(\) in state active"):
            arm.activate()
        arm.shutdown()
        for call in (arm.configure, arm.activate):
            with pytest.raises(HardwareInitError, match="in state finalized"):
                call()
        assert lifecycle(arm) is Lifecycle.FINALIZED

    def test_full_lifecycle_with_reads_and_writes(self, arm: ArmBackend) -> None:
        st = JointState.zeros(arm.n_dof)
        arm.configure()
        assert lifecycle(arm) is Lifecycle.INACTIVE
        self.check_status(arm, arm.read(st), HalStatus.OK)
        self.check_state(arm, st)
        arm.activate()
        assert lifecycle(arm) is Lifecycle.ACTIVE
        zero = np.zeros(arm.n_dof)
        for _ in range(5):
            self.check_status(arm, arm.read(st), HalStatus.OK)
            self.check_status(arm, arm.write(zero), HalStatus.OK)
            arm.advance()
        self.check_state(arm, st)
        arm.deactivate()
        assert lifecycle(arm) is Lifecycle.INACTIVE
        self.check_status(arm, arm.read(st), HalStatus.OK)  # the state stays readable
        arm.deactivate()
        assert lifecycle(arm) is Lifecycle.INACTIVE
        arm.activate()  # re-activation after a deactivate (what recovery does)
        self.check_status(arm, arm.read(st), HalStatus.OK)
        self.check_status(arm, arm.write(zero), HalStatus.OK)
        arm.shutdown()
        assert lifecycle(arm) is Lifecycle.FINALIZED
        arm.shutdown()  # idempotent
        assert lifecycle(arm) is Lifecycle.FINALIZED

    def test_shutdown_from_any_state_is_idempotent(self, arm: ArmBackend) -> None:
        arm.shutdown()
        arm.shutdown()
        assert lifecycle(arm) is Lifecycle.FINALIZED

    def test_read_and_write_out_of_order_never_raise(self, arm: ArmBackend) -> None:
        st = JointState.zeros(arm.n_dof)
        zero = np.zeros(arm.n_dof)
        self.check_status(arm, arm.read(st), self.read_unconfigured)
        self.check_status(arm, arm.write(zero), self.write_unconfigured)
        arm.configure()
        self.check_status(arm, arm.write(zero), self.write_inactive)
        arm.shutdown()
        self.check_status(arm, arm.read(st), self.read_finalized)
        status = arm.write(zero)
        assert isinstance(status, HalStatus)
        if status is not HalStatus.OK:
            assert isinstance(arm.last_error, str) and arm.last_error

    def test_capabilities_and_diagnostics(self, arm: ArmBackend) -> None:
        assert arm.world is None
        arm.configure()
        assert (arm.world is not None) is self.simulated
        assert isinstance(arm.poll_reconnect(), bool)
        assert arm.recover() is None  # nothing to recover from
        d = arm.diagnostics()
        assert isinstance(d, dict)
        assert all(isinstance(v, float | int | str | type(None)) for v in d.values()), d
