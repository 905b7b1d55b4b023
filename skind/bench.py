"""``skind bench``: run scenarios in lockstep simulation and measure what really happened.

Each scenario runs the daemon's own cycle (emulated skin -> CAN frames -> driver ->
localization -> controller -> ruckig -> simulated arm) as fast as the machine allows, in
simulated time at the loop rate. Outcomes come from the simulator's geometry (closest points
between the robot's collision shapes and the obstacles), never from what the controller believed.

Timeline: the skin powers up and the arm holds ``q0`` for a short warm-up with the obstacles at
their ``t = 0`` positions (so every sensor has reported once); scenario time 0 is the moment the
goal is sent.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from skind.config import SkindConfig
from skind.daemon import Daemon
from skind.goals import Goal
from skind.scenario import Scenario

#: hold time (s) within tolerance that counts as reached (spec: at least 0.5 s)
HOLD_S = 0.5
#: simulated warm-up (s) before the goal is sent: every sensor reports at least once
WARMUP_S = 0.1
#: clearances are measured up to this distance (m); farther is reported as this value
CLEARANCE_CAP = 1.0


@dataclass
class BenchResult:
    """One scenario's outcome: exactly the fields of the spec's JSON objects."""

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
    world = daemon.arm.world  # type: ignore[attr-defined]
    bodies = []
    for ob in sc.obstacle:
        p0 = ob.position_at(0.0)
        if ob.shape == "sphere":
            assert ob.radius is not None
            bodies.append(world.add_sphere(ob.radius, p0))
        else:
            assert ob.half_extents is not None
            bodies.append(world.add_box(ob.half_extents, p0))
    period = cfg.loop.period
    emulator = daemon.c.emulator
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
    clearance = np.zeros(n)
    err = np.zeros(n)
    compute = np.zeros(n)
    goal_p = np.array(sc.goal.position)
    stats = daemon.stats
    misses = 0
    for k in range(n):
        t = k * period
        for ob, body in zip(sc.obstacle, bodies, strict=True):
            if ob.moves:
                world.move_obstacle(body, ob.position_at(t))
        before = stats.count
        daemon.cycle()
        if stats.count > before:
            c = stats.compute[before & (stats.capacity - 1)]
            compute[k] = c
            if c > period:
                misses += 1
        ts[k] = daemon.t - t0
        clearance[k] = world.min_clearance(CLEARANCE_CAP) if bodies else math.inf
        p, _ = daemon.c.kin.tool_pose()
        err[k] = float(np.linalg.norm(p - goal_p))
    within = err <= sc.goal.tolerance
    hold = round(HOLD_S / period)
    reached, t_goal = _first_hold(within, hold, ts)
    comp = compute[compute > 0]
    p50, p99 = (np.percentile(comp, [50, 99]) * 1e6) if len(comp) else (0.0, 0.0)
    min_clear = float(np.min(clearance)) if bodies else CLEARANCE_CAP
    result = BenchResult(
        name=sc.name,
        controller=controller,
        reached=reached,
        time_to_goal=t_goal,
        final_error=float(err[-1]),
        min_clearance=min_clear,
        collisions=int(np.sum(clearance <= 0.0)) if bodies else 0,
        # what was commanded, from the daemon's own monitor (the warm-up holds at rest)
        max_velocity_ratio=daemon.monitor.max_velocity_ratio,
        max_acceleration_ratio=daemon.monitor.max_acceleration_ratio,
        max_jerk_ratio=daemon.monitor.max_jerk_ratio,
        deadline_misses=misses,
        cycle_us_p50=float(p50),
        cycle_us_p99=float(p99),
    )
    if plot_dir is not None:
        _plot(
            plot_dir / f"{sc.name}-{controller}.png",
            sc,
            controller,
            ts,
            clearance,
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
    if np.isfinite(clearance).any():
        ax1.plot(ts, clearance * 100, color="tab:red")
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
        f"misses={r.deadline_misses} speed={sim_s / max(wall_s, 1e-9):.1f}x"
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
        json_out.write_text(json.dumps([asdict(r) for r in results], indent=2))
    return results
