"""Loop timing of the ``franka`` backend: the external loop paced by the robot's packets.

Runs read → ruckig (velocity interface, tracking a smooth sinusoidal target velocity) → write
for ``--duration`` seconds through :class:`hal.backends.franka.FrankaArm`, against a franky-sim
it starts on loopback (or an existing server/robot with ``--ip``), and prints:

* loop period (host time between successive ``read`` returns) p50/p99/max,
* compute time per cycle (``read`` return to ``write`` return) p50/p99,
* packets the loop missed (robot clock gaps between reads) and ``loop_success_rate``,
* the robot's own ``control_command_success_rate`` (franky-sim always reports 1.0).

``--gil`` repeats the run with a busy pure-Python thread, first with the default switch
interval (5 ms) and then with ``sys.setswitchinterval(1e-4)``.

Usage::

    PYTHONPATH=. python benchmarks/franka_loop.py --duration 30 --gil
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import ruckig

# the repository's root, for tests.franka_sim (the benchmark runs as a script from any folder)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hal.backends.franka import FrankaArm
from hal.interface import HalStatus, JointState
from tests.franka_sim import (
    FR3_DQ_MAX,
    FR3_Q_START,
    fr3_spec,
    franky_sim_server,
)

DT = 0.001
#: target velocity amplitude (rad/s) per joint and frequency (Hz) of the sinusoid.
AMPLITUDE = (0.25, 0.15, 0.25, 0.2, 0.3, 0.3, 0.4)
FREQUENCY = 0.2


class Busy:
    """A pure-Python thread that always wants the GIL."""

    def __init__(self) -> None:
        self.stop = False
        self.count = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.stop:
            self.count += sum(range(50)) > 0

    def __enter__(self) -> Busy:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop = True
        self.thread.join()


def run(arm: FrankaArm, duration: float) -> dict[str, Any]:
    """One timed run: activate, track the sinusoid, brake to rest, deactivate."""
    otg = ruckig.Ruckig(7, DT)
    inp = ruckig.InputParameter(7)
    out = ruckig.OutputParameter(7)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.synchronization = ruckig.Synchronization.No
    inp.current_position = list(FR3_Q_START)
    inp.current_velocity = [0.0] * 7
    inp.current_acceleration = [0.0] * 7
    inp.target_acceleration = [0.0] * 7
    inp.max_velocity = [0.5 * v for v in FR3_DQ_MAX]
    inp.max_acceleration = [5.0] * 7
    inp.max_jerk = [2500.0] * 7
    amp = np.asarray(AMPLITUDE)
    st = JointState.zeros(7)
    n_max = int(duration / DT) + 5000
    t_read = np.zeros(n_max)
    t_write = np.zeros(n_max)
    arm.activate()
    d0 = arm.diagnostics()
    n = 0
    t0 = time.perf_counter()
    stopping = False
    bad: HalStatus | None = None
    while n < n_max:
        s = arm.read(st)
        t_read[n] = time.perf_counter()
        if s is not HalStatus.OK:
            bad = s
            break
        elapsed = t_read[n] - t0
        if elapsed >= duration and not stopping:
            stopping = True
            inp.target_velocity = [0.0] * 7
        if not stopping:
            inp.target_velocity = (amp * math.sin(2.0 * math.pi * FREQUENCY * elapsed)).tolist()
        result = otg.update(inp, out)
        out.pass_to_input(inp)
        s = arm.write(np.asarray(out.new_velocity))
        t_write[n] = time.perf_counter()
        n += 1
        if s is not HalStatus.OK:
            bad = s
            break
        if stopping and result == ruckig.Result.Finished:
            break
    arm.deactivate()
    d1 = arm.diagnostics()
    period = np.diff(t_read[:n]) * 1e3
    compute = (t_write[:n] - t_read[:n]) * 1e6
    missed = int(d1["missed_packets"] or 0) - int(d0["missed_packets"] or 0)
    return {
        "cycles": n,
        "status": "ok" if bad is None else f"{bad.name}: {arm.last_error}",
        "period_ms_p50": float(np.percentile(period, 50)),
        "period_ms_p99": float(np.percentile(period, 99)),
        "period_ms_max": float(period.max()),
        "periods_over_2ms": int(np.sum(period > 2.0)),
        "compute_us_p50": float(np.percentile(compute, 50)),
        "compute_us_p99": float(np.percentile(compute, 99)),
        "missed_packets": missed,
        "loop_success_rate": d1["loop_success_rate"],
        "control_command_success_rate": d1["control_command_success_rate"],
    }


def scenarios(arm: FrankaArm, duration: float, gil: bool) -> list[tuple[str, dict[str, Any]]]:
    results = [("default", run(arm, duration))]
    if gil:
        default_interval = sys.getswitchinterval()
        with Busy() as busy:
            r = run(arm, duration)
            r["busy_iterations"] = busy.count
        results.append((f"busy thread, switchinterval {default_interval:g} s", r))
        sys.setswitchinterval(1e-4)
        try:
            with Busy() as busy:
                r = run(arm, duration)
                r["busy_iterations"] = busy.count
            results.append(("busy thread, switchinterval 0.0001 s", r))
        finally:
            sys.setswitchinterval(default_interval)
    return results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ip", help="connect to this robot/server instead of starting franky-sim")
    ap.add_argument("--realtime", default="ignore", choices=["ignore", "enforce"])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds per run")
    ap.add_argument("--gil", action="store_true", help="also run with a busy Python thread")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args()

    def go(ip: str) -> list[tuple[str, dict[str, Any]]]:
        arm = FrankaArm(fr3_spec(DT), ip=ip, realtime=args.realtime)
        arm.configure()
        try:
            return scenarios(arm, args.duration, args.gil)
        finally:
            arm.shutdown()

    if args.ip:
        results = go(args.ip)
    else:
        with franky_sim_server() as sim:
            results = go(sim.ip)
    if args.json:
        print(json.dumps(dict(results), indent=2))
        return
    for name, r in results:
        print(f"== {name}: {r['cycles']} cycles, {r['status']}")
        print(
            f"   period ms p50 {r['period_ms_p50']:.3f}  p99 {r['period_ms_p99']:.3f}  "
            f"max {r['period_ms_max']:.3f}  (>2 ms: {r['periods_over_2ms']})"
        )
        print(f"   compute us p50 {r['compute_us_p50']:.1f}  p99 {r['compute_us_p99']:.1f}")
        print(
            f"   missed packets {r['missed_packets']}  loop_success_rate "
            f"{r['loop_success_rate']:.4f}  control_command_success_rate "
            f"{r['control_command_success_rate']:.3f}"
        )
        if "busy_iterations" in r:
            print(f"   busy thread iterations {r['busy_iterations']}")


if __name__ == "__main__":
    main()
