"""Loop pacing and per-cycle timing statistics.

:class:`HybridTimer` sleeps until shortly before each deadline, then spins on the monotonic
clock (sleep alone wakes up late by up to a scheduler tick). :class:`CycleStats` records each
cycle's compute time into a preallocated ring; percentiles are computed off the loop thread.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from hal.types import FloatArray


class HybridTimer:
    """Fixed-rate deadlines on ``time.perf_counter`` (s).

    Args:
        period: loop period (s).
        spin_s: how long before the deadline to stop sleeping and spin (s).
    """

    def __init__(self, period: float, spin_s: float = 0.0003) -> None:
        self.period = period
        self.spin_s = spin_s
        self.deadline = time.perf_counter() + period
        #: periods skipped because a cycle ran past more than one deadline
        self.skipped = 0

    def restart(self) -> None:
        """Next deadline one period from now."""
        self.deadline = time.perf_counter() + self.period

    def wait(self) -> float:
        """Block until the next deadline; return how late (s) the wake-up was (>= 0)."""
        deadline = self.deadline
        now = time.perf_counter()
        remaining = deadline - now - self.spin_s
        if remaining > 0.0:
            time.sleep(remaining)
        while True:
            now = time.perf_counter()
            if now >= deadline:
                break
        late = now - deadline
        # next deadline: keep the grid, but skip periods already missed instead of bursting
        nxt = deadline + self.period
        if nxt <= now:
            missed = int((now - deadline) / self.period)
            self.skipped += missed
            nxt = deadline + (missed + 1) * self.period
        self.deadline = nxt
        return late


class CycleStats:
    """Ring of per-cycle compute times (s) plus overrun counters.

    Written by the loop thread only (``record`` is a couple of array writes); ``snapshot`` may be
    called from another thread and copies the newest samples.
    """

    def __init__(self, period: float, capacity: int = 1 << 16) -> None:
        self.period = period
        self.capacity = capacity
        self.compute = np.zeros(capacity)
        self.lateness = np.zeros(capacity)
        self.count = 0
        self.overruns = 0
        self._lock = threading.Lock()

    def record(self, compute_s: float, late_s: float = 0.0) -> None:
        """Record one cycle's compute time and wake-up lateness (s)."""
        i = self.count & (self.capacity - 1)
        self.compute[i] = compute_s
        self.lateness[i] = late_s
        if compute_s + late_s > self.period:
            self.overruns += 1
        self.count += 1

    def window(self, since: int) -> tuple[FloatArray, FloatArray, int]:
        """Copies of compute and lateness samples recorded since count ``since``; and the count."""
        end = self.count
        n = min(end - since, self.capacity)
        if n <= 0:
            return np.zeros(0), np.zeros(0), end
        idx = np.arange(end - n, end) & (self.capacity - 1)
        return self.compute[idx].copy(), self.lateness[idx].copy(), end

    @staticmethod
    def percentiles_us(samples: FloatArray) -> tuple[float, float, float]:
        """(p50, p99, max) of samples in microseconds; zeros when empty."""
        if len(samples) == 0:
            return 0.0, 0.0, 0.0
        p50, p99 = np.percentile(samples, [50, 99])
        return float(p50 * 1e6), float(p99 * 1e6), float(samples.max() * 1e6)
