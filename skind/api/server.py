"""skind's Zenoh API server: state, points and diagnostics out; goal, stop and recover in.

This module implements ``shared/spec/zenoh-api.md`` (version 1) on the daemon side, with the
keys of :mod:`skind.api.keys`, the session of :mod:`skind.api.session` and the payloads of
:mod:`skind.api.payloads`. Who serves each key:

- ``state``, ``points``, ``diagnostics``: publishers, put by the telemetry thread (state and
  points from :meth:`ZenohInterface.offer_state` / :meth:`ZenohInterface.offer_points`,
  diagnostics every ``1 / diagnostics_rate_hz`` s);
- ``goal``, ``stop``: queryables answered in Zenoh's callback threads (short);
- ``recover``: queryable answered by a recovery worker thread (the call blocks);
- ``alive``: liveliness token, declared while the interface is open.

Threads. The 1 kHz loop only calls :meth:`ZenohInterface.offer_state` and
:meth:`ZenohInterface.offer_points`; they snapshot the values into one tuple and store its
reference (atomic under the GIL): no lock, no syscall, no JSON, no Zenoh call. The single
telemetry thread wakes every half state period (``0.5 / state_rate_hz``), takes the newest
snapshot if it has not published it yet, serialises it and puts it. The loop does not wake
that thread (``Event.set`` is a syscall on the loop thread, far dearer than the store); the
price of polling is at most half a state period of extra latency. When the thread falls
behind, the newest sample wins and the overwritten ones are counted (``dropped_states``,
``dropped_points``).

Queryable callbacks run in Zenoh's threads and only parse, call the non-blocking
:class:`~skind.runtime.ports.DaemonPort` methods and reply; a recovery, which may block for
seconds, runs on its own worker thread that replies when it is done (a Zenoh
:class:`zenoh.Query` stays answerable until it is dropped).

A state sample that cannot be serialised (a non-finite field other than ``min_distance``, see
:mod:`skind.api.payloads`) is not published: ``invalid_states`` is counted and a warning logged
(at most every few seconds).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
import zenoh
from numpy.typing import NDArray

from hal.types import FloatArray
from skind.api.client import zenoh_error_text
from skind.api.goals import parse_goal
from skind.api.keys import Keys
from skind.api.payloads import (
    PointsSnapshot,
    StateSnapshot,
    json_bytes,
    points_payload,
    snapshot,
    state_payload,
)
from skind.api.session import build_zenoh_config
from skind.config import IkConfig, Workspace, ZenohConfig
from skind.errors import GoalError, SkindError
from skind.runtime.ports import DaemonPort

__all__ = ["ZenohInterface"]

log = logging.getLogger(__name__)

JSON_ENCODING = zenoh.Encoding.APPLICATION_JSON
#: how long :meth:`ZenohInterface.close` waits for a running recovery to reply (s).
RECOVER_JOIN_TIMEOUT = 10.0
#: publish durations kept for the diagnostics' percentiles.
TIMING_WINDOW = 1024
#: least interval between two warnings of the same kind from the telemetry thread (s).
WARN_INTERVAL = 5.0


def _percentiles_us(samples_ns: Sequence[int]) -> dict[str, float | None]:
    if not samples_ns:
        return {"p50": None, "p99": None, "max": None}
    arr = np.asarray(samples_ns, dtype=np.float64) / 1e3
    p50, p99 = np.percentile(arr, [50.0, 99.0])
    return {"p50": round(float(p50), 1), "p99": round(float(p99), 1), "max": float(arr.max())}


def _payload_bytes(query: zenoh.Query) -> bytes:
    payload = query.payload
    return b"" if payload is None else payload.to_bytes()


class ZenohInterface:
    """The daemon's Zenoh session: publishers, queryables and the liveliness token.

    Typical use by the daemon::

        zi = ZenohInterface(cfg.zenoh, cfg.robot.name, port, cfg.workspace, cfg.controller.ik)
        zi.open()
        ...  # loop thread: zi.offer_state(...) at cfg.zenoh.state_rate_hz, zi.offer_points(...)
        zi.close()

    The caller decimates :meth:`offer_state` to ``cfg.state_rate_hz``; the telemetry thread
    looks for a new snapshot every half state period and publishes the newest one it finds.

    Attributes:
        keys: the key expressions in use.
        published_states: state samples put on Zenoh.
        states_offered: calls of :meth:`offer_state`.
        dropped_states: state samples overwritten by a newer one before they were taken.
        invalid_states: state samples refused (non-finite value, wrong vector length).
        published_points: point samples put on Zenoh.
        points_offered: calls of :meth:`offer_points`.
        dropped_points: point samples overwritten before they were taken.
        publish_errors: puts that Zenoh refused.
        goals_accepted: goal requests accepted by the port.
        goals_refused: goal requests refused (bad payload or refused by the port).

    """

    def __init__(
        self, cfg: ZenohConfig, robot: str, port: DaemonPort, workspace: Workspace, ik: IkConfig
    ) -> None:
        self.keys = Keys.for_robot(cfg.prefix, robot)
        self._cfg = cfg
        self._port = port
        self._workspace = workspace
        self._ik = ik
        self._session: zenoh.Session | None = None
        self._queryables: list[zenoh.Queryable[None]] = []
        self._token: zenoh.LivelinessToken | None = None
        self._pub_state: zenoh.Publisher | None = None
        self._pub_points: zenoh.Publisher | None = None
        self._pub_diag: zenoh.Publisher | None = None
        self._closed = False
        # Newest snapshots, written only by the loop thread; the telemetry thread remembers the
        # last one it took and publishes a snapshot when it is a different object.
        self._state: StateSnapshot | None = None
        self._points: PointsSnapshot | None = None
        self._state_taken: StateSnapshot | None = None
        self._points_taken: PointsSnapshot | None = None
        self._states_taken = 0
        self._points_taken_n = 0
        self.states_offered = 0
        self.points_offered = 0
        self._poll = 0.5 / cfg.state_rate_hz
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        # Counters written from Zenoh threads and the telemetry thread.
        self._stats_lock = threading.Lock()
        self._state_publish_ns: deque[int] = deque(maxlen=TIMING_WINDOW)
        self._last_warn: dict[str, float] = {}
        self._recover_lock = threading.Lock()
        self._recover_thread: threading.Thread | None = None
        self.published_states = 0
        self.invalid_states = 0
        self.published_points = 0
        self.nonfinite_points = 0
        self.publish_errors = 0
        self.goals_accepted = 0
        self.goals_refused = 0

    # ----------------------------------------------------------------------------- lifecycle

    def open(self) -> None:
        """Open the session, declare every entity, start the telemetry thread.

        The liveliness token is declared last, so a client that sees it can query at once.

        Raises:
            ConfigError: the Zenoh configuration is invalid.
            SkindError: the session cannot be opened (e.g. the listen port is taken), or the
                interface was already opened.

        """
        if self._session is not None or self._closed:
            raise SkindError("the Zenoh interface can only be opened once")
        conf = build_zenoh_config(self._cfg)
        try:
            self._session = zenoh.open(conf)
        except zenoh.ZError as exc:
            raise SkindError(
                f"cannot open the Zenoh session (mode {self._cfg.mode}, listen "
                f"{list(self._cfg.listen)}, connect {list(self._cfg.connect)}): "
                f"{zenoh_error_text(exc)}"
            ) from None
        try:
            self._declare(self._session)
        except BaseException:
            self.close()
            raise
        self._thread = threading.Thread(target=self._telemetry, name="skind-telemetry", daemon=True)
        self._thread.start()
        log.info("zenoh interface open: %s (listen %s)", self.keys.alive, list(self._cfg.listen))

    def _declare(self, s: zenoh.Session) -> None:
        self._pub_state = s.declare_publisher(
            self.keys.state,
            encoding=JSON_ENCODING,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.DATA_HIGH,
            express=True,
        )
        self._pub_points = s.declare_publisher(
            self.keys.points,
            encoding=JSON_ENCODING,
            congestion_control=zenoh.CongestionControl.DROP,
        )
        self._pub_diag = s.declare_publisher(self.keys.diagnostics, encoding=JSON_ENCODING)
        self._queryables = [
            s.declare_queryable(self.keys.goal, self._on_goal),
            s.declare_queryable(self.keys.stop, self._on_stop),
            s.declare_queryable(self.keys.recover, self._on_recover),
        ]
        self._token = s.liveliness().declare_token(self.keys.alive)

    def close(self) -> None:
        """Stop serving, publish the last state, withdraw the token, close; safe to call twice.

        A running recovery is given up to ``RECOVER_JOIN_TIMEOUT`` seconds to send its reply.
        The newest state (the daemon's last, e.g. ``stopped``) is put before the token goes, so
        a client that sees the daemon leave has seen its final state.
        """
        if self._closed:
            return
        self._closed = True
        for queryable in self._queryables:
            self._undeclare(queryable)
        self._queryables = []
        worker = self._recover_thread
        if worker is not None:
            worker.join(RECOVER_JOIN_TIMEOUT)
            if worker.is_alive():
                log.warning("recovery still running at close; its reply is lost")
        self._stopping.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
            self._publish_pending()
        if self._token is not None:
            self._undeclare(self._token)
            self._token = None
        for pub in (self._pub_state, self._pub_points, self._pub_diag):
            if pub is not None:
                self._undeclare(pub)
        self._pub_state = self._pub_points = self._pub_diag = None
        if self._session is not None:
            session: Any = self._session  # the stub leaves close() unannotated
            try:
                session.close()
            except zenoh.ZError as exc:
                log.warning("closing the Zenoh session: %s", exc)
        log.info("zenoh interface closed")

    @staticmethod
    def _undeclare(entity: Any) -> None:
        try:
            entity.undeclare()
        except zenoh.ZError as exc:
            log.debug("undeclare: %s", exc)

    def __enter__(self) -> ZenohInterface:
        self.open()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # --------------------------------------------------------------------- loop-thread side

    def offer_state(
        self,
        t: float,
        seq: int,
        mode: str,
        q: FloatArray | Sequence[float],
        dq: FloatArray | Sequence[float],
        ee_position: FloatArray | Sequence[float],
        ee_orientation: FloatArray | Sequence[float],
        goal_id: str | None,
        min_distance: float | None,
        stale_sensors: int,
        fault: str | None,
        stop_cause: str | None = None,
    ) -> None:
        """Stash the newest state for the telemetry thread; cheap, never blocks.

        Arrays are copied here (tuples kept as they are), so the caller may pass its live
        buffers. No lock, no JSON, no Zenoh call on the caller's thread. Call it from one
        thread (the loop), decimated to ``state_rate_hz``.

        Args:
            t: loop time (s).
            seq: cycle counter.
            mode: current mode string.
            q: joint positions (rad), 7 values.
            dq: joint velocities (rad/s), 7 values.
            ee_position: end-effector position (m, base frame), 3 values.
            ee_orientation: end-effector quaternion [x, y, z, w], 4 values.
            goal_id: id of the current goal, or None.
            min_distance: smallest robot-obstacle distance (m); None or non-finite when
                nothing is perceived.
            stale_sensors: number of sensors whose data is stale.
            fault: fault reason while in ``fault``, else None.
            stop_cause: why the arm stopped while ``stopping``/``stopped`` (an added field:
                readers that do not know it ignore it), else None.

        """
        snap = (
            t, seq, mode, snapshot(q), snapshot(dq),
            snapshot(ee_position), snapshot(ee_orientation),
            goal_id, min_distance, stale_sensors, fault, stop_cause,
        )  # fmt: skip
        self._state = snap
        self.states_offered += 1

    def offer_points(
        self, t: float, points: NDArray[np.float64], sensor_ids: NDArray[np.int64]
    ) -> None:
        """Stash the newest obstacle points (n, 3) and their sensor ids (n,); cheap.

        The arrays are copied, so views of the loop's preallocated buffers may be passed.
        Call it from one thread (the loop).
        """
        snap = (
            float(t),
            np.array(points, dtype=np.float64, copy=True),
            np.array(sensor_ids, dtype=np.int64, copy=True),
        )
        self._points = snap
        self.points_offered += 1

    @property
    def dropped_states(self) -> int:
        """State samples overwritten before the telemetry thread took them."""
        pending = 1 if self._state is not self._state_taken else 0
        return max(0, self.states_offered - self._states_taken - pending)

    @property
    def dropped_points(self) -> int:
        """Point samples overwritten before the telemetry thread took them."""
        pending = 1 if self._points is not self._points_taken else 0
        return max(0, self.points_offered - self._points_taken_n - pending)

    # ------------------------------------------------------------------- telemetry thread

    def _telemetry(self) -> None:
        period = 1.0 / self._cfg.diagnostics_rate_hz
        next_diag = time.monotonic() + period
        while not self._stopping.wait(self._poll):
            self._publish_pending()
            now = time.monotonic()
            if now >= next_diag:
                self._publish_diagnostics()
                next_diag += period
                if next_diag <= now:
                    next_diag = now + period

    def _publish_pending(self) -> None:
        """Publish the newest state and points snapshots if not yet published."""
        state = self._state
        if state is not None and state is not self._state_taken:
            self._state_taken = state
            self._states_taken += 1
            self._publish_state(state)
        points = self._points
        if points is not None and points is not self._points_taken:
            self._points_taken = points
            self._points_taken_n += 1
            self._publish_points(points)

    def _put(self, pub: zenoh.Publisher | None, payload: bytes) -> bool:
        if pub is None:
            return False
        try:
            pub.put(payload)
        except zenoh.ZError as exc:
            with self._stats_lock:
                self.publish_errors += 1
            self._warn("put", f"publishing on {pub.key_expr} failed: {exc}")
            return False
        return True

    def _publish_state(self, snap: StateSnapshot) -> None:
        t0 = time.perf_counter_ns()
        try:
            payload = state_payload(snap)
        except (ValueError, TypeError) as exc:
            with self._stats_lock:
                self.invalid_states += 1
            self._warn("state", f"state sample seq {snap[1]} not published: {exc}")
            return
        if self._put(self._pub_state, payload):
            dt = time.perf_counter_ns() - t0
            with self._stats_lock:
                self.published_states += 1
                self._state_publish_ns.append(dt)

    def _publish_points(self, snap: PointsSnapshot) -> None:
        try:
            payload, n_bad = points_payload(snap)
        except (ValueError, TypeError) as exc:
            self._warn("points", f"points sample not published: {exc}")
            return
        if self._put(self._pub_points, payload):
            with self._stats_lock:
                self.published_points += 1
                self.nonfinite_points += n_bad

    def _publish_diagnostics(self) -> None:
        try:
            doc = dict(self._port.diagnostics())
        except Exception as exc:
            self._warn("diagnostics", f"port.diagnostics() failed: {exc!r}")
            doc = {"diagnostics_error": repr(exc)}
        doc["zenoh"] = self.counters()
        self._put(self._pub_diag, json_bytes(doc))

    def counters(self) -> dict[str, Any]:
        """Return the interface's own counters and state publish timing (µs), as in diagnostics."""
        with self._stats_lock:
            timing = list(self._state_publish_ns)
            out: dict[str, Any] = {
                "states_offered": self.states_offered,
                "published_states": self.published_states,
                "dropped_states": self.dropped_states,
                "invalid_states": self.invalid_states,
                "points_offered": self.points_offered,
                "published_points": self.published_points,
                "dropped_points": self.dropped_points,
                "nonfinite_points": self.nonfinite_points,
                "publish_errors": self.publish_errors,
                "goals_accepted": self.goals_accepted,
                "goals_refused": self.goals_refused,
            }
        out["state_publish_us"] = _percentiles_us(timing)
        return out

    def state_publish_times_ns(self) -> list[int]:
        """Return the last (up to ``TIMING_WINDOW``) serialise+put times of state samples (ns)."""
        with self._stats_lock:
            return list(self._state_publish_ns)

    def _warn(self, kind: str, message: str) -> None:
        now = time.monotonic()
        if now - self._last_warn.get(kind, -math.inf) >= WARN_INTERVAL:
            self._last_warn[kind] = now
            log.warning(message)

    # ------------------------------------------------------------------ queryable callbacks

    def _reply(self, query: zenoh.Query, key: str, doc: dict[str, Any]) -> None:
        try:
            query.reply(key, json_bytes(doc), encoding=JSON_ENCODING)
        except zenoh.ZError as exc:
            log.debug("reply on %s failed: %s", key, exc)

    @staticmethod
    def _reply_err(query: zenoh.Query, doc: dict[str, Any]) -> None:
        try:
            query.reply_err(json_bytes(doc), encoding=JSON_ENCODING)
        except zenoh.ZError as exc:
            log.debug("error reply failed: %s", exc)

    def _on_goal(self, query: zenoh.Query) -> None:
        with query:
            try:
                goal = parse_goal(
                    _payload_bytes(query), self._workspace, self._ik.max_speed,
                    self._ik.default_speed,
                )  # fmt: skip
                self._port.submit_goal(goal)
            except Exception as exc:
                with self._stats_lock:
                    self.goals_refused += 1
                if isinstance(exc, GoalError):
                    error = str(exc)
                    log.info("goal refused: %s", error)
                else:
                    error = f"internal error: {exc!r}"
                    log.exception("goal handling failed")
                self._reply_err(query, {"accepted": False, "error": error})
            else:
                with self._stats_lock:
                    self.goals_accepted += 1
                log.info("goal %s accepted: position %s", goal.id, goal.position)
                self._reply(query, self.keys.goal, {"accepted": True, "id": goal.id})

    def _on_stop(self, query: zenoh.Query) -> None:
        with query:
            try:
                self._port.submit_stop()
                mode = self._port.mode
            except SkindError as exc:  # refused on purpose (the command queue is full)
                log.warning("stop refused: %s", exc)
                self._reply_err(query, {"stopped": False, "error": str(exc)})
            except Exception as exc:
                log.exception("stop request failed")
                self._reply_err(query, {"stopped": False, "error": f"internal error: {exc!r}"})
            else:
                log.info("stop requested (mode %s)", mode)
                self._reply(query, self.keys.stop, {"stopped": True, "mode": mode})

    def _on_recover(self, query: zenoh.Query) -> None:
        if not self._recover_lock.acquire(blocking=False):
            with query:
                self._reply_err(query, {"error": "recovery already in progress"})
            return
        try:
            worker = threading.Thread(
                target=self._recover_worker, args=(query,), name="skind-recover", daemon=True
            )
            self._recover_thread = worker
            worker.start()
        except BaseException as exc:
            self._recover_lock.release()
            with query:
                self._reply_err(query, {"error": f"internal error: {exc!r}"})
            raise

    def _recover_worker(self, query: zenoh.Query) -> None:
        with query:
            try:
                ok, doc = self._run_recover()
            finally:
                # Released before replying: a client that gets the answer may recover again.
                self._recover_lock.release()
            if ok:
                self._reply(query, self.keys.recover, doc)
            else:
                self._reply_err(query, doc)

    def _run_recover(self) -> tuple[bool, dict[str, Any]]:
        try:
            mode = self._port.recover()
        except Exception as exc:
            if isinstance(exc, SkindError):
                error = str(exc)
                log.warning("recovery refused: %s", error)
            else:
                error = f"internal error: {exc!r}"
                log.exception("recovery failed")
            doc: dict[str, Any] = {"error": error}
            try:
                doc["mode"] = self._port.mode
            except Exception:  # the error text matters more than the mode
                log.exception("port.mode failed")
            return False, doc
        log.info("recovered: mode %s", mode)
        return True, {"mode": mode}
