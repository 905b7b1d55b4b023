"""The ``franka`` backend against a real franky-sim process (FR3) on loopback."""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

pytest.importorskip("pylibfranka")
pytest.importorskip("franky_sim")
ruckig = pytest.importorskip("ruckig")

from hal.backends.franka import LINK_RECHECK_S, LINK_SETTLE_S, FrankaArm  # noqa: E402
from hal.errors import HardwareInitError  # noqa: E402
from hal.interface import (  # noqa: E402
    ArmBackend,
    ClockKind,
    HalStatus,
    JointState,
    Lifecycle,
)
from tests.franka_sim import (  # noqa: E402
    FR3_DDDQ_MAX,
    FR3_DDQ_MAX,
    FR3_DQ_MAX,
    FR3_Q_START,
    FrankySim,
    fr3_spec,
    franky_sim_available,
    franky_sim_server,
    unused_loopback_ip,
)
from tests.hal.backends.contract import ArmBackendContract  # noqa: E402

pytestmark = [
    pytest.mark.franka,
    pytest.mark.skipif(not franky_sim_available(), reason="franky-sim/MuJoCo not importable"),
]

DT = 0.001
#: "well inside" the FR3 limits for the test motions.
ACC = 5.0
JERK = 2500.0
#: an upper bound on calls until a dead link shows (each blocks at most ~1 s in libfranka).
MAX_CALLS_TO_NOTICE = 50


class Recorder:
    """Stands in for the pylibfranka module inside the backend and records every command."""

    def __init__(self, pf: Any) -> None:
        self._pf = pf
        self.sent: list[list[float]] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._pf, name)

    def JointVelocities(self, dq: list[float]) -> Any:
        self.sent.append(list(dq))
        return self._pf.JointVelocities(dq)


class VelocityProfile:
    """Jerk-limited joint velocities from ruckig's velocity interface, one period per step."""

    def __init__(self) -> None:
        self.otg = ruckig.Ruckig(7, DT)
        self.inp = ruckig.InputParameter(7)
        self.out = ruckig.OutputParameter(7)
        inp = self.inp
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.current_position = list(FR3_Q_START)
        inp.current_velocity = [0.0] * 7
        inp.current_acceleration = [0.0] * 7
        inp.target_velocity = [0.0] * 7
        inp.target_acceleration = [0.0] * 7
        inp.max_velocity = [0.5 * v for v in FR3_DQ_MAX]
        inp.max_acceleration = [ACC] * 7
        inp.max_jerk = [JERK] * 7

    def target(self, v: list[float]) -> None:
        self.inp.target_velocity = v

    def step(self) -> tuple[np.ndarray, bool]:
        """Next command (rad/s) and whether the target velocity is reached."""
        result = self.otg.update(self.inp, self.out)
        v = np.array(self.out.new_velocity)
        self.out.pass_to_input(self.inp)
        return v, result == ruckig.Result.Finished


def check_smooth(commands: list[list[float]]) -> None:
    """The command stream is within the FR3 acceleration and jerk limits and ends at rest."""
    v = np.asarray(commands)
    a = np.diff(v, axis=0) / DT
    j = np.diff(a, axis=0) / DT
    assert np.all(np.abs(a) <= np.asarray(FR3_DDQ_MAX) + 1e-6), np.abs(a).max()
    assert np.all(np.abs(j) <= np.asarray(FR3_DDDQ_MAX) + 1e-3), np.abs(j).max()
    assert np.allclose(v[0], 0.0) and np.allclose(v[-1], 0.0)
    assert np.allclose(a[-1], 0.0, atol=1e-6)


@pytest.fixture
def sim() -> Iterator[FrankySim]:
    with franky_sim_server() as s:
        yield s


@pytest.fixture
def arm(sim: FrankySim) -> Iterator[FrankaArm]:
    a = FrankaArm(fr3_spec(DT), ip=sim.ip, realtime="ignore")
    try:
        yield a
    finally:
        a.shutdown()


