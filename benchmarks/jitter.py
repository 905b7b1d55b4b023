"""Machine jitter: how often, and for how long, the OS/hypervisor stalls a busy thread.

    python benchmarks/jitter.py [--seconds S]

Spins on ``time.perf_counter_ns`` for S seconds and counts the gaps between consecutive reads
longer than 20 us, by length. A 1 kHz loop cannot have a p99 below the stalls that hit ~1 % of
its cycles, so this is the floor under every p99 in the other benchmarks.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

EDGES_US = (20, 50, 100, 150, 200, 300, 500, 1000)


def spin(seconds: float) -> np.ndarray:
    """Gaps (us) longer than 20 us between consecutive clock reads over ``seconds``."""
    pc = time.perf_counter_ns
    gaps: list[int] = []
    end = pc() + int(seconds * 1e9)
    last = pc()
    while True:
        now = pc()
        if now - last > 20_000:
            gaps.append(now - last)
        last = now
        if now > end:
            break
    return np.asarray(gaps, dtype=float) / 1e3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    args = ap.parse_args()
    g = spin(args.seconds)
    counts, _ = np.histogram(g, bins=[*EDGES_US, np.inf])
    print(f"busy spin {args.seconds:.0f} s: {len(g) / args.seconds:.0f} stalls > 20 us per second")
    bins = [*EDGES_US, "inf"]
    for lo, hi, n in zip(bins[:-1], bins[1:], counts, strict=True):
        print(f"  {lo:>5}-{hi:<5} us: {n / args.seconds:7.1f} per second")
    print(f"  time lost: {100 * g.sum() / (args.seconds * 1e6):.1f} %")


if __name__ == "__main__":
    main()
