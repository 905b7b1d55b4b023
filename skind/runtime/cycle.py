"""One cycle of the 1 kHz loop: its steps in order, each owned by one module.

::

    1. arm.read(state)             hal backend             joint state (rad, rad/s, N·m)
    2. kin.update(q), body.update  skind.model             placements, Jacobians, capsules
    3. perception.update(t, kin)   skind.perception        CAN frames -> points (base frame)
    4. commands from the API       skind.api.server        goal / stop (queued by its threads)
    5. tracker.update(p, R)        skind.control.tracking  task twist towards the goal
    6. controller.compute(...)     skind.control           joint-velocity command (rad/s)
    7. limiter.step(target)        skind.control.limiter   ruckig: velocity, acceleration, jerk
    8. arm.write(cmd)              hal backend
       arm.advance()               hal (simulation only)   the world and its skin move one period
    9. telemetry.offer_*(...)      skind.api.server        copied out; sent by its own thread

Compute time is taken from after the read (which may block on the robot's clock) to after the
write; the world's step is not control time. Method lookups are hoisted into locals and nothing
is allocated: the cycle only fills preallocated arrays.

:class:`ControlCycle` holds the steps; :class:`~skind.runtime.daemon.Daemon` derives from it
and owns the modes' entry and exit (faults, recovery, start and stop).
"""

from __future__ import annotations

import collections
import logging
import time
from abc import ABC, abstractmethod

from hal.interface import ArmBackend, HalStatus, JointState
from hal.jit import kernel
from hal.types import FloatArray
from skind.api.goals import Goal
from skind.config import SkindConfig
from skind.control.limiter import CommandMonitor, LimiterOutcome
from skind.control.tracking import matrix_to_quat
from skind.runtime.builder import Components
from skind.runtime.ports import Mode
from skind.runtime.timing import CycleStats

log = logging.getLogger("skind")


class ControlCycle(ABC):
    """The steps of one control cycle, run by :meth:`cycle`.

    The daemon sets the attributes below and supplies the fault handling; the loop thread
    alone calls :meth:`cycle` and owns the mode.
    """

    cfg: SkindConfig
    c: Components
    arm: ArmBackend
    #: the joint state, filled in place by ``arm.read``.
    state: JointState
    stats: CycleStats
    monitor: CommandMonitor
    _mode: Mode
    fault: str | None
    stop_cause: str | None
    goal_id: str | None
    #: loop time (s) of the last state read.
    t: float
    seq: int
    cycles: int
    read_timeouts: int
    controller_fallbacks: int
    #: requests from the API's threads: ("goal", goal) or ("stop", None).
    _commands: collections.deque[tuple[str, Goal | None]]
    #: the controller's output (rad/s), preallocated.
    _target: FloatArray
    #: state samples are offered every this many cycles.
    _state_every: int
    #: time of the last cloud offered to the API server.
    _points_t: float

    @abstractmethod
    def _enter_fault(self, why: str) -> None:
        """Stop commanding motion and enter ``fault`` with reason ``why``."""

    @abstractmethod
    def _fault_cycle(self) -> None:
        """A cycle in ``fault``: no motion; recovery and reconnection happen here."""

    def cycle(self, late: float = 0.0) -> None:
        """One control cycle: the steps of the module docstring, in order."""
        c = self.c
        arm = self.arm
        st = self.state
        if self._mode == Mode.FAULT:
            self._fault_cycle()
            return
        status = arm.read(st)  # 1. joint state
        t0 = time.perf_counter()
        if status is HalStatus.TIMEOUT:
            self.read_timeouts += 1
            return
        if status is not HalStatus.OK:
            self._enter_fault(arm.last_error or f"{arm.name}: {status.name}")
            return
        self.t = st.t
        kin = c.kin  # 2. kinematics
        kin.update(st.q)
        c.body.update(kin)  # capsules now: the self-filter and the controller share them
        perception = c.perception  # 3. skin -> obstacle points
        if perception is not None:
            perception.update(st.t, kin)
        self._take_commands()  # 4. goals and stops
        self._control(st)  # 5-7. task twist, command, jerk limits
        self.monitor.observe(c.limiter.velocity)
        if arm.write(c.limiter.velocity) is not HalStatus.OK:  # 8. command
            self._enter_fault(arm.last_error or f"{arm.name}: write failed")
            return
        self.stats.record(time.perf_counter() - t0, late)
        arm.advance()  # the world moves one period (simulation only; hal.sim.skin_arm)
        if c.recorder is not None:
            c.recorder.record_joints(st.t, st.q, st.dq)
        self.cycles += 1
        if self.cycles % self._state_every == 0:  # 9. telemetry, decimated
            self._offer_state()
            self._offer_points()

    # -- the steps ---------------------------------------------------------------------------
    def _take_commands(self) -> None:
        """Step 4: goals and stops queued by the API's threads, oldest first."""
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
        """Steps 5-7: a protective stop, the task twist, the controller, the jerk limits."""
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
        """``reached`` once within tolerance and settled; back to ``moving`` when pushed off."""
        tracker = self.c.tracker
        settled = max_abs(st.dq) < self.cfg.controller.goal.settle_speed
        if tracker.within_tolerance() and settled:
            self._mode = Mode.REACHED
        elif self._mode == Mode.REACHED and tracker.position_error > 2 * tracker.cfg.tolerance:
            self._mode = Mode.MOVING

    def _offer_state(self) -> None:
        """Step 9: hand the state sample to the API server (it publishes from its thread)."""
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


@kernel
def max_abs(x: FloatArray) -> float:
    """``max(|x|)`` of a non-empty vector (NaN if it holds one), as ``np.max(np.abs(x))``."""
    peak = abs(x[0])
    for i in range(1, x.shape[0]):
        a = abs(x[i])
        if a > peak or a != a:
            peak = a
    return float(peak)
