"""The ``franka`` backend: a Franka arm (Panda/FER or FR3) through pylibfranka's external loop.

Joint-velocity control with libfranka's external-loop API::

    ctl = robot.start_joint_velocity_control(ControllerMode.JointImpedance)
    state, dt = ctl.readOnce()            # blocks until the robot's next 1 kHz packet
    ctl.writeOnce(JointVelocities(dq))    # the command for that packet

``read`` blocks in ``readOnce`` until the robot's next packet, so the robot paces the loop
(:attr:`ClockKind.HAL`). pylibfranka is imported by the constructor, never at module import,
so a simulation-only install can import :mod:`hal.backends` without it.

Lifecycle (the base class's, plus what a fault does)::

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE --deactivate()--> INACTIVE
    ACTIVE --read/write fails--> INACTIVE + fault      (the backend drops the motion itself)
    INACTIVE + fault --recover()--> INACTIVE            (then activate() works again)
    any --shutdown()--> FINALIZED

* ``configure`` connects (``Robot(ip, RealtimeConfig)``), optionally sets the collision
  behaviour and reads one state. ``read`` works from then on: while INACTIVE it uses
  ``Robot.read_once`` (which also waits for the next packet).
* ``activate`` starts joint-velocity control and performs one exchange itself (``readOnce``,
  then a zero-velocity command), so the first command always equals the current state
  (q̇ = q̈ = 0). It must run on the loop thread: libfranka raises the scheduling priority of
  the thread that starts the control.
* ``deactivate`` ends the motion cleanly: if the last command was not at rest it first brakes
  with ruckig within the robot's limits, then sends a zero command marked ``motion_finished``.
* A failing ``read``/``write`` never raises. It stores libfranka's text in ``last_error``,
  releases the motion and returns ``HalStatus.ERROR`` (a control exception: reflex,
  discontinuity, invalid command) or ``HalStatus.DISCONNECTED`` (network: libfranka's UDP
  receive timeout, about 1 s, or a closed connection). The backend is then INACTIVE with a
  *sticky* fault: ``read`` keeps returning that status (still filling the state when the robot
  is reachable, else sleeping one period so a loop that keeps calling it keeps its rate) and
  ``activate`` refuses until ``recover`` succeeds.
* ``recover`` (an operator's request; it ignores the backoff) reconnects if the link is down,
  runs libfranka's ``automatic_error_recovery``, checks that the robot is idle without errors
  and clears the fault; the daemon then calls ``activate``.
* ``poll_reconnect(now)`` is the background reconnection: cheap when not due, it re-creates
  the connection with exponential backoff (``reconnect_backoff`` doubling up to
  ``reconnect_backoff_max``). A restored link turns the fault from DISCONNECTED into ERROR
  ("needs recover"); motion still needs an explicit ``recover``.

pylibfranka facts that shape this module (pylibfranka 0.21.3):

* ``Robot()``, ``readOnce``, ``automatic_error_recovery`` and the ActiveControl's destructor
  hold the GIL while they block: every other Python thread stops meanwhile.
* Destroying a running ActiveControl sends StopMove and waits for the robot's answer with no
  timeout. On a half-open link (peer frozen, no FIN/RST) that wait never ends, with the GIL
  held. After a network fault this backend therefore shuts down its own TCP connection (found
  through ``/proc``) before it drops the ActiveControl and the Robot: libfranka then sees the
  connection closed and skips the StopMove.
* After ``writeOnce`` with ``motion_finished`` the ActiveControl is finished: another
  ``readOnce`` on it blocks forever. It is dropped at once.
* pylibfranka has no ``limit_rate``/``cutoff_frequency`` arguments on the external-loop API
  (no libfranka filter runs there). ``cutoff_frequency`` below 1000 Hz therefore applies the
  same first-order low-pass as libfranka (``franka::lowpassFilter``) here, in ``write``.
"""

from __future__ import annotations

import importlib
import math
import os
import socket
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any, Self

import numpy as np

