"""The daemon: builds every stage from the configuration and runs the fixed-rate loop.

One cycle, in order (each step owned by one module)::

    arm.read(state)                 hal backend          joint state (rad, rad/s)
    kin.update(q)                   skind.model.kinematics     placements + Jacobians
    perception.update(t, kin)       skind.perception     CAN frames -> points (base frame)
    commands from Zenoh             skind.api.server      goal / stop (queued by Zenoh threads)
    tracker.update(p, R)            skind.control.tracking       task twist towards the goal
    controller.compute(...)         skind.control        joint-velocity command
    limiter.step(target)            skind.control.limiter        ruckig: velocity/acceleration/jerk
    arm.write(cmd)                  hal backend
    arm.advance()                   hal (simulation only: the world and its skin move one period)
    telemetry.offer_*(...)          skind.api.server      copied out; sent by its own thread

The loop thread owns the mode; Zenoh threads only queue commands (a ``deque``) and read the mode.
"""

from __future__ import annotations

import collections
import gc
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from types import FrameType
from typing import Any

import numpy as np

from hal.interface import ArmBackend, ClockKind, HalStatus, JointState, Lifecycle
from hal.jit import kernel
from hal.types import FloatArray
from skind.api.goals import Goal
from skind.config import SkindConfig
from skind.control.limiter import CommandMonitor, LimiterOutcome
from skind.control.tracking import matrix_to_quat
from skind.errors import GoalError, SkindError
from skind.runtime.builder import Components, build_components
from skind.runtime.sdnotify import Notifier
from skind.runtime.timing import CycleStats, HybridTimer

log = logging.getLogger("skind")

#: at start-up, the loop holds the arm up to this long (s, loop clock) for every skin sensor to
#: report before it opens Zenoh: a client that sees the daemon alive can send a goal at once
SETTLE_S = 1.0


class Mode:
    """The daemon's modes, as published in ``state.mode``."""

    IDLE = "idle"
    MOVING = "moving"
    REACHED = "reached"
    STOPPING = "stopping"
    STOPPED = "stopped"
    FAULT = "fault"


@dataclass
class _Recovery:
    """A recover request handed from a Zenoh worker thread to the loop thread."""

    done: threading.Event = field(default_factory=threading.Event)
    error: str | None = None


