"""Sections ``[loop]`` and ``[loop.rt]``: the fixed-rate control loop and its scheduling."""

from __future__ import annotations

from pydantic import Field

from skind.config.base import Model, PositiveFloat


class RealtimeConfig(Model):
    """Optional real-time scheduling of the loop thread (skipped with a warning if refused)."""

    sched_fifo: bool = False
    priority: int = Field(default=80, ge=1, le=99)
    cpu: int | None = Field(default=None, ge=0)
    mlockall: bool = False
    #: freeze the GC after configure and keep it off in the loop thread.
    gc_freeze: bool = True
    #: Python's thread switch interval (s); short so other threads cannot hold the GIL long.
    switch_interval: PositiveFloat = 1e-4


class LoopConfig(Model):
    """The fixed-rate control loop."""

    rate_hz: float = Field(default=1000.0, gt=0.0, le=10000.0)
    #: the hybrid timer sleeps until this long before the deadline, then spins (s).
    spin_s: float = Field(default=0.0003, ge=0.0, le=0.01)
    rt: RealtimeConfig = RealtimeConfig()

    @property
    def period(self) -> float:
        """Loop period (s)."""
        return 1.0 / self.rate_hz