from hal.backends.options import FrankaOptions
from hal.errors import HardwareInitError
from hal.interface import (
    ArmBackend,
    ClockKind,
    HalStatus,
    JointState,
    Lifecycle,
    RobotSpec,
)
from hal.options import BackendOptions, expect_options
from hal.types import FloatArray

#: libfranka's TCP command port (FCI).
COMMAND_PORT = 1337
#: timeout (s) of the plain TCP probe made before a background reconnection attempt.
PROBE_TIMEOUT = 0.25
#: timeout (s) of the probe an explicit ``recover`` makes: longer than Linux's first SYN
#: retransmission (1 s), so one SYN dropped by a full accept queue does not fail the request.
RECOVER_PROBE_TIMEOUT = 1.5
#: a command below this (rad/s) counts as rest for ``deactivate``.
REST_VELOCITY = 1e-6
#: an acceleration estimate below this (rad/s²) counts as rest for ``deactivate`` (stopping
#: from it means a jerk of at most 50 rad/s³, 1 % of the limit).
REST_ACCELERATION = 0.05
#: packets ``recover`` waits for the robot to leave the AutomaticErrorRecovery mode.
RECOVERY_SETTLE_PACKETS = 200
#: longest brake ``deactivate`` performs (s) before it finishes the motion anyway.
MAX_BRAKE_TIME = 5.0

_INSTALL_HINT = "pip install 'skind[franka]'"


def _import_pylibfranka() -> Any:
    """Import pylibfranka or raise HardwareInitError naming the extra to install."""
    try:
        return importlib.import_module("pylibfranka")
    except ImportError as exc:
        raise HardwareInitError(
            f"franka: pylibfranka is not installed ({exc}); install it with {_INSTALL_HINT}"
        ) from exc


def _tcp_inodes(ip: str, port: int) -> set[int]:
    """Inodes of this host's IPv4 TCP sockets connected to ``ip:port`` (Linux ``/proc``)."""
    try:
        addr = int.from_bytes(socket.inet_aton(ip), "little")
        remote = f"{addr:08X}:{port:04X}"
        with open("/proc/net/tcp", encoding="ascii") as f:
            next(f, None)
            return {int(p[9]) for p in (line.split() for line in f) if p[2] == remote}
    except (OSError, ValueError, IndexError):
        return set()


def _shutdown_sockets(inodes: set[int]) -> int:
    """Shut down (both directions) this process's sockets with these inodes; count them.

    The descriptors stay open (owned by libfranka); only the connection is ended, so a
    libfranka call blocked on it returns with an error instead of waiting forever.
    """
    if not inodes:
        return 0
    n = 0
    try:
        fds = os.listdir("/proc/self/fd")
    except OSError:
        return 0
    for name in fds:
        try:
            link = os.readlink(f"/proc/self/fd/{name}")
            if not (link.startswith("socket:[") and int(link[8:-1]) in inodes):
                continue
            dup = socket.fromfd(int(name), socket.AF_INET, socket.SOCK_STREAM)
        except (OSError, ValueError):
            continue
        try:
            dup.shutdown(socket.SHUT_RDWR)
            n += 1
        except OSError:
            pass
        finally:
            dup.close()
    return n


#: how long (s) a restored link must answer TCP before the background reconnection uses it
LINK_SETTLE_S = 2.0
#: interval (s) between the probes of a restored link while it settles. The robot's accept
#: queue is short (franky-sim: backlog 1, one connection served at a time): probing on every
#: call (1 kHz in the daemon's fault cycle) would fill it and make other connections time out.
LINK_RECHECK_S = 0.5


def _tcp_probe(ip: str, port: int, timeout: float) -> str | None:
    """Plain TCP connect to ``ip:port`` (releases the GIL); None if it answers, else why."""
    try:
        with socket.create_connection((ip, port), timeout=timeout):
            return None
    except OSError as exc:
        return f"no answer on {ip}:{port}: {exc.strerror or exc}"


