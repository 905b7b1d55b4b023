"""Loop benchmark: full-cycle compute time in lockstep, and overruns at 1 kHz in real time.

    python benchmarks/loop.py [--cycles N] [--realtime-seconds S] [--controller qp|flacco|none]

Lockstep: the daemon's own cycle on the embedded default (sim, emulated skin, controller,
ruckig), zenoh off, as fast as possible; a goal is sent every 1.5 s of simulated time so the arm
keeps moving. Compute time is read -> write (the simulator's physics step and the skin emulator
run after it and are reported separately). Realtime: the same daemon paced by the hybrid timer
at 1 kHz with telemetry on, for S seconds of wall time.
"""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np

from skind.api.goals import Goal
from skind.config import SkindConfig, load_config
from skind.runtime.daemon import Daemon
from skind.runtime.rt import apply_realtime

GOALS = ((0.45, 0.25, 0.40), (0.40, -0.25, 0.30), (0.55, 0.0, 0.55), (0.30, 0.0, 0.49))


def _cfg(pacing: str, controller: str, port: int | None = None) -> SkindConfig:
    data = load_config().model_dump()
    data["hal"]["pybullet"]["pacing"] = pacing
    data["controller"]["kind"] = controller
    if port is not None:
        data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{port}"]
    return SkindConfig.model_validate(data)


def _goal(i: int, d: Daemon) -> None:
    g = GOALS[i % len(GOALS)]
    try:
        d.submit_goal(Goal(id=f"b{i}", position=g, orientation=None, max_speed=0.25))
    except Exception as exc:
        print(f"  goal {i} refused: {exc}")


def lockstep(cycles: int, controller: str) -> dict[str, float]:
    d = Daemon(_cfg("lockstep", controller), zenoh=False)
    try:
        d.start()
        apply_realtime(d.cfg.loop.rt)
        for _ in range(100):  # warm-up: every sensor reports once
            d.cycle()
        t0 = time.perf_counter()
        for k in range(cycles):
            if k % 1500 == 0:
                _goal(k // 1500, d)
            d.cycle()
        wall = time.perf_counter() - t0
        comp, _, _ = d.stats.window(d.stats.count - cycles)
        p50, p99 = np.percentile(comp, [50, 99]).tolist()
        mx = float(comp.max())
        return {
            "p50_us": p50 * 1e6,
            "p99_us": p99 * 1e6,
            "max_us": mx * 1e6,
            "wall_per_cycle_us": wall / cycles * 1e6,
            "speed_x": cycles * d.period / wall,
            "fallbacks": d.controller_fallbacks,
        }
    finally:
        d.close()


def realtime(seconds: float, controller: str) -> dict[str, float]:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    d = Daemon(_cfg("realtime", controller, port), zenoh=True)
    try:
        d.start()
        apply_realtime(d.cfg.loop.rt)
        stop = threading.Event()

        def goals() -> None:
            i = 0
            while not stop.wait(1.5):
                _goal(i, d)
                i += 1

        th = threading.Thread(target=goals, daemon=True)
        th.start()
        n0 = d.stats.count
        d.run(duration=seconds)
        stop.set()
        comp, late, _ = d.stats.window(n0)
        n = len(comp)
        return {
            "cycles": n,
            "overruns": d.stats.overruns,
            "overrun_fraction": d.stats.overruns / max(n, 1),
            "compute_p50_us": float(np.percentile(comp, 50) * 1e6),
            "compute_p99_us": float(np.percentile(comp, 99) * 1e6),
            "late_p50_us": float(np.percentile(late, 50) * 1e6),
            "late_p99_us": float(np.percentile(late, 99) * 1e6),
            "skipped_periods": 0,
        }
    finally:
        d.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cycles", type=int, default=20000)
    ap.add_argument("--realtime-seconds", type=float, default=10.0)
    ap.add_argument("--controller", default="qp")
    args = ap.parse_args()
    print(f"lockstep, controller {args.controller}, {args.cycles} cycles:")
    r = lockstep(args.cycles, args.controller)
    print(
        f"  compute p50 {r['p50_us']:.1f} us  p99 {r['p99_us']:.1f} us  max {r['max_us']:.0f} us"
        f"  | wall per cycle {r['wall_per_cycle_us']:.1f} us ({r['speed_x']:.1f}x real time)"
        f"  fallbacks {r['fallbacks']}"
    )
    print(f"realtime 1 kHz, controller {args.controller}, {args.realtime_seconds} s, zenoh on:")
    r2 = realtime(args.realtime_seconds, args.controller)
    print(
        f"  cycles {r2['cycles']}  overruns {r2['overruns']} "
        f"({100 * r2['overrun_fraction']:.2f} % of periods)  compute p50 "
        f"{r2['compute_p50_us']:.1f} us p99 {r2['compute_p99_us']:.1f} us  wake lateness p50 "
        f"{r2['late_p50_us']:.1f} us p99 {r2['late_p99_us']:.1f} us"
    )


if __name__ == "__main__":
    main()
