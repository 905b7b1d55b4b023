"""Telemetry cost: what offer_state costs the loop thread, and what the telemetry thread spends.

Three measurements:

1. ``offer_state`` alone: a tight loop on an interface whose telemetry thread is not running,
   i.e. the call's own cost (snapshot + reference store), with tuples and with numpy arrays;
   then the same paced at ``--rate`` (a call after a sleep finds cold caches: that is the
   baseline for 2).
2. In situ: a real ZenohInterface (peer on a free loopback port, scouting off, stub port) with
   a subscriber in a separate process counting arrivals. A caller thread offers states at
   ``--rate`` Hz (hybrid sleep/spin timer like the loop's) for ``--seconds`` per argument kind,
   with Python's switch interval set as the daemon sets it (``--switch-interval``). The call
   cost here includes GIL hand-overs to the telemetry thread. Also printed: the telemetry
   thread's serialise + put time per state (the interface's own timing), offer_points cost,
   and offered / published / dropped / received counts.
3. ``state_payload`` (the JSON serialisation) alone.
4. For comparison, the design not taken: ``Event.set()`` waking a waiting thread, paced like 2
   (what offer_state would cost if it woke the telemetry thread instead of it polling).

Run: ``PYTHONPATH=. python benchmarks/telemetry.py [--rate 100] [--seconds 5]`` (``--rate`` is
the state rate, i.e. how often the loop calls offer_state; 1000 is the worst case).
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np

from skind.api.goals import Goal
from skind.api.payloads import state_payload
from skind.api.server import ZenohInterface
from skind.config import IkConfig, RealtimeConfig, Workspace, ZenohConfig

Q = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
ZERO7 = (0.0,) * 7
EE = (0.307, 0.0, 0.59)
EE_Q = (1.0, 0.0, 0.0, 0.0)


class StubPort:
    mode = "moving"

    def submit_goal(self, goal: Goal) -> None:
        pass

    def submit_stop(self) -> None:
        pass

    def recover(self) -> str:
        return "idle"

    def diagnostics(self) -> dict[str, Any]:
        return {"loop": {"overruns": 0}}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def stats(samples: list[int], scale: float, fmt: str) -> str:
    a = np.asarray(samples, dtype=np.float64) / scale
    p50, p99 = np.percentile(a, [50, 99])
    return f"p50 {p50:{fmt}}  p99 {p99:{fmt}}  max {a.max():{fmt}}  (n={a.size})"


def paced_calls(rate: float, seconds: float, call: Any) -> list[int]:
    """Call ``call(i)`` at ``rate`` Hz for ``seconds``; return each call's duration (ns)."""
    period = 1.0 / rate
    n = int(seconds * rate)
    out = [0] * n
    next_t = time.perf_counter()
    for i in range(n):
        next_t += period
        t0 = time.perf_counter_ns()
        call(i)
        out[i] = time.perf_counter_ns() - t0
        remaining = next_t - time.perf_counter()
        if remaining > 0.0005:
            time.sleep(remaining - 0.0003)
        while time.perf_counter() < next_t:
            pass
    return out


def subscriber(endpoint: str) -> int:
    """Child process: count state samples with seq >= 0 until stdin closes; print the count."""
    from skind.api.client import open_client_session

    count = 0
    lock = threading.Lock()

    def on_state(sample: Any) -> None:
        nonlocal count
        if json.loads(sample.payload.to_bytes())["seq"] >= 0:
            with lock:
                count += 1

    with open_client_session(endpoint) as session:
        sub = session.declare_subscriber("skind/panda/state", on_state)
        print("ready", flush=True)
        sys.stdin.read()
        sub.undeclare()
    print(count, flush=True)
    return 0