def run_motion(
    arm: FrankaArm, st: JointState, v_target: list[float], hold: int = 300
) -> tuple[list[HalStatus], float]:
    """Ramp to ``v_target``, hold, ramp to rest; returns statuses and joint 1's integral (rad)."""
    prof = VelocityProfile()
    statuses: list[HalStatus] = []
    integral = 0.0
    phases = [(v_target, hold), ([0.0] * 7, 0)]
    for target, hold_steps in phases:
        prof.target(target)
        done, held = False, 0
        while not done or held < hold_steps:
            statuses.append(arm.read(st))
            v, done = prof.step()
            held += done
            statuses.append(arm.write(v))
            integral += v[0] * DT
            assert len(statuses) < 20000
    return statuses, integral


@pytest.fixture(scope="class")
def contract_sim() -> Iterator[FrankySim]:
    """One franky-sim for the contract's tests (each connects and disconnects anew)."""
    with franky_sim_server() as s:
        yield s


class TestFrankaContract(ArmBackendContract):
    name = "franka"
    clock = ClockKind.HAL

    @pytest.fixture
    def arm(self, contract_sim: FrankySim) -> Iterator[ArmBackend]:
        a = FrankaArm(fr3_spec(DT), ip=contract_sim.ip, realtime="ignore")
        try:
            yield a
        finally:
            a.shutdown()


def test_missing_pylibfranka_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pylibfranka", None)
    with pytest.raises(HardwareInitError, match=r"skind\[franka\]"):
        FrankaArm(fr3_spec(DT), ip="127.0.0.1", realtime="ignore")


def test_bad_address_gives_hardware_init_error() -> None:
    arm = FrankaArm(fr3_spec(DT), ip=unused_loopback_ip(), realtime="ignore")
    with pytest.raises(HardwareInitError, match=r"cannot connect.*libfranka.*refused"):
        arm.configure()
    assert arm.lifecycle is Lifecycle.UNCONFIGURED
    arm.shutdown()


@pytest.mark.skipif(
    os.path.exists("/sys/kernel/realtime"), reason="real-time kernel: enforce would succeed"
)
def test_enforce_refuses_a_kernel_without_realtime(sim: FrankySim) -> None:
    arm = FrankaArm(fr3_spec(DT), ip=sim.ip, realtime="enforce")
    with pytest.raises(HardwareInitError, match=r"realtime.*ignore"):
        arm.configure()
    arm.shutdown()


def test_invalid_arguments() -> None:
    with pytest.raises(HardwareInitError, match="realtime"):
        FrankaArm(fr3_spec(DT), realtime="sometimes")
    with pytest.raises(HardwareInitError, match="backoff"):
        FrankaArm(fr3_spec(DT), reconnect_backoff=2.0, reconnect_backoff_max=1.0)


def test_first_state_matches_the_sim(arm: FrankaArm) -> None:
    arm.configure()
    st = JointState.zeros(7)
    assert arm.read(st) is HalStatus.OK
    np.testing.assert_allclose(st.q, FR3_Q_START, atol=1e-3)
    assert st.robot_mode == "Idle"
    assert st.t > 0.0
    assert np.all(np.isfinite(st.tau))
    d = arm.diagnostics()
    assert d["connection"] == "connected" and d["fault"] is None
    assert d["control_command_success_rate"] == pytest.approx(1.0)


def test_smooth_motion_moves_the_joints_and_ends_at_rest(arm: FrankaArm) -> None:
    rec = Recorder(arm._pf)
    arm._pf = rec
    arm.configure()
    st = JointState.zeros(7)
    assert arm.read(st) is HalStatus.OK
    q0 = st.q.copy()
    arm.activate()
    assert arm.lifecycle.value == "active"
    statuses, integral = run_motion(arm, st, [0.4, 0.0, 0.0, -0.3, 0.0, 0.0, 0.5])
    assert set(statuses) == {HalStatus.OK}, arm.last_error
    assert st.robot_mode == "Move"
    arm.deactivate()
    assert arm.lifecycle is Lifecycle.INACTIVE
    assert arm.last_error is None
    assert arm.read(st) is HalStatus.OK
    moved = st.q - q0
    assert st.robot_mode == "Idle"
    assert integral > 0.1
    assert moved[0] == pytest.approx(integral, rel=0.2)
    assert moved[3] < -0.05 and moved[6] > 0.1
    assert abs(moved[1]) < 0.05
    check_smooth(rec.sent)
    d = arm.diagnostics()
    rate = d["loop_success_rate"]
    assert isinstance(rate, float) and rate > 0.5
    assert d["commands"] == len(rec.sent) - 1  # all but the final "motion finished" command