class Daemon:
    """The control daemon; also the DaemonPort that the Zenoh interface calls.

    Args:
        cfg: validated configuration.
        components: prebuilt components (tests inject); built from ``cfg`` when None.
        zenoh: open the Zenoh interface.
    """

    def __init__(
        self,
        cfg: SkindConfig,
        components: Components | None = None,
        zenoh: bool = True,
    ) -> None:
        self.cfg = cfg
        self.c = components if components is not None else build_components(cfg)
        if zenoh and self.c.telemetry is None:
            from skind.api.server import ZenohInterface

            self.c.telemetry = ZenohInterface(
                cfg.zenoh, cfg.robot.name, self, cfg.workspace, cfg.controller.ik
            )
        self.arm: ArmBackend = self.c.arm
        self.period = cfg.loop.period
        n = self.arm.n_dof
        self.state = JointState.zeros(n)
        self.stats = CycleStats(self.period)
        lim = cfg.robot.limits
        self.monitor = CommandMonitor(lim.dq_max, lim.ddq_max, lim.dddq_max, self.period)
        self.notifier = Notifier()
        self._mode = Mode.IDLE
        self.fault: str | None = None
        self.stop_cause: str | None = None
        self.goal_id: str | None = None
        self.seq = 0
        self.cycles = 0
        self.read_timeouts = 0
        self.controller_fallbacks = 0
        self._commands: collections.deque[tuple[str, Goal | None]] = collections.deque()
        self._recovery: _Recovery | None = None
        self._recover_lock = threading.Lock()
        self._stop_event = threading.Event()
        self._target = np.zeros(n)
        self._state_every = max(1, round(cfg.loop.rate_hz / cfg.zenoh.state_rate_hz))
        self._last_watchdog = 0.0
        self._points_t = -math.inf
        max_abs(self.state.dq)  # compile before the first cycle
        self.t = 0.0
        self.started = False
        self.closed = False
        #: the Zenoh interface is open (run() opens it once the skin has reported)
        self.telemetry_open = False

    # -- DaemonPort (called from Zenoh threads) ----------------------------------------------
    @property
    def mode(self) -> str:
        """Current mode (see :class:`Mode`)."""
        return self._mode

    def submit_goal(self, goal: Goal) -> None:
        """Queue a goal; GoalError if the daemon cannot take one now."""
        if self._mode == Mode.FAULT:
            raise GoalError(f"daemon is in fault: {self.fault}; call recover first")
        unknown = self.c.perception.n_unknown if self.c.perception is not None else 0
        if unknown:
            raise GoalError(
                f"protective stop: {unknown} skin sensors report no valid data "
                "(stale, faulted or never received); the goal is refused until data is fresh"
            )
        self._commands.append(("goal", goal))

    def submit_stop(self) -> None:
        """Queue a controlled stop."""
        self._commands.append(("stop", None))

    def recover(self) -> str:
        """Clear a fault: the backend's error recovery, then re-activation by the loop thread.

        Blocks (seconds); called from the Zenoh interface's worker thread. Returns the mode.
        """
        with self._recover_lock:
            if self._mode != Mode.FAULT:
                return self._mode
            reason = self.arm.recover()
            if reason is not None:
                raise SkindError(f"recovery failed: {reason}")
            req = _Recovery()
            self._recovery = req
            if not req.done.wait(timeout=10.0):
                self._recovery = None
                raise SkindError("recovery timed out waiting for the control loop")
            if req.error is not None:
                raise SkindError(f"recovery failed: {req.error}")
            return self._mode

    def diagnostics(self) -> dict[str, Any]:
        """Loop timing, controller and driver counters (called from the telemetry thread)."""
        comp, _, _ = self.stats.window(max(0, self.stats.count - 1000))
        p50, p99, mx = CycleStats.percentiles_us(comp)
        d: dict[str, Any] = {
            "t": self.t,
            "mode": self._mode,
            "fault": self.fault,
            "stop_cause": self.stop_cause,
            "loop": {
                "rate_hz": self.cfg.loop.rate_hz,
                "cycles": self.stats.count,
                "compute_us_p50": p50,
                "compute_us_p99": p99,
                "compute_us_max": mx,
                "overruns": self.stats.overruns,
                "read_timeouts": self.read_timeouts,
            },
            "command": self.monitor.as_dict(),
            "controller": {
                "kind": self.c.controller.name,
                "fallbacks": self.controller_fallbacks,
                "limiter_errors": self.c.limiter.errors,
            },
            "hal": {"backend": self.arm.name, **self.arm.diagnostics()},
        }
        if self.c.perception is not None:
            d["skin"] = self.c.perception.diagnostics()
        return d

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> None:
        """Configure and activate the arm, open telemetry, start the status thread."""
        arm = self.arm
        if self.c.perception is not None:
            self.c.perception.open()  # a virtual bus delivers only to buses open when sent
        if arm.lifecycle is Lifecycle.UNCONFIGURED:
            arm.configure()
        if arm.read(self.state) is not HalStatus.OK:
            raise SkindError(f"{arm.name}: first read failed: {arm.last_error}")
        arm.activate()
        self.c.limiter.reset(np.zeros(arm.n_dof))
        self.c.kin.update(self.state.q)
        self.started = True

    def open_telemetry(self) -> None:
        """Open the Zenoh interface (goals, state, liveliness) if configured and not yet open.

        :meth:`run` opens it once the skin has reported (see :meth:`_settle`), so a client that
        sees the daemon alive can send a goal at once.
        """
        if self.c.telemetry is not None and not self.telemetry_open:
            self.c.telemetry.open()
            self.telemetry_open = True

    def _paced_cycle(self, timer: HybridTimer, host_paced: bool) -> None:
        """One cycle, after waiting for its period when the host clock paces the loop."""
        late = timer.wait() if (host_paced or self._mode == Mode.FAULT) else 0.0
        self.cycle(late)

    def _settle(self, timer: HybridTimer, host_paced: bool) -> None:
        """Hold the arm for up to SETTLE_S (loop clock) until every skin sensor has reported."""
        perception = self.c.perception
        if perception is None or self.c.telemetry is None or self.telemetry_open:
            return
        t_end = self.state.t + SETTLE_S
        while perception.n_unknown and not self._stop_event.is_set() and self.state.t < t_end:
            self._paced_cycle(timer, host_paced)
            self._watchdog()
        if perception.n_unknown:
            log.warning(
                "%d skin sensors still silent after %.1f s; goals are refused until they report",
                perception.n_unknown,
                SETTLE_S,
            )

    def request_stop(self) -> None:
        """Ask the loop to brake the arm and return (thread- and signal-safe)."""
        self._stop_event.set()

    def close(self) -> None:
        """Deactivate and release everything; safe to call twice."""
        if self.closed:
            return
        self.closed = True
        self.notifier.stopping()
        if self.c.telemetry is not None and self.telemetry_open:
            self.c.telemetry.close()
        self.c.close()
        self.notifier.close()

    # -- the loop ------------------------------------------------------------------------------
    def run(self, duration: float | None = None, max_cycles: int | None = None) -> None:
        """Run cycles until request_stop(), ``duration`` (s, loop clock) or ``max_cycles``.

        Ends with a controlled stop: the arm brakes to rest within its limits.
        """
        if not self.started:
            self.start()
        arm = self.arm
        timer = HybridTimer(self.period, self.cfg.loop.spin_s)
        host_paced = arm.clock is ClockKind.HOST
        t_end = None if duration is None else self.state.t + duration
        self._settle(timer, host_paced)
        self.open_telemetry()
        self.notifier.ready(status="control loop running")
        while not self._stop_event.is_set():
            self._paced_cycle(timer, host_paced)
            if max_cycles is not None and self.cycles >= max_cycles:
                break
            if t_end is not None and self.t >= t_end:
                break
            self._watchdog()
        self._brake_to_rest(timer)
        arm.deactivate()

    def cycle(self, late: float = 0.0) -> None:
        """One control cycle (see the module docstring)."""
        c = self.c
        arm = self.arm
        st = self.state
        if self._mode == Mode.FAULT:
            self._fault_cycle()
            return
        status = arm.read(st)
        t0 = time.perf_counter()
        if status is HalStatus.TIMEOUT:
            self.read_timeouts += 1
            return
        if status is not HalStatus.OK:
            self._enter_fault(arm.last_error or f"{arm.name}: {status.name}")
            return
        self.t = st.t
        kin = c.kin
        kin.update(st.q)
        c.body.update(kin)  # capsules now: the self-filter and the controller share them
        perception = c.perception
        if perception is not None:
            perception.update(st.t, kin)
        self._take_commands()
        self._control(st)
        self.monitor.observe(c.limiter.velocity)
        if arm.write(c.limiter.velocity) is not HalStatus.OK:
            self._enter_fault(arm.last_error or f"{arm.name}: write failed")
            return
        self.stats.record(time.perf_counter() - t0, late)
        arm.advance()
        if c.recorder is not None:
            c.recorder.record_joints(st.t, st.q, st.dq)
        self.cycles += 1
        if self.cycles % self._state_every == 0:
            self._offer_state()
            self._offer_points()

    # -- pieces of a cycle --------------------------------------------------------------------
    def _take_commands(self) -> None:
        cmds = self._commands
        while cmds:
            kind, goal = cmds.popleft()
            if kind == "stop":
                self.c.tracker.clear()
                self.goal_id = None
                self.stop_cause = "stop requested"
                self._mode = Mode.STOPPING
            elif goal is not None and self._mode != Mode.FAULT:
                self.c.tracker.set_goal(goal.position, goal.orientation, goal.max_speed)
                self.goal_id = goal.id
                self.stop_cause = None
                self._mode = Mode.MOVING

    def _control(self, st: JointState) -> None:
        c = self.c
        mode = self._mode
        perception = c.perception
        if perception is not None and perception.n_unknown and mode in (Mode.MOVING, Mode.REACHED):
            self.stop_cause = (
                f"protective stop: {perception.n_unknown} skin sensors unknown "
                "(stale, faulted or never received)"
            )
            self.c.tracker.clear()
            mode = self._mode = Mode.STOPPING
        if mode in (Mode.MOVING, Mode.REACHED):
            p, R = c.kin.tool_pose()
            tracker = c.tracker
            c.task.xdot[:] = tracker.update(p, R)
            c.task.use_orientation = tracker.has_orientation
            out = self._target
            result = c.controller.compute(c.kin, st.q, st.dq, c.task, c.cloud, out)
            if result != c.ok_status:
                self.controller_fallbacks += 1
                out[:] = 0.0
            outcome = c.limiter.step(out)
            self._update_reached(st)
        else:
            outcome = c.limiter.stop()
            if mode == Mode.STOPPING and c.limiter.at_rest():
                self._mode = Mode.STOPPED
        if outcome is LimiterOutcome.ERROR:
            log.warning("limiter: %s", c.limiter.last_error)

    def _update_reached(self, st: JointState) -> None:
        tracker = self.c.tracker
        settled = max_abs(st.dq) < self.cfg.controller.goal.settle_speed
        if tracker.within_tolerance() and settled:
            self._mode = Mode.REACHED
        elif self._mode == Mode.REACHED and tracker.position_error > 2 * tracker.cfg.tolerance:
            self._mode = Mode.MOVING

    def _enter_fault(self, why: str) -> None:
        self.fault = why
        self._mode = Mode.FAULT
        self.c.tracker.clear()
        self.goal_id = None
        self.c.limiter.reset(np.zeros(self.arm.n_dof))
        try:
            self.arm.deactivate()
        except Exception as exc:  # a dead link may refuse even this; the fault text stays
            log.warning("deactivate after fault: %s", exc)
        log.error("fault: %s", why)
        self._offer_state()

    def _fault_cycle(self) -> None:
        """In fault no motion is commanded; a recover request re-activates the arm here.

        Backends that can lose their link (``poll_reconnect``) try to reconnect with backoff
        meanwhile; the fault still needs an operator's recover.
        """
        poll = getattr(self.arm, "poll_reconnect", None)
        if poll is not None and self._recovery is None and not self._recover_lock.locked():
            poll()
        req = self._recovery
        if req is not None:
            self._recovery = None
            try:
                self.arm.activate()
                if self.arm.read(self.state) is not HalStatus.OK:
                    raise SkindError(self.arm.last_error or "read failed after recovery")
            except Exception as exc:  # the backend's own error text goes to the client
                req.error = str(exc)
            else:
                self.c.limiter.reset(np.zeros(self.arm.n_dof))
                self.monitor.reset(np.zeros(self.arm.n_dof))
                self.fault = None
                self.stop_cause = None
                self._mode = Mode.IDLE
            req.done.set()
        self.cycles += 1
        if self.cycles % self._state_every == 0:
            self._offer_state()

    def _brake_to_rest(self, timer: HybridTimer) -> None:
        """Controlled stop at the end of a run: ruckig brake until the command is at rest."""
        if self._mode == Mode.FAULT:
            return
        self.c.tracker.clear()
        self._mode = Mode.STOPPING
        self.stop_cause = "daemon shutting down"
        host_paced = self.arm.clock is ClockKind.HOST
        for _ in range(int(5.0 / self.period)):
            if self._mode != Mode.STOPPING:
                break
            if host_paced:
                timer.wait()
            self.cycle()
        self._offer_state()

    def _offer_state(self) -> None:
        tel = self.c.telemetry
        if tel is None:
            return
        p, R = self.c.kin.tool_pose()
        st = self.state
        perception = self.c.perception
        self.seq += 1
        tel.offer_state(
            t=st.t,
            seq=self.seq,
            mode=self._mode,
            q=st.q,
            dq=st.dq,
            ee_position=p,
            ee_orientation=matrix_to_quat(R),
            goal_id=self.goal_id,
            min_distance=self.c.controller.min_distance,
            stale_sensors=0 if perception is None else perception.n_unknown,
            fault=self.fault,
            stop_cause=self.stop_cause if self._mode in (Mode.STOPPING, Mode.STOPPED) else None,
        )

    def _offer_points(self) -> None:
        """Publish the cloud when new skin data was localized since the last publication."""
        tel = self.c.telemetry
        cloud = self.c.cloud
        if tel is None or self.c.perception is None or cloud.t <= self._points_t:
            return
        self._points_t = cloud.t
        tel.offer_points(cloud.t, cloud.valid_points, cloud.sensor_ids[: cloud.n])

    def _watchdog(self) -> None:
        interval = self.notifier.watchdog_interval
        if interval is None:
            return
        now = time.monotonic()
        if now - self._last_watchdog >= interval and self._mode != Mode.FAULT:
            self._last_watchdog = now
            self.notifier.watchdog()


