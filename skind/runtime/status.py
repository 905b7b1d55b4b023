"""The console's status line: one a second, printed from its own thread, never the loop's."""

from __future__ import annotations

import sys
import threading
from typing import TYPE_CHECKING, TextIO

from skind.runtime.ports import Mode
from skind.runtime.timing import CycleStats

if TYPE_CHECKING:
    from skind.runtime.daemon import Daemon


class StatusPrinter:
    """Prints one status line per second from its own thread (never from the loop thread)."""

    def __init__(self, daemon: Daemon, stream: TextIO | None = None, interval: float = 1.0) -> None:
        self.daemon = daemon
        self.stream = stream if stream is not None else sys.stdout
        self.interval = interval
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="skind-status", daemon=True)
        self._since = 0

    def start(self) -> None:
        """Start printing."""
        self._thread.start()

    def stop(self) -> None:
        """Stop printing and print a last line."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.print_line()

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self.print_line()

    def print_line(self) -> None:
        """One line: time, mode, EE position, loop p50/p99, overruns."""
        d = self.daemon
        comp, _, self._since = d.stats.window(self._since)
        p50, p99, _ = CycleStats.percentiles_us(comp)
        p, _ = d.c.kin.tool_pose()
        extra = ""
        if d.c.perception is not None:
            extra = f" points={d.c.cloud.n} unknown={d.c.perception.n_unknown}"
        md = d.c.controller.min_distance
        if md is not None:
            extra += f" min_dist={md:.3f}m"
        cause = f" ({d.fault or d.stop_cause})" if d.mode in (Mode.FAULT, Mode.STOPPED) else ""
        print(
            f"t={d.t:8.3f}s mode={d.mode}{cause} ee=({p[0]:+.3f},{p[1]:+.3f},{p[2]:+.3f}) "
            f"loop p50={p50:.0f}us p99={p99:.0f}us overruns={d.stats.overruns}{extra}",
            file=self.stream,
            flush=True,
        )