def test_deactivate_mid_motion_brakes_within_limits(arm: FrankaArm) -> None:
    rec = Recorder(arm._pf)
    arm._pf = rec
    arm.configure()
    st = JointState.zeros(7)
    arm.read(st)
    arm.activate()
    prof = VelocityProfile()
    prof.target([0.3, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0])
    done = False
    while not done:
        assert arm.read(st) is HalStatus.OK
        v, done = prof.step()
        assert arm.write(v) is HalStatus.OK
    arm.deactivate()  # the backend brakes with ruckig, then finishes the motion
    assert arm.last_error is None and arm.lifecycle is Lifecycle.INACTIVE
    assert math.isclose(rec.sent[-1][0], 0.0)
    check_smooth(rec.sent)
    assert arm.read(st) is HalStatus.OK and st.robot_mode == "Idle"


def test_invalid_command_is_an_error_until_recovered(arm: FrankaArm) -> None:
    arm.configure()
    st = JointState.zeros(7)
    arm.read(st)
    arm.activate()
    assert arm.read(st) is HalStatus.OK
    assert arm.write(np.full(7, np.nan)) is HalStatus.ERROR
    assert arm.last_error is not None and "NaN" in arm.last_error
    assert arm.lifecycle is Lifecycle.INACTIVE
    # sticky: the state still flows, the status stays ERROR, activate refuses
    assert arm.read(st) is HalStatus.ERROR
    np.testing.assert_allclose(st.q, FR3_Q_START, atol=1e-2)
    assert arm.write(np.zeros(7)) is HalStatus.ERROR
    with pytest.raises(HardwareInitError, match="recover"):
        arm.activate()
    assert arm.diagnostics()["fault"] == "error"
    assert arm.recover() is None
    assert arm.last_error is None and arm.diagnostics()["fault"] is None
    assert arm.read(st) is HalStatus.OK
    arm.activate()
    statuses, _ = run_motion(arm, st, [0.2, 0, 0, 0, 0, 0, 0], hold=50)
    assert set(statuses) == {HalStatus.OK}
    arm.deactivate()


def test_killed_sim_is_a_fault_then_restart_and_recover(sim: FrankySim, arm: FrankaArm) -> None:
    arm.configure()
    st = JointState.zeros(7)
    arm.read(st)
    arm.activate()
    prof = VelocityProfile()
    prof.target([0.3, 0, 0, 0, 0, 0, 0])
    for _ in range(200):
        assert arm.read(st) is HalStatus.OK
        assert arm.write(prof.step()[0]) is HalStatus.OK
    t_before = st.t
    sim.kill()  # mid-motion, at 0.3 rad/s
    status = HalStatus.OK
    for _ in range(MAX_CALLS_TO_NOTICE):
        status = arm.read(st)
        if status is not HalStatus.OK:
            break
        status = arm.write(prof.step()[0])
        if status is not HalStatus.OK:
            break
    assert status in (HalStatus.DISCONNECTED, HalStatus.ERROR)
    assert status is HalStatus.DISCONNECTED
    assert arm.last_error is not None and "libfranka" in arm.last_error
    assert "Timeout" in arm.last_error or "closed" in arm.last_error
    assert arm.lifecycle is Lifecycle.INACTIVE
    assert arm.read(st) is HalStatus.DISCONNECTED and st.robot_mode == "Disconnected"
    assert arm.write(np.zeros(7)) is HalStatus.DISCONNECTED
    arm.deactivate()  # what the daemon does on a fault: a no-op now
    d = arm.diagnostics()
    assert d["connection"] == "disconnected" and d["fault"] == "disconnected"
    assert d["udp_timeouts"] == 1

    # background reconnection respects the backoff while nothing answers
    t = 1e9  # far past any scheduled attempt
    assert arm.poll_reconnect(t) is False
    assert arm.poll_reconnect(t + 0.1) is False  # not due: no attempt
    assert arm.diagnostics()["reconnect_attempts"] == 1
    assert arm.poll_reconnect(t + 0.6) is False  # due after 0.5 s: second attempt
    assert arm.diagnostics()["reconnect_attempts"] == 2
    reason = arm.recover()  # an operator's request tries at once
    assert reason is not None and "refused" in reason
    with pytest.raises(HardwareInitError, match="recover"):
        arm.activate()

    sim.restart()
    # the restored link must answer for LINK_SETTLE_S before the background reconnection uses
    # it, and is probed every LINK_RECHECK_S meanwhile, not on every call. Called at about
    # 1 kHz as the daemon's fault cycle does (a clock running at wall-clock speed from t + 100):
    probes = arm.diagnostics()["link_probes"]
    assert isinstance(probes, int)
    t0 = time.monotonic()
    elapsed, ok = 0.0, False
    while not ok and elapsed < LINK_SETTLE_S + 1.0:
        time.sleep(1e-3)
        elapsed = time.monotonic() - t0
        ok = arm.poll_reconnect(t + 100.0 + elapsed)
    assert elapsed >= LINK_SETTLE_S
    n = arm.diagnostics()["link_probes"]
    assert isinstance(n, int)
    assert n - probes <= elapsed / LINK_RECHECK_S + 2
    assert ok is True, arm.diagnostics()["last_reconnect_error"]
    assert arm.diagnostics()["fault"] == "error"  # link back, motion still needs recover
    assert arm.read(st) is HalStatus.ERROR and st.robot_mode == "Idle"
    assert st.t > t_before  # the new connection's clock is rebased, never back
    assert arm.recover() is None
    assert arm.read(st) is HalStatus.OK and st.robot_mode == "Idle"
    q0 = st.q.copy()
    arm.activate()
    statuses, integral = run_motion(arm, st, [0.3, 0, 0, 0, 0, 0, 0], hold=100)
    assert set(statuses) == {HalStatus.OK}, arm.last_error
    arm.deactivate()
    assert arm.read(st) is HalStatus.OK
    assert integral > 0.03
    assert st.q[0] - q0[0] == pytest.approx(integral, rel=0.2)  # the new goal is reached
    d = arm.diagnostics()
    assert d["reconnects"] == 1 and d["recoveries"] == 1 and d["last_error"] is None


