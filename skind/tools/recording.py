"""Session recording: the skin's CAN traffic and the joint states, for replay in lockstep.

A session directory holds::

    session.json      manifest: format, clocks, buses (name, interface, channel, log file,
                      frame count), joint names and sample count, anything the caller adds
    can_<bus>.log     each skin bus's frames, candump format (python-can's CanutilsLogWriter;
                      absolute timestamps with µs resolution); ``.blf`` on request
    joints.npz        ``t`` (N,), ``t_host`` (N,), ``q`` (N, n), ``dq`` (N, n), ``names``

Clocks. ``t`` is the loop's clock (``JointState.t``: simulated time for SIM backends, the
robot's clock otherwise) and ``t_host`` the host's ``time.time()`` at the same call. A frame's
timestamp is whatever its bus delivered: with the emulated skin it is the loop time the emulator
was ticked with (python-can ``virtual`` buses opened with ``preserve_timestamps=True``), so frames
and joints share the loop clock (``frame_clock = "loop"``); on real buses the interface stamps
frames with host time (``frame_clock = "host"``), and replay aligns them with ``t_host``. The
replay backend (:mod:`hal.backends.replay`) reads the manifest to know which.

Each bus is logged to its own file from its own :class:`can.Notifier` thread, so the loop
thread only appends joint rows to preallocated blocks (a few array writes per cycle), and each
file's timestamps stay in order (python-can's candump writer clamps a timestamp that goes
backwards, which interleaving two buses in one file would cause).
"""

from __future__ import annotations

import datetime as _dt
import json
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import can
import numpy as np

from hal.skin import SkinBusSpec
from hal.types import FloatArray
from skind.errors import SkindError

__all__ = ["SESSION_FORMAT", "Recorder", "RecordingError"]


#: ``session.json``'s ``format`` value.
SESSION_FORMAT = "skind-session"
SESSION_VERSION = 1


class RecordingError(SkindError):
    """A session cannot be written (the message names the path and the cause)."""


class _CountingListener(can.Listener):
    """Forwards frames to a writer and counts them (called from the notifier thread)."""

    def __init__(self, writer: can.Listener) -> None:
        self.writer = writer
        self.count = 0

    def on_message_received(self, msg: can.Message) -> None:
        """Count and write one frame."""
        self.count += 1
        self.writer.on_message_received(msg)

    def stop(self) -> None:
        """Ignore the notifier's stop: frames still queued are written before :meth:`close`."""

    def close(self) -> None:
        """Flush and close the log file."""
        self.writer.stop()


def _open_listen_bus(spec: SkinBusSpec) -> can.BusABC:
    return can.Bus(channel=spec.channel, interface=spec.interface, bitrate=spec.bitrate)