class FrankaArm(ArmBackend):
    """A Franka arm in joint-velocity control through pylibfranka's external loop.

    Args:
        robot: the arm (7 joints; its limits are used by the brake in ``deactivate``).
        ip: address of the robot's FCI (Control's LAN port), e.g. ``172.16.0.2``.
        realtime: ``enforce`` (a real robot: libfranka refuses a kernel without real-time
            capabilities) or ``ignore`` (simulators and tests only).
        reconnect_backoff: first wait (s) between background reconnection attempts.
        reconnect_backoff_max: the wait doubles after each failure up to this (s).
        cutoff_frequency: first-order low-pass on the commands (Hz); 1000 or more disables it.
        collision_torque_thresholds: optional joint torque thresholds (N·m, 7 values) for
            ``set_collision_behavior``, applied in ``configure`` (lower = upper).
        collision_force_thresholds: optional Cartesian thresholds (N, N·m, 6 values); needed
            with the torque thresholds.

    Raises:
        HardwareInitError: pylibfranka missing, wrong joint count or an invalid argument.

    """

    name = "franka"
    clock = ClockKind.HAL
    options = FrankaOptions

    def __init__(
        self,
        robot: RobotSpec,
        ip: str = "172.16.0.2",
        realtime: str = "enforce",
        reconnect_backoff: float = 0.5,
        reconnect_backoff_max: float = 8.0,
        cutoff_frequency: float = 1000.0,
        *,
        collision_torque_thresholds: Sequence[float] | None = None,
        collision_force_thresholds: Sequence[float] | None = None,
    ) -> None:
        super().__init__(robot)
        if self.n_dof != 7:
            raise HardwareInitError(f"franka: a Franka arm has 7 joints, the spec has {self.n_dof}")
        if realtime not in ("enforce", "ignore"):
            raise HardwareInitError(
                f"franka: realtime must be 'enforce' or 'ignore', got {realtime!r}"
            )
        if not (reconnect_backoff > 0 and reconnect_backoff_max >= reconnect_backoff):
            raise HardwareInitError(
                "franka: need 0 < reconnect_backoff <= reconnect_backoff_max, got "
                f"{reconnect_backoff} and {reconnect_backoff_max}"
            )
        if not cutoff_frequency > 0:
            raise HardwareInitError(f"franka: cutoff_frequency must be > 0, got {cutoff_frequency}")
        if (collision_torque_thresholds is None) != (collision_force_thresholds is None):
            raise HardwareInitError(
                "franka: give both collision_torque_thresholds and collision_force_thresholds"
            )
        self._collision: tuple[list[float], list[float]] | None = None
        if collision_torque_thresholds is not None and collision_force_thresholds is not None:
            tq = [float(x) for x in collision_torque_thresholds]
            fc = [float(x) for x in collision_force_thresholds]
            if len(tq) != 7 or len(fc) != 6:
                raise HardwareInitError(
                    "franka: collision thresholds need 7 torques and 6 forces, "
                    f"got {len(tq)} and {len(fc)}"
                )
            self._collision = (tq, fc)
        self._pf: Any = _import_pylibfranka()
        self.ip = ip
        self.realtime = realtime
        self.reconnect_backoff = float(reconnect_backoff)
        self.reconnect_backoff_max = float(reconnect_backoff_max)
        self.cutoff_frequency = float(cutoff_frequency)
        self.period = float(robot.period)
        if self.cutoff_frequency < 1000.0:
            k = 2.0 * math.pi * self.cutoff_frequency * self.period
            self._filter_gain: float | None = k / (k + 1.0)
        else:
            self._filter_gain = None
        try:
            self._ip4: str | None = socket.gethostbyname(ip)
        except OSError:
            self._ip4 = None  # configure() reports libfranka's own text
        self._rt_config: Any = (
            self._pf.RealtimeConfig.kEnforce
            if realtime == "enforce"
            else self._pf.RealtimeConfig.kIgnore
        )
        self._robot: Any = None
        self._ctl: Any = None
        self._tcp: set[int] = set()
        self._lock = threading.Lock()
        #: sticky fault (ERROR or DISCONNECTED) until recover() succeeds.
        self._fault: HalStatus | None = None
        self.last_fault: str | None = None
        self._connected = False
        self._backoff = self.reconnect_backoff
        self._next_attempt = 0.0
        self._link_seen: float | None = None
        self._cmd = np.zeros(7)
        self._prev_cmd = np.zeros(7)
        self._filtered = np.zeros(7)
        self._ccsr = 0.0
        self._robot_mode = ""
        self._mode_names: dict[int, str] = {}
        self._t_start: float | None = None
        self._t_end: float | None = None
        self._t_last = 0.0
        #: added to the robot's clock so that ``t`` stays monotonic across reconnections.
        self._t_offset = 0.0
        self._rebase_time = False
        self._host_t_fault = 0.0
        self._activation_commands = 0
        # counters for diagnostics()
        self.packets = 0
        self.missed_packets = 0
        self.commands = 0
        self.udp_timeouts = 0
        self.control_errors = 0
        self.reconnect_attempts = 0
        self.link_probes = 0
        self.reconnects = 0
        self.recoveries = 0
        self.last_reconnect_error: str | None = None

    @classmethod
    def from_options(
        cls,
        robot: RobotSpec,
        options: BackendOptions,
        *,
        skin_channels: Mapping[str, str] | None = None,
    ) -> Self:
        """Build from ``[hal.franka]``."""
        o = expect_options(options, FrankaOptions, cls.name)
        return cls(
            robot,
            ip=o.ip,
            realtime=o.realtime,
            reconnect_backoff=o.reconnect_backoff,
            reconnect_backoff_max=o.reconnect_backoff_max,
            cutoff_frequency=o.cutoff_frequency,
        )

    # -- lifecycle hooks ---------------------------------------------------------------------
    def _on_configure(self) -> None:
        with self._lock:
            try:
                self._connect()
            except Exception as exc:
                hint = ""
                if isinstance(exc, self._pf.RealtimeException):
                    hint = " (realtime='ignore' is only for simulators and tests)"
                raise HardwareInitError(
                    f"franka: cannot connect to the robot at {self.ip}: {exc}{hint}"
                ) from exc
            try:
                if self._collision is not None:
                    tq, fc = self._collision
                    self._robot.set_collision_behavior(tq, tq, fc, fc)
                rs = self._robot.read_once()
            except Exception as exc:
                self._drop_robot(sever=True)
                raise HardwareInitError(f"franka: robot at {self.ip}: {exc}") from exc
            self._remember(rs)

    def _on_activate(self) -> None:
        with self._lock:
            if self._fault is not None:
                raise HardwareInitError(
                    f"franka: in fault ({self.last_error}); call recover() first"
                )
            robot = self._robot
            if robot is None:
                raise HardwareInitError("franka: not connected")
            try:
                ctl = robot.start_joint_velocity_control(self._pf.ControllerMode.JointImpedance)
            except Exception as exc:
                self._record_fault(exc)
                self._release_after_fault()
                raise HardwareInitError(f"franka: cannot start motion: {exc}") from exc
            self._ctl = ctl
            try:
                # The first command equals the current state: zero velocity and acceleration.
                rs, _ = ctl.readOnce()
                ctl.writeOnce(self._pf.JointVelocities([0.0] * 7))
            except Exception as exc:
                self._record_fault(exc)
                self._release_after_fault()
                raise HardwareInitError(f"franka: first command failed: {exc}") from exc
            self._remember(rs)
            self._cmd[:] = 0.0
            self._prev_cmd[:] = 0.0
            self._filtered[:] = 0.0
            self._t_start = self._t_last
            self._t_end = None
            self._activation_commands = 1
            self.commands += 1

    def _on_deactivate(self) -> None:
        with self._lock:
            ctl = self._ctl
            if ctl is None:
                return
            pf = self._pf
            try:
                self._brake(ctl)
                ctl.readOnce()
                last = pf.JointVelocities([0.0] * 7)
                last.motion_finished = True
                ctl.writeOnce(last)
            except Exception as exc:
                self._record_fault(exc)
                self._release_after_fault()
                return
            # A finished ActiveControl must not be read again (readOnce would block forever).
            self._ctl = None
            self._end_activation()
            self._cmd[:] = 0.0
            self._prev_cmd[:] = 0.0

    def _on_shutdown(self) -> None:
        with self._lock:
            # A healthy link lets libfranka cancel a leftover motion; a faulted one is cut first.
            sever = self._fault is HalStatus.DISCONNECTED
            if sever:
                _shutdown_sockets(self._tcp)
            self._ctl = None
            self._drop_robot(sever=True)

    # -- the cycle ---------------------------------------------------------------------------
    def read(self, state: JointState) -> HalStatus:
        """Wait for the robot's next packet and fill ``state``; never raises.

        Fills q, dq, tau (measured torques ``tau_J``), t (the robot's packet clock, s; after a
        reconnection it is rebased so that it never goes back) and robot_mode (libfranka's
        RobotMode name). While ACTIVE this is ``readOnce`` (the loop's clock);
        while INACTIVE it is ``Robot.read_once``.

        Returns:
            OK; ERROR or DISCONNECTED on a fault (text in ``last_error``), which stays until
            ``recover`` succeeds.

        """
        ctl = self._ctl
        if ctl is not None:
            try:
                rs, dt = ctl.readOnce()
            except Exception as exc:
                return self._fail(exc)
            self._fill(state, rs)
            missed = round(dt.to_sec() / self.period) - 1
            if missed > 0:
                self.missed_packets += missed
            return HalStatus.OK
        return self._read_inactive(state)

    def write(self, dq: FloatArray) -> HalStatus:
        """Command joint velocities ``dq`` (rad/s) for the packet just read; never raises.

        Returns:
            OK; ERROR when not active or on a control exception (e.g. a non-finite command);
            DISCONNECTED when the link is gone.

        """
        ctl = self._ctl
        if ctl is None:
            if self._fault is not None:
                return self._fault
            self.last_error = f"franka: write() while {self.lifecycle.value}"
            return HalStatus.ERROR
        cmd = self._cmd
        self._prev_cmd[:] = cmd
        gain = self._filter_gain
        if gain is None:
            cmd[:] = dq
        else:
            flt = self._filtered
            flt *= 1.0 - gain
            flt += gain * dq
            cmd[:] = flt
        try:
            ctl.writeOnce(self._pf.JointVelocities(cmd.tolist()))
        except Exception as exc:
            return self._fail(exc)
        self.commands += 1
        self._activation_commands += 1
        return HalStatus.OK

    # -- faults and recovery -----------------------------------------------------------------
    def recover(self) -> str | None:
        """Clear a fault: reconnect if needed, run libfranka's automatic error recovery.

        An explicit call is an operator's request: it tries to reconnect at once, ignoring the
        background backoff. On success the backend is INACTIVE without fault and ``activate``
        works again. Blocks while libfranka works (typically well under a second).

        Returns:
            None on success, else why it could not recover.

        """
        with self._lock:
            if self.lifecycle in (Lifecycle.UNCONFIGURED, Lifecycle.FINALIZED):
                return f"franka: recover() in state {self.lifecycle.value}"
            if self._ctl is not None:
                return "franka: a motion is active; deactivate before recovering"
            if not self._connected:
                reason = self._try_reconnect(time.monotonic(), RECOVER_PROBE_TIMEOUT)
                if reason is not None:
                    return reason
            robot = self._robot
            try:
                robot.automatic_error_recovery()
                rs = robot.read_once()
                # The mode can lag the recovery's answer by a few packets.
                for _ in range(RECOVERY_SETTLE_PACKETS):
                    if (
                        rs.current_errors
                        or rs.robot_mode != self._pf.RobotMode.AutomaticErrorRecovery
                    ):
                        break
                    rs = robot.read_once()
            except Exception as exc:
                self._record_fault(exc)
                if self._fault is HalStatus.DISCONNECTED:
                    self._release_after_fault()
                return f"franka: automatic error recovery failed: {exc}"
            self._remember(rs)
            if rs.current_errors:
                return f"franka: robot still reports errors after recovery: {rs.current_errors}"
            if self._robot_mode != "Idle":
                return (
                    f"franka: robot mode is {self._robot_mode} after recovery, not Idle "
                    "(user stop pressed, or guiding?)"
                )
            self._fault = None
            self.last_error = None
            self.recoveries += 1
            return None

    def poll_reconnect(self, now: float | None = None) -> bool:
        """Background reconnection with backoff; call it from time to time while in fault.

        Cheap when the link is up or the next attempt is not due. A due attempt first probes
        ``ip:1337`` with a plain TCP connect (at most 0.25 s, without holding the GIL); only
        once the port has answered for ``LINK_SETTLE_S`` (probed every ``LINK_RECHECK_S``)
        does it create the libfranka connection (which holds the GIL). A restored link leaves
        the backend in an ERROR fault: motion needs ``recover``.

        Args:
            now: current time on ``time.monotonic``'s clock (s); None reads it.

        Returns:
            True if the backend is connected (now or already).

        """
        if self._connected:
            return True
        now = time.monotonic() if now is None else now
        if now < self._next_attempt or self.lifecycle in (
            Lifecycle.UNCONFIGURED,
            Lifecycle.FINALIZED,
        ):
            return False
        # A server that has just started may accept TCP before it serves libfranka (and a
        # libfranka connection to such a server blocks, holding the GIL): connect only once
        # the port has answered for LINK_SETTLE_S.
        probe = self._probe(PROBE_TIMEOUT)
        if probe is not None:
            self.reconnect_attempts += 1
            self.last_reconnect_error = probe
            self._link_seen = None
            self._next_attempt = now + self._backoff
            self._backoff = min(2.0 * self._backoff, self.reconnect_backoff_max)
            return False
        if self._link_seen is None:
            self._link_seen = now
        if now - self._link_seen < LINK_SETTLE_S:
            self._next_attempt = now + LINK_RECHECK_S
            return False
        if not self._lock.acquire(blocking=False):
            return False  # recover() or another call is working on the link
        try:
            return self._connected or self._try_reconnect(now, PROBE_TIMEOUT) is None
        finally:
            self._lock.release()

    def diagnostics(self) -> dict[str, float | int | str | None]:
        """Link quality, mode, fault and counters (called off the hot path).

        ``loop_success_rate`` is the share of robot packets since ``activate`` that got a
        command from this loop (robot time based), a check independent of the robot's own
        ``control_command_success_rate`` (franky-sim always reports 1.0 there).
        """
        if self.lifecycle is Lifecycle.FINALIZED:
            connection = "closed"
        elif self._connected:
            connection = "connected"
        elif self.lifecycle is Lifecycle.UNCONFIGURED:
            connection = "not configured"
        else:
            connection = "disconnected"
        loop_rate: float | None = None
        if self._t_start is not None:
            t_end = self._t_last if self._t_end is None else self._t_end
            span = round((t_end - self._t_start) / self.period) + 1
            loop_rate = min(1.0, self._activation_commands / span) if span > 0 else None
        return {
            "ip": self.ip,
            "realtime": self.realtime,
            "connection": connection,
            "fault": None if self._fault is None else self._fault.name.lower(),
            "control_command_success_rate": self._ccsr,
            "loop_success_rate": loop_rate,
            "robot_mode": self._robot_mode,
            "robot_time": self._t_last,
            "last_error": self.last_error,
            "last_fault": self.last_fault,
            "packets": self.packets,
            "missed_packets": self.missed_packets,
            "commands": self.commands,
            "udp_timeouts": self.udp_timeouts,
            "control_errors": self.control_errors,
            "reconnect_attempts": self.reconnect_attempts,
            "link_probes": self.link_probes,
            "reconnects": self.reconnects,
            "last_reconnect_error": self.last_reconnect_error,
            "next_reconnect_in": (
                max(0.0, self._next_attempt - time.monotonic())
                if connection == "disconnected"
                else None
            ),
            "recoveries": self.recoveries,
            "cutoff_frequency": self.cutoff_frequency,
        }

    # -- internals ---------------------------------------------------------------------------
    def _connect(self) -> None:
        """Create the libfranka connection and remember its TCP socket (caller holds lock)."""
        ip4 = self._ip4
        before = _tcp_inodes(ip4, COMMAND_PORT) if ip4 else set()
        self._robot = self._pf.Robot(self.ip, self._rt_config)
        self._tcp = (_tcp_inodes(ip4, COMMAND_PORT) - before) if ip4 else set()
        self._connected = True
        self._backoff = self.reconnect_backoff
        self._rebase_time = self.packets > 0

    def _probe(self, timeout: float) -> str | None:
        """Plain TCP probe of the robot's command port (counted); None if it answers."""
        self.link_probes += 1
        return _tcp_probe(self._ip4 or self.ip, COMMAND_PORT, timeout)

    def _try_reconnect(self, now: float, probe_timeout: float) -> str | None:
        """One reconnection attempt (caller holds lock); None on success, else why.

        Args:
            now: current time on ``time.monotonic``'s clock (s), for the backoff.
            probe_timeout: timeout (s) of the TCP probe made before libfranka connects.

        """
        self.reconnect_attempts += 1
        self._drop_robot(sever=True)
        reason = self._probe(probe_timeout)
        if reason is None:
            try:
                self._connect()
            except Exception as exc:
                self._drop_robot(sever=True)
                reason = str(exc)
        self.last_reconnect_error = reason
        if reason is not None:
            wait = self._backoff
            self._next_attempt = now + wait
            self._backoff = min(2.0 * wait, self.reconnect_backoff_max)
            return f"franka: reconnect to {self.ip} failed: {reason}; next attempt in {wait:g} s"
        self.reconnects += 1
        if self._fault is HalStatus.DISCONNECTED:
            self._fault = HalStatus.ERROR  # link back, motion still needs recover()
        return None

    def _drop_robot(self, sever: bool) -> None:
        """Forget the Robot (caller holds lock); ``sever`` cuts its TCP connection first."""
        if sever and self._robot is not None:
            _shutdown_sockets(self._tcp)
        self._robot = None
        self._tcp = set()
        self._connected = False

    def _classify(self, exc: BaseException) -> HalStatus:
        """DISCONNECTED for network trouble, ERROR for everything else."""
        if isinstance(exc, self._pf.NetworkException):
            return HalStatus.DISCONNECTED
        text = str(exc)
        if "Net Exception" in text or "connection" in text.lower():
            return HalStatus.DISCONNECTED  # Poco's bare RuntimeError, closed connections
        return HalStatus.ERROR

    def _record_fault(self, exc: BaseException) -> HalStatus:
        """Store the fault and its libfranka text; returns its status."""
        status = self._classify(exc)
        text = str(exc).strip() or type(exc).__name__
        self.last_error = f"franka: {text}"
        self.last_fault = self.last_error
        self._host_t_fault = time.monotonic()
        if status is HalStatus.DISCONNECTED:
            self.udp_timeouts += int("Timeout" in text)
            if self._fault is not HalStatus.DISCONNECTED:
                self._next_attempt = time.monotonic() + self._backoff
        else:
            self.control_errors += 1
        if self._fault is not HalStatus.DISCONNECTED:
            self._fault = status
        return status

    def _release_after_fault(self) -> None:
        """Drop the motion (and on a lost link the Robot) without blocking on the link.

        On a live link the ActiveControl's destructor cancels the motion (StopMove). On a lost
        one the TCP connection is cut first, so that destructor fails fast instead of waiting
        forever for an answer, with the GIL held.
        """
        if self._fault is HalStatus.DISCONNECTED:
            _shutdown_sockets(self._tcp)
            self._ctl = None
            self._drop_robot(sever=False)
        else:
            self._ctl = None
        self._end_activation()
        if self.lifecycle is Lifecycle.ACTIVE:
            self.lifecycle = Lifecycle.INACTIVE

    def _end_activation(self) -> None:
        """Freeze the per-activation counters used by ``loop_success_rate``."""
        if self._t_start is not None and self._t_end is None:
            self._t_end = self._t_last

    def _fail(self, exc: BaseException) -> HalStatus:
        """Handle a failed read/write: record, drop the motion, go INACTIVE; return the status."""
        with self._lock:
            self._record_fault(exc)
            self._release_after_fault()
            assert self._fault is not None
            return self._fault

    def _read_inactive(self, state: JointState) -> HalStatus:
        """``read`` while INACTIVE: Robot.read_once if connected; the sticky fault if any."""
        fault = self._fault
        if not self._lock.acquire(timeout=self.period):
            # recover() or poll_reconnect() is working on the link: no new state this cycle.
            return fault or HalStatus.TIMEOUT
        try:
            robot = self._robot
            if robot is not None:
                try:
                    rs = robot.read_once()
                except Exception as exc:
                    if self._record_fault(exc) is HalStatus.DISCONNECTED:
                        self._release_after_fault()
                    assert self._fault is not None
                    return self._fault
                self._fill(state, rs)
                return fault or HalStatus.OK
        finally:
            self._lock.release()
        if fault is None:
            self.last_error = f"franka: read() while {self.lifecycle.value}"
            return HalStatus.ERROR
        time.sleep(self.period)  # no link: keep a loop that still calls us at its rate
        state.robot_mode = "Disconnected"
        return fault

    def _fill(self, state: JointState, rs: Any) -> None:
        """Copy a libfranka RobotState into ``state`` and the diagnostics."""
        state.q[:] = rs.q
        state.dq[:] = rs.dq
        state.tau[:] = rs.tau_J
        t = rs.time.to_sec()
        if self._rebase_time:
            # A new connection restarts the robot's packet clock: continue from the last time,
            # plus the host time since the fault (approximately the outage).
            self._rebase_time = False
            gap = max(self.period, time.monotonic() - self._host_t_fault)
            self._t_offset = self._t_last + gap - t
        t += self._t_offset
        state.t = t
        self._t_last = t
        mode = rs.robot_mode
        key = int(mode)
        name = self._mode_names.get(key)
        if name is None:
            name = self._mode_names[key] = str(mode.name)
        state.robot_mode = name
        self._robot_mode = name
        self._ccsr = rs.control_command_success_rate
        self.packets += 1

    def _remember(self, rs: Any) -> None:
        """Keep what a read outside ``read`` learned (mode, time, link quality)."""
        self._fill(JointState.zeros(7), rs)

    def _brake(self, ctl: Any) -> None:
        """Bring the command to rest within the robot's limits if it is not there already."""
        v = self._cmd.copy()
        a = (self._cmd - self._prev_cmd) / self.period
        if np.max(np.abs(v)) < REST_VELOCITY and np.max(np.abs(a)) < REST_ACCELERATION:
            return
        import ruckig  # the daemon's own dependency; only needed on this rare path

        n = 7
        otg = ruckig.Ruckig(n, self.period)
        inp = ruckig.InputParameter(n)
        out = ruckig.OutputParameter(n)
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.synchronization = ruckig.Synchronization.No
        spec = self.robot
        ddq_max = np.asarray(spec.ddq_max, dtype=float)
        dddq_max = np.asarray(spec.dddq_max, dtype=float)
        inp.current_position = [0.0] * n
        inp.current_velocity = v.tolist()
        inp.current_acceleration = np.clip(a, -ddq_max, ddq_max).tolist()
        inp.target_velocity = [0.0] * n
        inp.target_acceleration = [0.0] * n
        inp.max_velocity = list(spec.dq_max)
        inp.max_acceleration = ddq_max.tolist()
        inp.max_jerk = dddq_max.tolist()
        jv = self._pf.JointVelocities
        for _ in range(int(MAX_BRAKE_TIME / self.period)):
            result = otg.update(inp, out)
            ctl.readOnce()
            ctl.writeOnce(jv(list(out.new_velocity)))
            self.commands += 1
            self._activation_commands += 1
            out.pass_to_input(inp)
            if result != ruckig.Result.Working:
                break
        self._cmd[:] = 0.0