def test_recover_reconnects_by_itself(sim: FrankySim, arm: FrankaArm) -> None:
    arm.configure()
    st = JointState.zeros(7)
    arm.read(st)
    arm.activate()
    arm.read(st)
    arm.write(np.zeros(7))
    sim.kill()
    for _ in range(MAX_CALLS_TO_NOTICE):
        if arm.read(st) is not HalStatus.OK or arm.write(np.zeros(7)) is not HalStatus.OK:
            break
    assert arm.diagnostics()["fault"] == "disconnected"
    sim.start()
    assert arm.recover() is None
    arm.activate()
    assert arm.read(st) is HalStatus.OK
    arm.deactivate()


def test_shutdown_twice_and_calls_after_it(sim: FrankySim) -> None:
    arm = FrankaArm(fr3_spec(DT), ip=sim.ip, realtime="ignore")
    arm.configure()
    st = JointState.zeros(7)
    arm.read(st)
    arm.activate()
    arm.read(st)
    arm.write(np.zeros(7))
    arm.shutdown()
    arm.shutdown()
    assert arm.lifecycle is Lifecycle.FINALIZED
    assert arm.read(st) is HalStatus.ERROR
    assert arm.write(np.zeros(7)) is HalStatus.ERROR
    assert arm.recover() is not None
    assert arm.poll_reconnect() is False
    assert arm.diagnostics()["connection"] == "closed"


def test_cutoff_frequency_filters_the_commands(sim: FrankySim) -> None:
    arm = FrankaArm(fr3_spec(DT), ip=sim.ip, realtime="ignore", cutoff_frequency=100.0)
    rec = Recorder(arm._pf)
    arm._pf = rec
    try:
        arm.configure()
        st = JointState.zeros(7)
        arm.read(st)
        arm.activate()
        step = np.zeros(7)
        step[0] = 0.01
        for _ in range(20):
            assert arm.read(st) is HalStatus.OK
            assert arm.write(step) is HalStatus.OK
        k = 2 * math.pi * 100.0 * DT
        gain = k / (k + 1)
        sent = np.asarray(rec.sent)[1:, 0]  # after activate's zero command
        expected = 0.01 * (1 - (1 - gain) ** np.arange(1, 21))
        np.testing.assert_allclose(sent, expected, rtol=1e-9)
        arm.deactivate()  # brakes the filtered command to rest
        assert arm.last_error is None and rec.sent[-1] == [0.0] * 7
    finally:
        arm.shutdown()
