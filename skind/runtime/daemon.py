"""The daemon: modes, faults and lifecycle around the control cycle (:mod:`skind.runtime.cycle`).

Modes (:class:`~skind.runtime.ports.Mode`, published in ``state.mode``)::

    idle/stopped --goal--> moving --within tolerance, settled--> reached --pushed off--> moving
    any but fault --stop--> stopping --at rest--> stopped
    moving/reached --a skin sensor unknown--> stopping (protective stop)
    any --read/write failure--> fault --recover (backend's recovery, re-activation)--> idle

The loop thread owns the mode; the API's threads only queue commands (a ``deque`` of at most
``COMMAND_QUEUE``; a full queue refuses the command) and read the mode. Entering ``fault``
drops every queued command, and in ``fault`` nothing is queued (a goal is refused, a stop has
nothing to stop): recovery starts from ``idle`` with an empty queue and replays nothing.

Start: configure and activate the arm, hold it until every skin sensor has reported (at most
``SETTLE_S``), then open the API. End: a ruckig brake to rest, then deactivate.

systemd (:mod:`skind.runtime.sdnotify`): ``WATCHDOG=1`` every half ``WatchdogSec`` while the
loop thread cycles, in ``fault`` too (the watchdog guards a hung loop, not a faulted robot);
``STATUS=`` whenever the mode or its cause changes, sent by the loop thread after that cycle.
"""

from __future__ import annotations

import collections
import gc
import logging
import math
import signal
import threading
import time
from dataclasses import dataclass, field
from types import FrameType
from typing import Any

import numpy as np

from hal.interface import ArmBackend, ClockKind, HalStatus, JointState, Lifecycle
from skind.api.goals import Goal
from skind.config import SkindConfig
from skind.control.limiter import CommandMonitor
from skind.errors import GoalError, SkindError
from skind.runtime.builder import Components, build_components
from skind.runtime.cycle import ControlCycle, max_abs
from skind.runtime.ports import JointRecorder, Mode
from skind.runtime.sdnotify import Notifier
from skind.runtime.status import StatusPrinter
from skind.runtime.timing import CycleStats, HybridTimer

log = logging.getLogger("skind")

#: at start-up, the loop holds the arm up to this long (s, loop clock) for every skin sensor to
#: report before it opens Zenoh: a client that sees the daemon alive can send a goal at once
SETTLE_S = 1.0
#: commands (goals, stops) the API's threads may queue for the loop before one is refused
COMMAND_QUEUE = 64


@dataclass
class _Recovery:
    """A recover request handed from a Zenoh worker thread to the loop thread."""

    done: threading.Event = field(default_factory=threading.Event)
    error: str | None = None