def offer_tuples(iface: ZenohInterface, i: int) -> None:
    iface.offer_state(i * 1e-3, i, "moving", Q, ZERO7, EE, EE_Q, "g", 0.12, 0, None)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--rate",
        type=float,
        default=ZenohConfig().state_rate_hz,
        help="offer_state rate = state_rate_hz (Hz, default the configured default)",
    )
    parser.add_argument("--seconds", type=float, default=5.0, help="duration per kind (s)")
    parser.add_argument("--points", type=int, default=200, help="points per offer_points")
    parser.add_argument(
        "--switch-interval",
        type=float,
        default=RealtimeConfig().switch_interval,
        help="sys.setswitchinterval during the in-situ run (default: the daemon's)",
    )
    parser.add_argument("--subscriber", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.subscriber:
        return subscriber(args.subscriber)

    q_np, dq_np = np.array(Q), np.zeros(7)
    ee_np, eeq_np = np.array(EE), np.array(EE_Q)

    def offer_arrays(iface: ZenohInterface, i: int) -> None:
        iface.offer_state(i * 1e-3, i, "moving", q_np, dq_np, ee_np, eeq_np, "g", 0.12, 0, None)

    # 1. the call alone (no telemetry thread running)
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = ZenohConfig(listen=(ep,), state_rate_hz=min(args.rate, 1000.0))
    idle = ZenohInterface(cfg, "panda", StubPort(), Workspace(), IkConfig())
    alone: dict[str, list[int]] = {}
    for name, fn in (("tuples", offer_tuples), ("numpy arrays", offer_arrays)):
        ts = [0] * 20000
        for i in range(len(ts)):
            t0 = time.perf_counter_ns()
            fn(idle, i)
            ts[i] = time.perf_counter_ns() - t0
        alone[name] = ts
    alone["tuples, paced"] = paced_calls(args.rate, args.seconds, lambda i: offer_tuples(idle, i))

    # 2. in situ
    child = subprocess.Popen(
        [sys.executable, __file__, "--subscriber", ep],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    iface = ZenohInterface(cfg, "panda", StubPort(), Workspace(), IkConfig())
    old_interval = sys.getswitchinterval()
    try:
        iface.open()
        assert child.stdout is not None and child.stdin is not None
        child.stdout.readline()  # "ready": the child's subscriber is declared
        for i in range(100):  # 1 s of warm-up states (seq < 0) while the route settles
            offer_tuples(iface, -1 - i)
            time.sleep(0.01)
        sys.setswitchinterval(args.switch_interval)
        pub0, drop0 = iface.published_states, iface.dropped_states
        in_situ = {
            "tuples": paced_calls(args.rate, args.seconds, lambda i: offer_tuples(iface, i)),
            "numpy arrays": paced_calls(
                args.rate, args.seconds, lambda i: offer_arrays(iface, i + 10**6)
            ),
        }
        publish = iface.state_publish_times_ns()
        pts = np.random.default_rng(0).uniform(-1, 1, (args.points, 3))
        ids = np.arange(args.points)
        t_points = paced_calls(100.0, 1.0, lambda i: iface.offer_points(i * 0.01, pts, ids))
        sys.setswitchinterval(old_interval)
        time.sleep(0.3)  # let the last samples arrive before counting
        counts = {
            "offered": sum(len(v) for v in in_situ.values()),
            "published": iface.published_states - pub0,
            "dropped": iface.dropped_states - drop0,
        }
        out, _ = child.communicate("", timeout=10)
        counts["received"] = int(out.split()[-1])
    finally:
        sys.setswitchinterval(old_interval)
        iface.close()
        if child.poll() is None:
            child.kill()

    # 3. serialisation alone
    snap = (1.0, 1, "moving", q_np, dq_np, ee_np, eeq_np, "g", 0.12, 0, None)
    ser = [0] * 5000
    for i in range(len(ser)):
        t0 = time.perf_counter_ns()
        state_payload(snap)
        ser[i] = time.perf_counter_ns() - t0

    # 4. the wake-up the design avoids
    event = threading.Event()
    done = False

    def waiter() -> None:
        while not done:
            event.wait(1.0)
            event.clear()

    thread = threading.Thread(target=waiter)
    thread.start()
    sys.setswitchinterval(args.switch_interval)
    event_set = paced_calls(args.rate, args.seconds, lambda _i: event.set())
    sys.setswitchinterval(old_interval)
    done = True
    event.set()
    thread.join()

    print("telemetry benchmark")
    print("  1. offer_state alone (no telemetry thread), ns")
    for name, ts in alone.items():
        print(f"     {name:<14} {stats(ts, 1.0, '7.0f')}")
    print(
        f"  2. in situ: {args.rate:g} Hz for {args.seconds:g} s per kind, switch interval "
        f"{args.switch_interval:g} s, subscriber in another process"
    )
    for name, ts in in_situ.items():
        print(f"     offer_state {name:<14} ns  {stats(ts, 1.0, '7.0f')}")
    print(f"     offer_points ({args.points} pts)   ns  {stats(t_points, 1.0, '7.0f')}")
    print(f"     serialise+put per state  us  {stats(publish, 1e3, '7.1f')}  (last window)")
    print("     counts " + json.dumps(counts))
    print(f"  3. state_payload alone, us   {stats(ser, 1e3, '7.1f')}")
    print(f"  4. Event.set to a waiting thread, ns  {stats(event_set, 1.0, '7.0f')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
