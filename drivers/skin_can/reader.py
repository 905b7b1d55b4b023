"""Non-blocking reading of one CAN bus into a :class:`SkinDecoder`."""

from __future__ import annotations

import logging
from types import TracebackType

import can

from drivers.skin_can.decoder import SkinDecoder

__all__ = ["BusReader"]

_log = logging.getLogger(__name__)


class BusReader:
    """Drains an already-open python-can bus into one decoder, without blocking.

    Attributes:
        bus: The wrapped bus (owned: :meth:`close` shuts it down).
        decoder: The decoder frames are fed to.
        use_msg_timestamp: Feed ``msg.timestamp`` instead of the caller's clock (log replay).
        bus_errors: Number of exceptions raised by ``bus.recv`` (not one of the spec's
            counters: these are interface failures, not frames).
        last_bus_error: Text of the most recent such exception, or None.
        closed: True once :meth:`close` ran.

    """

    def __init__(
        self, bus: can.BusABC, decoder: SkinDecoder, use_msg_timestamp: bool = False
    ) -> None:
        """Wrap ``bus`` and ``decoder``.

        Args:
            bus: An open python-can bus carrying one skin bus's frames.
            decoder: The decoder configured for the units on that bus.
            use_msg_timestamp: If True, feed each message's own timestamp (s) instead of the
                ``now`` passed to :meth:`drain`.

        """
        self.bus = bus
        self.decoder = decoder
        self.use_msg_timestamp = use_msg_timestamp
        self.bus_errors = 0
        self.last_bus_error: str | None = None
        self.closed = False

    def drain(self, now: float, max_frames: int = 512) -> int:
        """Feed every frame already received, up to ``max_frames``, then return.

        Uses ``bus.recv(timeout=0.0)``, so it never waits for frames. Never raises: an exception
        from ``recv`` (normally a ``can.CanError``) is counted in ``bus_errors`` and ends the
        drain.

        Args:
            now: The control loop's clock, s; the receive time fed to the decoder (unless
                ``use_msg_timestamp``).
            max_frames: Upper bound on frames read in this call (bounds the loop's time).

        Returns:
            The number of frames read and fed (accepted or dropped).

        """
        if self.closed:
            return 0
        recv = self.bus.recv
        feed = self.decoder.feed
        use_ts = self.use_msg_timestamp
        n = 0
        while n < max_frames:
            try:
                msg = recv(timeout=0.0)
            except Exception as exc:  # can.CanError, or an interface's OSError
                self.bus_errors += 1
                self.last_bus_error = f"{type(exc).__name__}: {exc}"
                return n
            if msg is None:
                break
            feed(msg, msg.timestamp if use_ts else now)
            n += 1
        return n

    def close(self) -> None:
        """Shut the bus down; calling it again does nothing. Never raises."""
        if self.closed:
            return
        self.closed = True
        try:
            self.bus.shutdown()
        except Exception as exc:
            _log.warning("error while shutting down CAN bus %s: %s", self.bus, exc)

    def __enter__(self) -> BusReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