@kernel
def max_abs(x: FloatArray) -> float:
    """``max(|x|)`` of a non-empty vector (NaN if it holds one), as ``np.max(np.abs(x))``."""
    peak = abs(x[0])
    for i in range(1, x.shape[0]):
        a = abs(x[i])
        if a > peak or a != a:
            peak = a
    return float(peak)


class StatusPrinter:
    """Prints one status line per second from its own thread (never from the loop thread)."""

    def __init__(self, daemon: Daemon, stream: Any = None, interval: float = 1.0) -> None:
        self.daemon = daemon
        self.stream = stream if stream is not None else sys.stdout
        self.interval = interval
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="skind-status", daemon=True)
        self._since = 0

    def start(self) -> None:
        """Start printing."""
        self._thread.start()

    def stop(self) -> None:
        """Stop printing and print a last line."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.print_line()

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self.print_line()

    def print_line(self) -> None:
        """One line: time, mode, EE position, loop p50/p99, overruns."""
        d = self.daemon
        comp, _, self._since = d.stats.window(self._since)
        p50, p99, _ = CycleStats.percentiles_us(comp)
        p, _ = d.c.kin.tool_pose()
        extra = ""
        if d.c.perception is not None:
            extra = f" points={d.c.cloud.n} unknown={d.c.perception.n_unknown}"
        md = d.c.controller.min_distance
        if md is not None:
            extra += f" min_dist={md:.3f}m"
        cause = f" ({d.fault or d.stop_cause})" if d.mode in (Mode.FAULT, Mode.STOPPED) else ""
        print(
            f"t={d.t:8.3f}s mode={d.mode}{cause} ee=({p[0]:+.3f},{p[1]:+.3f},{p[2]:+.3f}) "
            f"loop p50={p50:.0f}us p99={p99:.0f}us overruns={d.stats.overruns}{extra}",
            file=self.stream,
            flush=True,
        )


def run_daemon(
    cfg: SkindConfig,
    duration: float | None = None,
    recorder: Any = None,
    status_lines: bool = True,
) -> int:
    """Run the daemon until SIGINT/SIGTERM or ``duration`` (s); brake, close, return 0."""
    from skind.runtime.rt import apply_realtime

    components = build_components(cfg, recorder=recorder)
    daemon = Daemon(cfg, components)
    previous: dict[signal.Signals, Any] = {}

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        daemon.request_stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, _on_signal)
    printer = StatusPrinter(daemon) if status_lines else None
    try:
        daemon.start()
        for w in apply_realtime(cfg.loop.rt):
            print(f"skind: warning: {w}", file=sys.stderr, flush=True)
        if printer is not None:
            printer.start()
        daemon.run(duration=duration)
    finally:
        if printer is not None:
            printer.stop()
        daemon.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        # undo gc.freeze (skind.runtime.rt) so that the daemon's objects are freed before
        # interpreter
        # teardown instead of being reported as leaked by the extension modules
        gc.unfreeze()
        gc.collect()
    return 0
