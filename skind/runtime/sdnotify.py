"""systemd notification protocol (sd_notify) without a dependency.

One datagram of newline-separated ``KEY=VALUE`` lines to the AF_UNIX socket in
``$NOTIFY_SOCKET`` (a leading ``@`` is the abstract namespace). Outside systemd every call is a
no-op.
"""

from __future__ import annotations

import os
import socket


class Notifier:
    """Sends READY/WATCHDOG/STATUS/STOPPING to systemd when run under it."""

    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self._addr: str | None = None
        self._sock: socket.socket | None = None
        if addr:
            self._addr = "\0" + addr[1:] if addr.startswith("@") else addr
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        #: seconds between watchdog pings (half systemd's timeout), None when not enabled
        self.watchdog_interval: float | None = None
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_interval = int(usec) / 2e6

    @property
    def enabled(self) -> bool:
        """True when running under systemd with a notify socket."""
        return self._sock is not None

    def notify(self, **fields: str) -> bool:
        """Send ``KEY=VALUE`` lines (keys upper-cased); True if sent."""
        if self._sock is None or self._addr is None:
            return False
        msg = "\n".join(f"{k.upper()}={v}" for k, v in fields.items()).encode()
        try:
            self._sock.sendto(msg, self._addr)
        except OSError:
            return False
        return True

    def ready(self, status: str = "") -> bool:
        """READY=1 (plus an optional STATUS line)."""
        return self.notify(ready="1", status=status) if status else self.notify(ready="1")

    def watchdog(self) -> bool:
        """WATCHDOG=1: the loop is healthy."""
        return self.notify(watchdog="1")

    def stopping(self) -> bool:
        """STOPPING=1."""
        return self.notify(stopping="1")

    def close(self) -> None:
        """Close the socket; safe to call twice."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