class Daemon(ControlCycle):
    """The control daemon; also the :class:`~skind.runtime.ports.DaemonPort` the API server calls.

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
        #: held by the API's threads to queue a command and by the loop to enter fault, so no
        #: command slips into the queue between the mode check and the fault's drop
        self._submit_lock = threading.Lock()
        #: commands dropped on entering fault, and refused because the queue was full
        self.dropped_commands = 0
        self.refused_commands = 0
        self._recovery: _Recovery | None = None
        self._recover_lock = threading.Lock()
        self._stop_event = threading.Event()
        self._target = np.zeros(n)
        self._state_every = max(1, round(cfg.loop.rate_hz / cfg.zenoh.state_rate_hz))
        self._last_watchdog = 0.0
        self._watchdog_interval = self.notifier.watchdog_interval
        #: mode and stop cause of the last STATUS= sent (None: none sent yet)
        self._status_mode: Mode | None = None
        self._status_cause: str | None = None
        self._points_t = -math.inf
        max_abs(self.state.dq)  # compile before the first cycle
        self.t = 0.0
        self.started = False
        self.closed = False
        #: the Zenoh interface is open (run() opens it once the skin has reported)
        self.telemetry_open = False
        #: when the daemon was built (s, monotonic): "ready" is logged relative to it
        self._t_created = time.monotonic()

    # -- DaemonPort (called from the API server's threads) ----------------------------------
    @property
    def mode(self) -> Mode:
        """Current mode."""
        return self._mode

    def submit_goal(self, goal: Goal) -> None:
        """Queue a goal; GoalError if the daemon cannot take one now (fault, stale skin, full)."""
        with self._submit_lock:
            if self._mode == Mode.FAULT:
                raise GoalError(f"daemon is in fault: {self.fault}; call recover first")
            unknown = self.c.perception.n_unknown if self.c.perception is not None else 0
            if unknown:
                raise GoalError(
                    f"protective stop: {unknown} skin sensors report no valid data "
                    "(stale, faulted or never received); the goal is refused until data is fresh"
                )
            if len(self._commands) >= COMMAND_QUEUE:
                self.refused_commands += 1
                raise GoalError(self._queue_full())
            self._commands.append(("goal", goal))

    def submit_stop(self) -> None:
        """Queue a controlled stop; in ``fault`` nothing moves, so nothing is queued.

        Raises:
            SkindError: the command queue is full.

        """
        with self._submit_lock:
            if self._mode == Mode.FAULT:
                return  # replayed after recovery, it would turn the recovered idle into stopped
            if len(self._commands) >= COMMAND_QUEUE:
                self.refused_commands += 1
                raise SkindError(self._queue_full())
            self._commands.append(("stop", None))

    def _queue_full(self) -> str:
        return (
            f"command queue full: {len(self._commands)} commands wait for the control loop "
            f"(at most {COMMAND_QUEUE}); the command is refused"
        )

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
            "commands": {
                "queued": len(self._commands),
                "dropped_in_fault": self.dropped_commands,
                "refused_queue_full": self.refused_commands,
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
            self._notify()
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
        self._status_mode, self._status_cause = self._mode, self.stop_cause
        self.notifier.ready(status=self.status_text())
        log.info(
            "ready %.1f s after start (a first start includes compiling the numba kernels): "
            "control loop running%s",
            time.monotonic() - self._t_created,
            ", API open" if self.telemetry_open else "",
        )
        while not self._stop_event.is_set():
            self._paced_cycle(timer, host_paced)
            if max_cycles is not None and self.cycles >= max_cycles:
                break
            if t_end is not None and self.t >= t_end:
                break
            self._notify()
        self._brake_to_rest(timer)
        self._notify()
        arm.deactivate()

    # -- faults --------------------------------------------------------------------------------
    def _enter_fault(self, why: str) -> None:
        self.fault = why
        with self._submit_lock:
            self._mode = Mode.FAULT
            dropped = [
                kind if goal is None else f"{kind} {goal.id}" for kind, goal in self._commands
            ]
            self._commands.clear()
        self.c.tracker.clear()
        self.goal_id = None
        self.c.limiter.reset(np.zeros(self.arm.n_dof))
        try:
            self.arm.deactivate()
        except Exception as exc:  # a dead link may refuse even this; the fault text stays
            log.warning("deactivate after fault: %s", exc)
        log.error("fault: %s", why)
        if dropped:
            self.dropped_commands += len(dropped)
            log.info("fault: dropped %d queued commands: %s", len(dropped), ", ".join(dropped))
        self._offer_state()

    def _fault_cycle(self) -> None:
        """In fault no motion is commanded; a recover request re-activates the arm here.

        Backends that can lose their link try to reconnect with backoff meanwhile
        (:meth:`~hal.interface.ArmBackend.poll_reconnect`); the fault still needs an operator's
        recover.
        """
        if self._recovery is None and not self._recover_lock.locked():
            self.arm.poll_reconnect()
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
            self._notify()
        self._offer_state()

    def status_text(self) -> str:
        """``mode=<mode>``, plus the fault or stop cause in parentheses when there is one."""
        mode = self._mode
        if mode is Mode.FAULT:
            cause = self.fault
        elif mode in (Mode.STOPPING, Mode.STOPPED):
            cause = self.stop_cause
        else:
            cause = None
        return f"mode={mode}" if cause is None else f"mode={mode} ({cause})"

    def _notify(self) -> None:
        """After a cycle, on the loop thread: STATUS= on a change, WATCHDOG=1 when due.

        Two identity comparisons when nothing changed (a fault's text changes only with the
        mode); the text is built and sent only on a change.
        """
        if self._mode is not self._status_mode or self.stop_cause is not self._status_cause:
            self._status_mode, self._status_cause = self._mode, self.stop_cause
            self.notifier.notify(status=self.status_text())
        interval = self._watchdog_interval
        if interval is None:
            return
        now = time.monotonic()
        if now - self._last_watchdog >= interval:
            self._last_watchdog = now
            self.notifier.watchdog()


def run_daemon(
    cfg: SkindConfig,
    duration: float | None = None,
    recorder: JointRecorder | None = None,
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
            log.warning("%s", w)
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
