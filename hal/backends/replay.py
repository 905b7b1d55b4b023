"""The ``replay`` backend: plays a recorded session back so the daemon loop runs on it in lockstep.

A session (written by ``skind record``, see :mod:`skind.tools.recording`) holds the joint states
``(t, q, dq)`` of every cycle and each skin bus's CAN frames. The backend is a SIM clock: the
loop never sleeps, and time is the recording's.

One cycle:

* :meth:`ReplayArm.read` returns sample k (``state.t = t_k``) and, the first time it returns
  that sample, sends every recorded frame stamped up to that sample (``ts <= t_k + 1 µs`` when
  frames are on the loop clock, ``ts <= t_host_k`` when they were stamped with host time) onto a
  python-can virtual bus per skin bus, so the daemon's skin source receives them in the same
  cycle it did live. The 1 µs covers the candump log's µs resolution.
* :meth:`ReplayArm.write` accepts the command and ignores it (counted in ``commands_ignored``).
* :meth:`ReplayArm.advance` moves to sample k + 1.

End of recording: once every sample has been read, ``read`` returns
:attr:`HalStatus.DISCONNECTED` with ``last_error = "end of recording"`` (the link to the
"robot" is gone for good; a TIMEOUT would claim a late packet that will never come), and
:meth:`ReplayArm.recover` refuses with the same reason. ``finished`` is True from then on.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Self

import can
import numpy as np
from numpy.typing import NDArray

from hal.backends.options import ReplayOptions
from hal.errors import HardwareInitError
from hal.interface import ArmBackend, ClockKind, HalStatus, JointState, RobotSpec
from hal.options import BackendOptions, expect_options
from hal.types import FloatArray

__all__ = ["END_OF_RECORDING", "FRAME_TIME_TOLERANCE", "ReplayArm", "load_session"]

END_OF_RECORDING = "end of recording"
#: frames stamped up to this long after a sample belong to it (s): the log's resolution.
FRAME_TIME_TOLERANCE = 1e-6


def load_session(path: str | Path) -> dict[str, Any]:
    """Read and check a session's ``session.json``.

    Args:
        path: the session directory (or its ``session.json``).

    Returns:
        The manifest.

    Raises:
        HardwareInitError: missing, unreadable or not a skind session.

    """
    p = Path(path)
    mf = p if p.name == "session.json" else p / "session.json"
    try:
        doc = json.loads(mf.read_text(encoding="utf-8"))
    except OSError as exc:
        raise HardwareInitError(f"replay: cannot read {mf}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise HardwareInitError(f"replay: {mf} is not JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != "skind-session":
        raise HardwareInitError(f"replay: {mf} is not a skind session manifest")
    return doc


class ReplayArm(ArmBackend):
    """Plays a recorded session back (joint states and skin CAN frames) in lockstep.

    Args:
        robot: the arm; its joint count must match the recording's.
        path: the session directory.
        channels: skin bus name -> channel to replay its frames on (default: the recorded
            channel; tests pass unique ones).
        interface: python-can interface of the replay buses.
        bus_factory: opens a sending bus for a channel (default ``can.Bus`` with
            ``preserve_timestamps=True`` on ``virtual``, so frames keep their recorded stamps).

    """

    name = "replay"
    clock = ClockKind.SIM
    options = ReplayOptions

    def __init__(
        self,
        robot: RobotSpec,
        path: str,
        channels: Mapping[str, str] | None = None,
        interface: str = "virtual",
        bus_factory: Callable[[str], can.BusABC] | None = None,
    ) -> None:
        super().__init__(robot)
        self.path = Path(path)
        self.channels = dict(channels or {})
        self.interface = interface
        self._factory = bus_factory
        self.manifest: dict[str, Any] = {}
        self.t = np.zeros(0)
        self.t_host = np.zeros(0)
        self.q = np.zeros((0, self.n_dof))
        self.dq = np.zeros((0, self.n_dof))
        self.k = 0
        self.n_samples = 0
        self.finished = False
        self.commands_ignored = 0
        self.frames_sent = 0
        self.send_errors = 0
        self._emitted = -1
        self._frames: list[list[can.Message]] = []
        self._stamps: list[NDArray[np.float64]] = []
        self._next: list[int] = []
        self._buses: list[can.BusABC] = []
        self._use_host = False

    @classmethod
    def from_options(
        cls,
        robot: RobotSpec,
        options: BackendOptions,
        *,
        skin_channels: Mapping[str, str] | None = None,
    ) -> Self:
        """Build from ``[hal.replay]``; each recorded bus plays on its ``skin_channels`` entry."""
        o = expect_options(options, ReplayOptions, cls.name)
        return cls(robot, path=o.path, channels=skin_channels)

    # -- lifecycle ---------------------------------------------------------------------------
    def _on_configure(self) -> None:
        if not str(self.path):
            raise HardwareInitError("replay: no session path configured (hal.replay.path)")
        doc = load_session(self.path)
        self.manifest = doc
        jfile = self.path / str(doc.get("joints", {}).get("file", "joints.npz"))
        try:
            with np.load(jfile) as z:
                t = np.asarray(z["t"], dtype=float)
                t_host = np.asarray(z["t_host"], dtype=float)
                q = np.asarray(z["q"], dtype=float)
                dq = np.asarray(z["dq"], dtype=float)
        except (OSError, KeyError, ValueError) as exc:
            raise HardwareInitError(f"replay: cannot read joints {jfile}: {exc}") from None
        if q.ndim != 2 or q.shape[1] != self.n_dof:
            raise HardwareInitError(
                f"replay: {jfile} has {q.shape[1] if q.ndim == 2 else '?'} joints, "
                f"the robot {self.n_dof}"
            )
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))):
            raise HardwareInitError(f"replay: {jfile} holds non-finite samples")
        self.t, self.t_host, self.q, self.dq = t, t_host, q, dq
        self.n_samples = len(t)
        self._use_host = doc.get("frame_clock", "loop") == "host"
        for bus in doc.get("buses", []):
            name = str(bus["name"])
            log = self.path / str(bus["log"])
            try:
                with can.LogReader(log) as reader:
                    frames = list(reader)
            except Exception as exc:
                self._close_buses()
                raise HardwareInitError(
                    f"replay: cannot read CAN log {log}: {type(exc).__name__}: {exc}"
                ) from exc
            frames.sort(key=lambda m: m.timestamp)  # stable: keeps the order of equal stamps
            channel = self.channels.get(name, str(bus["channel"]))
            try:
                self._buses.append(self._open(channel))
            except Exception as exc:
                self._close_buses()
                raise HardwareInitError(
                    f"replay: cannot open {self.interface} channel {channel!r} for bus "
                    f"{name!r}: {exc}"
                ) from exc
            self._frames.append(frames)
            self._stamps.append(np.array([m.timestamp for m in frames], dtype=float))
            self._next.append(0)
        self.k = 0
        self._emitted = -1
        self.finished = self.n_samples == 0

    def _open(self, channel: str) -> can.BusABC:
        if self._factory is not None:
            return self._factory(channel)
        kwargs: dict[str, Any] = {}
        if self.interface == "virtual":
            kwargs["preserve_timestamps"] = True
        return can.Bus(channel=channel, interface=self.interface, **kwargs)

    def _on_shutdown(self) -> None:
        self._close_buses()

    def _close_buses(self) -> None:
        for b in self._buses:
            try:
                b.shutdown()
            except Exception:  # closing must not raise
                pass
        self._buses = []

    def recover(self) -> str | None:
        """Refuse once the recording is over; nothing else can fail."""
        return END_OF_RECORDING if self.finished else None

    def diagnostics(self) -> dict[str, float | int | str | None]:
        """Playback position and what was sent or ignored."""
        return {
            "sample": self.k,
            "samples": self.n_samples,
            "t": float(self.t[min(self.k, self.n_samples - 1)]) if self.n_samples else None,
            "frames_sent": self.frames_sent,
            "send_errors": self.send_errors,
            "commands_ignored": self.commands_ignored,
            "finished": int(self.finished),
        }

    # -- the cycle ---------------------------------------------------------------------------
    def read(self, state: JointState) -> HalStatus:
        """Fill ``state`` with sample k and send its CAN frames (once). Never raises."""
        if self.k >= self.n_samples:
            self.finished = True
            self.last_error = END_OF_RECORDING
            return HalStatus.DISCONNECTED
        k = self.k
        state.t = float(self.t[k])
        state.q[:] = self.q[k]
        state.dq[:] = self.dq[k]
        state.tau[:] = 0.0
        state.robot_mode = "replay"
        if self._emitted != k:
            self._emitted = k
            limit = float(self.t_host[k]) if self._use_host else state.t + FRAME_TIME_TOLERANCE
            self._emit(limit)
        return HalStatus.OK

    def _emit(self, limit: float) -> None:
        for i, bus in enumerate(self._buses):
            stamps = self._stamps[i]
            j = self._next[i]
            end = int(np.searchsorted(stamps, limit, side="right"))
            frames = self._frames[i]
            while j < end:
                try:
                    bus.send(frames[j])
                    self.frames_sent += 1
                except Exception:  # a closed or full bus must not raise into the loop
                    self.send_errors += 1
                j += 1
            self._next[i] = j

    def write(self, dq: FloatArray) -> HalStatus:
        """Accept and ignore a command (counted)."""
        self.commands_ignored += 1
        return HalStatus.OK

    def advance(self) -> None:
        """Move to the next recorded sample."""
        if self.k < self.n_samples:
            self.k += 1