class Recorder:
    """Records the skin buses' frames and the joint states of one session.

    Construct it before the skin starts sending (it attaches its own bus on each channel), call
    :meth:`record_joints` once per cycle from the loop thread and :meth:`close` at the end.

    Args:
        out_dir: the session directory (created; must not already hold a session).
        buses: the skin buses to record.
        joint_names: names of the recorded joints (their count fixes the row size).
        frame_clock: ``"loop"`` when frame timestamps are on the loop clock (emulated skin,
            replay), ``"host"`` when the interface stamps them with host time (real buses).
        clock: the loop clock's kind, for the manifest (``"sim"``, ``"hal"``, ``"host"``).
        manifest: extra JSON-able entries for ``session.json`` (e.g. the configuration).
        log_format: ``".log"`` (candump) or ``".blf"``.
        block_rows: joint rows per preallocated block.
        bus_factory: opens a listening bus for a spec (default: python-can ``can.Bus``).

    Raises:
        RecordingError: the directory cannot be created or already holds a session, or a bus
            cannot be opened.

    """

    def __init__(
        self,
        out_dir: str | Path,
        buses: Sequence[SkinBusSpec],
        joint_names: Sequence[str],
        frame_clock: Literal["loop", "host"] = "loop",
        clock: str = "sim",
        manifest: Mapping[str, Any] | None = None,
        log_format: Literal[".log", ".blf"] = ".log",
        block_rows: int = 4096,
        bus_factory: Callable[[SkinBusSpec], can.BusABC] = _open_listen_bus,
    ) -> None:
        self.out_dir = Path(out_dir)
        if (self.out_dir / "session.json").exists():
            raise RecordingError(f"{self.out_dir}: already holds a session (session.json)")
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecordingError(f"{self.out_dir}: cannot create: {exc.strerror}") from None
        self.buses = tuple(buses)
        self.joint_names = tuple(joint_names)
        self.n_joints = len(self.joint_names)
        self.frame_clock = frame_clock
        self.clock = clock
        self.manifest = dict(manifest or {})
        self.created = _dt.datetime.now(_dt.UTC).isoformat()
        self._cols = 2 + 2 * self.n_joints
        self._block_rows = int(block_rows)
        self._blocks: list[FloatArray] = [np.empty((self._block_rows, self._cols))]
        self._row = 0
        self.samples = 0
        self._closed = False
        self._bus_objs: list[can.BusABC] = []
        self._listeners: list[_CountingListener] = []
        self._notifiers: list[can.Notifier] = []
        self.log_files: list[str] = []
        try:
            for spec in self.buses:
                name = f"can_{spec.name}{log_format}"
                bus = bus_factory(spec)
                self._bus_objs.append(bus)
                listener = _CountingListener(can.Logger(self.out_dir / name))
                self._listeners.append(listener)
                self.log_files.append(name)
                self._notifiers.append(can.Notifier(bus, [listener], timeout=0.05))
        except Exception as exc:
            self._shutdown_buses()
            raise RecordingError(
                f"{self.out_dir}: cannot attach to skin bus: {type(exc).__name__}: {exc}"
            ) from exc

    # -- the loop thread -------------------------------------------------------------------
    def record_joints(self, t: float, q: FloatArray, dq: FloatArray) -> None:
        """Append one joint sample: loop time ``t`` (s), ``q`` (rad), ``dq`` (rad/s)."""
        if self._closed:
            return
        if self._row == self._block_rows:
            self._blocks.append(np.empty((self._block_rows, self._cols)))
            self._row = 0
        row = self._blocks[-1][self._row]
        n = self.n_joints
        row[0] = t
        row[1] = time.time()
        row[2 : 2 + n] = q
        row[2 + n :] = dq
        self._row += 1
        self.samples += 1

    # -- end ---------------------------------------------------------------------------------
    def joints(self) -> FloatArray:
        """Return the recorded rows so far, ``(N, 2 + 2n)``: t, t_host, q, dq (a copy)."""
        full = self._blocks[:-1]
        parts = [*full, self._blocks[-1][: self._row]]
        return np.concatenate(parts) if parts else np.empty((0, self._cols))

    def close(self) -> None:
        """Flush the logs, write ``joints.npz`` and ``session.json``; safe to call twice.

        Raises:
            RecordingError: a file cannot be written.

        """
        if self._closed:
            return
        self._closed = True
        for notifier in self._notifiers:
            notifier.stop(timeout=2.0)
        # frames still queued on our buses after the notifier threads stopped
        for bus, listener in zip(self._bus_objs, self._listeners, strict=True):
            while True:
                try:
                    msg = bus.recv(timeout=0.0)
                except Exception:
                    break
                if msg is None:
                    break
                listener.on_message_received(msg)
        for listener in self._listeners:
            listener.close()
        self._shutdown_buses()
        rows = self.joints()
        n = self.n_joints
        try:
            np.savez_compressed(
                self.out_dir / "joints.npz",
                t=rows[:, 0],
                t_host=rows[:, 1],
                q=rows[:, 2 : 2 + n],
                dq=rows[:, 2 + n :],
                names=np.array(self.joint_names),
            )
            doc = {
                "format": SESSION_FORMAT,
                "version": SESSION_VERSION,
                "created": self.created,
                "clock": self.clock,
                "frame_clock": self.frame_clock,
                "buses": [
                    {
                        "name": spec.name,
                        "interface": spec.interface,
                        "channel": spec.channel,
                        "bitrate": spec.bitrate,
                        "log": fname,
                        "frames": listener.count,
                    }
                    for spec, fname, listener in zip(
                        self.buses, self.log_files, self._listeners, strict=True
                    )
                ],
                "joints": {
                    "file": "joints.npz",
                    "names": list(self.joint_names),
                    "samples": int(rows.shape[0]),
                },
                **self.manifest,
            }
            (self.out_dir / "session.json").write_text(
                json.dumps(doc, indent=2, default=_json_default) + "\n", encoding="utf-8"
            )
        except OSError as exc:
            raise RecordingError(f"{self.out_dir}: cannot write: {exc.strerror}") from None

    def _shutdown_buses(self) -> None:
        for bus in self._bus_objs:
            try:
                bus.shutdown()
            except Exception:  # closing must not raise
                pass

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _json_default(obj: object) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON-able: {type(obj).__name__}")
