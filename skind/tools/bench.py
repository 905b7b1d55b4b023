"""``skind bench``: run scenarios in lockstep simulation and measure what really happened.

Each scenario runs the daemon's own cycle (emulated skin -> CAN frames -> driver ->
localization -> controller -> ruckig -> simulated arm) as fast as the machine allows, in
simulated time at the loop rate. Outcomes come from the simulator's geometry (closest points
between the robot's collision shapes and the obstacles), never from what the controller believed.

Timeline: the skin powers up and the arm holds ``q0`` for a short warm-up with the obstacles at
their ``t = 0`` positions (so every sensor has reported once); scenario time 0 is the moment the
goal is sent.

The ground truth (closest points, tens of µs per query) is not queried every cycle when it
provably cannot matter: see :class:`ClearanceMonitor` for the schedule and its guarantee.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from skind.api.goals import Goal
from skind.config import SkindConfig
from skind.errors import SkindError
from skind.runtime.daemon import Daemon
from skind.runtime.simulation import skin_emulator
from skind.tools.scenario import Scenario

#: hold time (s) within tolerance that counts as reached (spec: at least 0.5 s)
HOLD_S = 0.5
#: simulated warm-up (s) before the goal is sent: every sensor reports at least once
WARMUP_S = 0.1
#: clearances are measured up to this distance (m); farther is reported as this value
CLEARANCE_CAP = 1.0
#: below this clearance (m) the ground truth matches a query every cycle: see
#: :class:`ClearanceMonitor`
EXACT_BELOW = 0.20
#: tolerance (m) of that match, and the clearance a skipped cycle has at least
CLEARANCE_TOL = 1e-4


class ClearanceMonitor:
    """The ground-truth clearance, queried only in the cycles where it could matter.

    After a query at cycle ``e`` gave ``c_e`` (``CLEARANCE_CAP`` meaning "at least that"), the
    clearance of a later cycle ``k`` is at least ``lb = c_e - D_arm - D_obs``:

    * ``D_arm = sum_j r_j |q_j(k) - q_j(e)|`` bounds how far any point of the robot's collision
      geometry moved (:meth:`hal.sim.world.SimWorld.motion_bound`: ``r_j`` bounds, in every
      configuration, the distance from joint ``j``'s axis of the points it moves; integrate
      along the straight joint-space segment), from the simulator's joint positions read each
      cycle (every movable joint, the fingers included);
    * ``D_obs = max_o |p_o(k) - p_o(e)|`` bounds how far any obstacle moved (they translate);
    * the distance between two rigid sets changes by at most the sum of their displacements.

    Cycle ``k`` is skipped only when ``lb > max(min(EXACT_BELOW, m) - tol, tol)``, ``m`` being
    the smallest clearance queried so far and ``tol = CLEARANCE_TOL`` (0.1 mm, which lets a
    resting arm's numerical jitter skip). A skipped cycle's clearance is thus above ``tol`` and
    above ``min(EXACT_BELOW, m) - tol``, which guarantees, compared with a query every cycle:

    * ``collisions`` (cycles with clearance <= 0) is the same: no such cycle is skipped;
    * ``min_clearance`` is the same to within ``tol`` when below ``EXACT_BELOW`` (were the
      cycle of the true minimum skipped, it would lie above the running ``m`` less ``tol``);
      otherwise both are above ``EXACT_BELOW - tol`` and the reported one, the smallest
      queried value, bounds the true one from above.

    The plot shows the queried cycles only (:attr:`queried`).

    Args:
        world: the simulation (``hal.sim.world.SimWorld``) whose obstacles are measured.
        n: cycles that will be sampled (sizes the record).
        moving: indices of the world's obstacles that move (the others are not compared).
        every_cycle: query every cycle (the reference the schedule is tested against).
    """

    def __init__(
        self, world: Any, n: int, moving: list[int] | None = None, every_cycle: bool = False
    ) -> None:
        self.world = world
        self.every_cycle = every_cycle
        ids, r = world.motion_bound()
        self._ids: list[int] = list(ids)
        self._r: list[float] = [float(x) for x in r]
        obstacles = list(world.obstacles)
        self._moving = [obstacles[i] for i in (range(len(obstacles)) if moving is None else moving)]
        self._q: list[float] = []
        self._p: list[np.ndarray] = []
        self._c = 0.0
        #: smallest clearance queried so far (m; +inf before the first query)
        self.best = math.inf
        #: per sampled cycle, the clearance (m) where it was queried, else NaN
        self.clearance = np.full(n, np.nan)
        #: per sampled cycle, the lower bound (m) that let it be skipped, else NaN
        self.bound = np.full(n, np.nan)
        #: per sampled cycle, True where the ground truth was queried
        self.queried = np.zeros(n, dtype=bool)
        self.collisions = 0

    def sample(self, k: int) -> None:
        """Cycle ``k``: query the clearance unless the bound proves it cannot matter."""
        w = self.world
        q = w.joint_positions(self._ids)
        if self._q and not self.every_cycle:
            lb = self._c - _robot_motion(self._r, q, self._q)
            moved = 0.0
            for ob, p in zip(self._moving, self._p, strict=True):
                d = ob.position - p
                moved = max(moved, math.sqrt(float(d @ d)))
            lb -= moved
            if lb > max(min(EXACT_BELOW, self.best) - CLEARANCE_TOL, CLEARANCE_TOL):
                self.bound[k] = lb
                return
        c = float(w.min_clearance(CLEARANCE_CAP))
        self._c = c
        self._q = q
        self._p = [ob.position.copy() for ob in self._moving]
        self.best = min(self.best, c)
        self.clearance[k] = c
        self.queried[k] = True
        if c <= 0.0:
            self.collisions += 1


def _robot_motion(r: list[float], q: list[float], q_prev: list[float]) -> float:
    """Bound (m) on how far any point of the robot moved from ``q_prev`` to ``q``."""
    return sum(rj * abs(a - b) for rj, a, b in zip(r, q, q_prev, strict=True))


class FloorMonitor:
    """Ground truth of the robot's contacts with the floor (not a scenario obstacle).

    Queried like :class:`ClearanceMonitor` but against a static plane: cycle ``k`` is skipped
    when ``c(e) - sum_j r_j |q_j(k) - q_j(e)| > CLEARANCE_TOL`` for the last queried cycle ``e``,
    so no cycle with contact is ever skipped.

    Attributes:
        contacts: sampled cycles with floor clearance <= 0.
        best: smallest floor clearance queried (m; ``CLEARANCE_CAP`` if never closer).
        queries: cycles in which it was queried.
    """

    def __init__(self, world: Any) -> None:
        self.world = world
        ids, r = world.motion_bound()
        self._ids: list[int] = list(ids)
        self._r: list[float] = [float(x) for x in r]
        self._q: list[float] = []
        self._c = 0.0
        self.contacts = 0
        self.best = CLEARANCE_CAP
        #: cycles in which the clearance was queried
        self.queries = 0

    def sample(self) -> None:
        """One cycle: query the floor clearance unless the bound proves it stayed clear."""
        w = self.world
        q = w.joint_positions(self._ids)
        if self._q and self._c - _robot_motion(self._r, q, self._q) > CLEARANCE_TOL:
            return
        c = float(w.floor_clearance(CLEARANCE_CAP))
        self.queries += 1
        self._c, self._q = c, q
        self.best = min(self.best, c)
        if c <= 0.0:
            self.contacts += 1


#: BenchResult fields that are not in the spec's JSON objects (progress line only)
EXTRA_FIELDS = ("floor_contacts",)


@dataclass
class BenchResult:
    """One scenario's outcome: the fields of the spec's JSON objects, then :data:`EXTRA_FIELDS`.

    ``floor_contacts`` (cycles in which the robot touched the floor, which is not a scenario
    obstacle) is printed on the progress line, not written to the JSON.
    """

    name: str
    controller: str
    reached: bool
    time_to_goal: float | None
    final_error: float
    min_clearance: float
    collisions: int
    max_velocity_ratio: float
    max_acceleration_ratio: float
    max_jerk_ratio: float
    deadline_misses: int
    cycle_us_p50: float
    cycle_us_p99: float
    floor_contacts: int = 0

    def spec_fields(self) -> dict[str, Any]:
        """The spec's JSON object of this result."""
        d = asdict(self)
        for k in EXTRA_FIELDS:
            d.pop(k)
        return d


def scenario_config(base: SkindConfig, controller: str) -> SkindConfig:
    """The base configuration in lockstep with the chosen controller."""
    data = base.model_dump()
    data["hal"]["backend"] = "pybullet"
    data["hal"]["pybullet"]["pacing"] = "lockstep"
    data["hal"]["pybullet"]["gui"] = False
    data["controller"]["kind"] = controller
    return SkindConfig.model_validate(data)


def run_scenario(
    sc: Scenario,
    base: SkindConfig,
    controller: str,
    plot_dir: Path | None = None,
) -> BenchResult:
    """Run one scenario and measure it; writes a PNG of clearance and EE error if asked."""
    cfg = scenario_config(base, controller)
    data = cfg.model_dump()
    data["robot"]["q_home"] = sc.q0
    if "skin" in data:
        data["skin"]["seed"] = sc.seed
    cfg = SkindConfig.model_validate(data)
    daemon = Daemon(cfg, zenoh=False)
    try:
        return _run(daemon, sc, cfg, controller, plot_dir)
    finally:
        daemon.close()


def _run(
    daemon: Daemon, sc: Scenario, cfg: SkindConfig, controller: str, plot_dir: Path | None
) -> BenchResult:
    daemon.start()
    world = daemon.arm.world
    if world is None:
        raise SkindError(f"bench: backend {daemon.arm.name!r} has no simulated world")
    bodies = []
    for ob in sc.obstacle:
        p0 = ob.position_at(0.0)
        if ob.shape == "sphere":
            assert ob.radius is not None
            bodies.append(world.add_sphere(ob.radius, list(p0)))
        else:
            assert ob.half_extents is not None
            bodies.append(world.add_box(ob.half_extents, list(p0)))
    period = cfg.loop.period
    emulator = skin_emulator(daemon.arm)
    if emulator is not None and hasattr(emulator, "power_on"):
        emulator.power_on(world.t)
    for _ in range(round(WARMUP_S / period)):
        daemon.cycle()
    t0 = daemon.t
    goal = Goal(
        id=f"bench-{sc.name}",
        position=sc.goal.position,
        orientation=sc.goal.orientation,
        max_speed=cfg.controller.ik.default_speed,
    )
    try:
        daemon.submit_goal(goal)
    except Exception:  # refused (e.g. protective stop): the run measures what happens anyway
        pass
    n = round(sc.duration / period)
    ts = np.zeros(n)
    moving = [i for i, ob in enumerate(sc.obstacle) if ob.moves]
    truth = ClearanceMonitor(world, n, moving) if bodies else None
    floor = FloorMonitor(world) if world.floor_body is not None else None
    compute = np.zeros(n)
    tool = np.zeros((n, 3))
    stats = daemon.stats
    misses = 0
    # the moving obstacles' centres at every cycle, computed once
    paths = [
        (bodies[i], np.array([sc.obstacle[i].position_at(k * period) for k in range(n)]))
        for i in moving
    ]
    for k in range(n):
        for body, path in paths:
            world.move_obstacle(body, path[k])
        before = stats.count
        daemon.cycle()
        if stats.count > before:
            c = stats.compute[before & (stats.capacity - 1)]
            compute[k] = c
            if c > period:
                misses += 1
        ts[k] = daemon.t - t0
        if truth is not None:
            truth.sample(k)
        if floor is not None:
            floor.sample()
        tool[k] = daemon.c.kin.tool_pose()[0]
    err = np.linalg.norm(tool - np.array(sc.goal.position), axis=1)
    within = err <= sc.goal.tolerance
    hold = round(HOLD_S / period)
    reached, t_goal = _first_hold(within, hold, ts)
    comp = compute[compute > 0]
    p50, p99 = (np.percentile(comp, [50, 99]) * 1e6) if len(comp) else (0.0, 0.0)
    min_clear = truth.best if truth is not None else CLEARANCE_CAP
    result = BenchResult(
        name=sc.name,
        controller=controller,
        reached=reached,
        time_to_goal=t_goal,
        final_error=float(err[-1]),
        min_clearance=min_clear,
        collisions=truth.collisions if truth is not None else 0,
        # what was commanded, from the daemon's own monitor (the warm-up holds at rest)
        max_velocity_ratio=daemon.monitor.max_velocity_ratio,
        max_acceleration_ratio=daemon.monitor.max_acceleration_ratio,
        max_jerk_ratio=daemon.monitor.max_jerk_ratio,
        deadline_misses=misses,
        cycle_us_p50=float(p50),
        cycle_us_p99=float(p99),
        floor_contacts=floor.contacts if floor is not None else 0,
    )
    if plot_dir is not None:
        _plot(
            plot_dir / f"{sc.name}-{controller}.png",
            sc,
            controller,
            ts,
            truth.clearance if truth is not None else np.full(n, np.nan),
            err,
            daemon.mode,
        )
    return result


def _first_hold(within: np.ndarray, hold: int, ts: np.ndarray) -> tuple[bool, float | None]:
    """First index from which ``within`` stays true for ``hold`` samples (or to the end)."""
    run = 0
    for i, w in enumerate(within):
        run = run + 1 if w else 0
        if run >= hold:
            start = i - hold + 1
            return True, float(ts[start])
    return False, None


def _plot(
    path: Path,
    sc: Scenario,
    controller: str,
    ts: np.ndarray,
    clearance: np.ndarray,
    err: np.ndarray,
    final_mode: str,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    queried = np.isfinite(clearance)  # the ground truth's queried cycles only
    if queried.any():
        ax1.plot(ts[queried], clearance[queried] * 100, color="tab:red")
        ax1.axhline(2.0, color="grey", ls="--", lw=0.8, label="2 cm")
        ax1.axhline(0.0, color="black", lw=0.8)
        ax1.legend(loc="upper right")
    ax1.set_ylabel("min clearance (cm)")
    ax1.set_title(f"{sc.name} — controller {controller} (final mode {final_mode})")
    ax2.plot(ts, err * 100, color="tab:blue")
    ax2.axhline(sc.goal.tolerance * 100, color="grey", ls="--", lw=0.8, label="tolerance")
    ax2.set_ylabel("EE error (cm)")
    ax2.set_xlabel("simulated time (s)")
    ax2.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def format_line(r: BenchResult, wall_s: float, sim_s: float) -> str:
    """One progress line per scenario."""
    tg = "-" if r.time_to_goal is None else f"{r.time_to_goal:.2f}s"
    return (
        f"{r.name:<28} {r.controller:<6} reached={'yes' if r.reached else 'no ':<3} "
        f"t_goal={tg:>6} err={r.final_error * 100:5.1f}cm clear={r.min_clearance * 100:6.1f}cm "
        f"coll={r.collisions:<4d} v/a/j={r.max_velocity_ratio:.2f}/"
        f"{r.max_acceleration_ratio:.2f}/{r.max_jerk_ratio:.2f} "
        f"cycle p50/p99={r.cycle_us_p50:.0f}/{r.cycle_us_p99:.0f}us "
        f"misses={r.deadline_misses} floor={r.floor_contacts} "
        f"speed={sim_s / max(wall_s, 1e-9):.1f}x"
    )


def _run_one(args: tuple[Scenario, SkindConfig, str, Path | None]) -> tuple[BenchResult, float]:
    """Worker: run one scenario, return its result and wall time (s)."""
    sc, base, controller, plot_dir = args
    w0 = time.perf_counter()
    r = run_scenario(sc, base, controller, plot_dir)
    return r, time.perf_counter() - w0


def run_bench(
    scenarios: list[tuple[Path, Scenario]],
    base: SkindConfig,
    controller: str,
    json_out: Path | None,
    plot_dir: Path | None,
    jobs: int = 1,
) -> list[BenchResult]:
    """Run every scenario (``jobs`` at a time, one process each), print a line each.

    Results and lines keep the order of ``scenarios``; the JSON list is written if asked. A
    summary line gives the simulated time per wall-clock second over the whole run.
    """
    tasks = [(sc, base, controller, plot_dir) for _, sc in scenarios]
    results: list[BenchResult] = []
    w0 = time.perf_counter()
    sim_total = 0.0
    outcomes: Iterator[tuple[BenchResult, float]]
    if jobs <= 1 or len(tasks) <= 1:
        outcomes = map(_run_one, tasks)
        pool = None
    else:
        import multiprocessing as mp

        pool = mp.get_context("spawn").Pool(min(jobs, len(tasks)))
        outcomes = pool.imap(_run_one, tasks)
    try:
        for (_, sc), (r, wall) in zip(scenarios, outcomes, strict=True):
            sim = sc.duration + WARMUP_S
            sim_total += sim
            print(format_line(r, wall, sim), flush=True)
            results.append(r)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    wall_total = time.perf_counter() - w0
    print(
        f"{len(results)} scenarios, controller {controller}: {sim_total:.1f} s simulated in "
        f"{wall_total:.1f} s wall ({sim_total / max(wall_total, 1e-9):.1f}x real time, "
        f"{jobs} job{'s' if jobs != 1 else ''})",
        flush=True,
    )
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps([r.spec_fields() for r in results], indent=2))
    return results
