"""Optional real-time setup of the loop thread: SCHED_FIFO, CPU affinity, mlockall, GC.

Each step is tried only when configured, and a refusal (no permission, no such CPU) becomes a
warning string instead of an error: the daemon still runs, just without that guarantee.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys

from skind.config import RealtimeConfig

_MCL_CURRENT = 1
_MCL_FUTURE = 2


def apply_realtime(cfg: RealtimeConfig) -> list[str]:
    """Apply the configured real-time settings to the calling thread; return warnings."""
    warnings: list[str] = []
    sys.setswitchinterval(cfg.switch_interval)
    if cfg.cpu is not None:
        try:
            os.sched_setaffinity(0, {cfg.cpu})
        except (OSError, ValueError) as exc:
            warnings.append(f"CPU affinity to core {cfg.cpu} refused: {exc}")
    if cfg.sched_fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.priority))
        except (OSError, AttributeError) as exc:
            warnings.append(
                f"SCHED_FIFO priority {cfg.priority} refused ({exc}); running with the default "
                "scheduler (grant CAP_SYS_NICE or LimitRTPRIO)"
            )
    if cfg.mlockall:
        libc_name = ctypes.util.find_library("c") or "libc.so.6"
        libc = ctypes.CDLL(libc_name, use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            warnings.append(
                f"mlockall refused: {os.strerror(err)} (raise LimitMEMLOCK or grant CAP_IPC_LOCK)"
            )
    if cfg.gc_freeze:
        gc.collect()
        gc.freeze()
    return warnings
