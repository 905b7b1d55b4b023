"""skind's Zenoh interface: state, points and diagnostics out; goal, stop and recover in.

This module implements ``shared/spec/zenoh-api.md`` (version 1) on the daemon side. Keys, all
under ``<prefix>/<robot>/``, and who serves them:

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
snapshot if it has not published it yet, serialises it and puts it. Waking that thread from the
loop instead (``Event.set``) was measured at 10-20 µs per call on the loop thread against about
1 µs for the store (``benchmarks/telemetry.py``); the price of polling is at most half a state
period of extra latency. When the thread falls behind, the newest sample wins and the
overwritten ones are counted (``dropped_states``, ``dropped_points``).

Queryable callbacks run in Zenoh's threads and only parse, call the non-blocking
:class:`DaemonPort` methods and reply; a recovery, which may block for seconds, runs on its own
worker thread that replies when it is done (a Zenoh :class:`zenoh.Query` stays answerable
until it is dropped).

Non-finite numbers. JSON has no NaN. A non-finite ``min_distance`` is published as ``null``
(the spec allows null, meaning nothing is perceived). Any other non-finite field makes the whole
sample invalid: it is not published, ``invalid_states`` is counted and a warning logged (at
most every few seconds). Non-finite obstacle points are left out of ``points``.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import zenoh
from numpy.typing import NDArray

from skind.api.client import zenoh_error_text
from skind.api.goals import Goal, parse_goal
from skind.config import IkConfig, Workspace, ZenohConfig
from skind.errors import ConfigError, GoalError, SkindError

__all__ = [
    "DaemonPort",
    "Keys",
    "ZenohInterface",
    "build_zenoh_config",
    "jsonable",
    "points_payload",
    "state_payload",
]

log = logging.getLogger(__name__)

JSON_ENCODING = zenoh.Encoding.APPLICATION_JSON
#: how long :meth:`ZenohInterface.close` waits for a running recovery to reply (s).
RECOVER_JOIN_TIMEOUT = 10.0
#: publish durations kept for the diagnostics' percentiles.
TIMING_WINDOW = 1024
#: least interval between two warnings of the same kind from the telemetry thread (s).
WARN_INTERVAL = 5.0

_StateSnap = tuple[Any, ...]
_PointsSnap = tuple[float, NDArray[np.float64], NDArray[np.int64]]


class DaemonPort(Protocol):
    """What the interface needs from the daemon; no method is called from the loop thread.

    ``mode``, ``submit_goal`` and ``submit_stop`` run in Zenoh callback threads and must be
    thread-safe and must not block (queue the request for the loop thread). ``recover`` runs
    on the interface's recovery worker thread, one call at a time, and may block.
    ``diagnostics`` runs on the telemetry thread once per diagnostics period.
    """

    @property
    def mode(self) -> str:
        """The current mode: idle, moving, reached, stopping, stopped or fault."""
        ...

    def submit_goal(self, goal: Goal) -> None:
        """Hand a validated goal to the loop; raise GoalError if refused (e.g. in ``fault``).

        The port alone decides whether the daemon's state allows a goal: the interface does
        not check ``mode`` itself, so there is no window between a check and the submission.
        """
        ...

    def submit_stop(self) -> None:
        """Ask the loop for a controlled stop and hold."""
        ...

    def recover(self) -> str:
        """Clear a fault once its cause is gone (blocking); return the resulting mode.

        Raises:
            SkindError: why the fault cannot be cleared; the text goes to the client.

        """
        ...

    def diagnostics(self) -> dict[str, Any]:
        """Loop timing, CAN counters by drop reason, stale sensors, faults (JSON-able)."""
        ...


@dataclass(frozen=True)
class Keys:
    """The key expressions of one robot's interface."""

    state: str
    points: str
    diagnostics: str
    goal: str
    stop: str
    recover: str
    alive: str

    @classmethod
    def for_robot(cls, prefix: str, robot: str) -> Keys:
        """Build the keys ``<prefix>/<robot>/<name>``.

        Raises:
            ConfigError: the prefix or robot name does not give valid Zenoh key expressions.

        """
        base = f"{prefix}/{robot}"
        try:
            zenoh.KeyExpr(base)
        except zenoh.ZError as exc:
            raise ConfigError(
                None, "zenoh.prefix", f"{base!r} is not a valid Zenoh key expression: {exc}"
            ) from None
        return cls(
            state=f"{base}/state",
            points=f"{base}/points",
            diagnostics=f"{base}/diagnostics",
            goal=f"{base}/goal",
            stop=f"{base}/stop",
            recover=f"{base}/recover",
            alive=f"{base}/alive",
        )


def build_zenoh_config(cfg: ZenohConfig) -> zenoh.Config:
    """Build the Zenoh session configuration of the daemon.

    Starts from ``cfg.config_file`` when given, then sets ``mode`` and
    ``scouting/multicast/enabled``, and ``listen/endpoints`` / ``connect/endpoints`` when they
    are non-empty. Without a config file, empty endpoint lists are set too, so an empty
    ``listen`` means "do not listen" rather than Zenoh's default of every interface; with a
    file, an empty list leaves the file's endpoints in place.

    Raises:
        ConfigError: the file cannot be read or a value is refused by Zenoh.

    """
    if cfg.config_file:
        try:
            conf = zenoh.Config.from_file(cfg.config_file)
        except zenoh.ZError as exc:
            raise ConfigError(
                cfg.config_file, "zenoh.config_file", f"not a usable Zenoh configuration: {exc}"
            ) from None
    else:
        conf = zenoh.Config()
    settings: list[tuple[str, str, Any]] = [
        ("zenoh.mode", "mode", cfg.mode),
        ("zenoh.multicast_scouting", "scouting/multicast/enabled", cfg.multicast_scouting),
    ]
    if cfg.listen or not cfg.config_file:
        settings.append(("zenoh.listen", "listen/endpoints", list(cfg.listen)))
    if cfg.connect or not cfg.config_file:
        settings.append(("zenoh.connect", "connect/endpoints", list(cfg.connect)))
    for name, key, value in settings:
        try:
            conf.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            problem = f"refused by Zenoh ({value!r}): {exc}"
            raise ConfigError(cfg.config_file, name, problem) from None
    return conf


def _snap(values: Any) -> Any:
    """Snapshot a vector: arrays are copied, tuples kept, other sequences made tuples."""
    if isinstance(values, np.ndarray):
        return values.copy()
    if isinstance(values, tuple):
        return values
    return tuple(values)


def _floats(values: Any, n: int, name: str) -> list[float]:
    out: list[float] = (
        np.asarray(values, dtype=np.float64).tolist()
        if isinstance(values, np.ndarray)
        else [float(v) for v in values]
    )
    if len(out) != n:
        raise ValueError(f"{name}: expected {n} values, got {len(out)}")
    return out


def state_payload(snap: _StateSnap) -> bytes:
    """Serialise a snapshot taken by :meth:`ZenohInterface.offer_state` to the state JSON.

    Raises:
        ValueError: a field other than ``min_distance`` is not finite, or a vector has the
            wrong length.

    """
    t, seq, mode, q, dq, ee_position, ee_orientation, goal_id, min_distance, stale, fault = snap[
        :11
    ]
    stop_cause = snap[11] if len(snap) > 11 else None
    if min_distance is not None:
        min_distance = float(min_distance)
        if not math.isfinite(min_distance):
            min_distance = None
    doc = {
        "t": float(t),
        "seq": int(seq),
        "mode": mode if isinstance(mode, str) else str(mode),
        "q": _floats(q, 7, "q"),
        "dq": _floats(dq, 7, "dq"),
        "ee_position": _floats(ee_position, 3, "ee_position"),
        "ee_orientation": _floats(ee_orientation, 4, "ee_orientation"),
        "goal_id": goal_id if goal_id is None or isinstance(goal_id, str) else str(goal_id),
        "min_distance": min_distance,
        "stale_sensors": int(stale),
        "fault": fault if fault is None or isinstance(fault, str) else str(fault),
        "stop_cause": stop_cause if stop_cause is None else str(stop_cause),
    }
    try:
        return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode()
    except ValueError:
        bad = [k for k, v in doc.items() if not _all_finite(v)]
        raise ValueError(f"non-finite value in {', '.join(bad)}") from None


def _all_finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list):
        return all(_all_finite(v) for v in value)
    return True


def points_payload(snap: _PointsSnap) -> tuple[bytes, int]:
    """Serialise a points snapshot; return the JSON and how many non-finite rows were left out.

    Raises:
        ValueError: the arrays do not have the shapes (n, 3) and (n,), or ``t`` is not finite.

    """
    t, points, sensor_ids = snap
    if points.ndim != 2 or points.shape[1] != 3 or sensor_ids.shape != (points.shape[0],):
        raise ValueError(
            f"points must be (n, 3) with sensor_ids (n,), got {points.shape} and {sensor_ids.shape}"
        )
    if not math.isfinite(t):
        raise ValueError(f"t = {t} is not finite")
    finite = np.isfinite(points).all(axis=1)
    n_bad = int(points.shape[0] - np.count_nonzero(finite))
    if n_bad:
        points, sensor_ids = points[finite], sensor_ids[finite]
    doc = {"t": float(t), "points": points.tolist(), "sensor_ids": sensor_ids.tolist()}
    return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode(), n_bad


def jsonable(value: Any) -> Any:
    """``value`` made JSON-safe: numpy to Python, non-finite floats to None, unknowns to str."""
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray | np.generic):
        return jsonable(value.tolist())
    return str(value)


def _percentiles_us(samples_ns: Sequence[int]) -> dict[str, float | None]:
    if not samples_ns:
        return {"p50": None, "p99": None, "max": None}
    arr = np.asarray(samples_ns, dtype=np.float64) / 1e3
    p50, p99 = np.percentile(arr, [50.0, 99.0])
    return {"p50": round(float(p50), 1), "p99": round(float(p99), 1), "max": float(arr.max())}


def _payload_bytes(query: zenoh.Query) -> bytes:
    payload = query.payload
    return b"" if payload is None else payload.to_bytes()


def _dumps(doc: dict[str, Any]) -> bytes:
    return json.dumps(jsonable(doc), allow_nan=False).encode()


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
        self._state: _StateSnap | None = None
        self._points: _PointsSnap | None = None
        self._state_taken: _StateSnap | None = None
        self._points_taken: _PointsSnap | None = None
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
        """Withdraw the token, stop the threads and close the session; safe to call twice.

        A running recovery is given up to ``RECOVER_JOIN_TIMEOUT`` seconds to send its reply.
        """
        if self._closed:
            return
        self._closed = True
        if self._token is not None:
            self._undeclare(self._token)
            self._token = None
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
        q: Sequence[float],
        dq: Sequence[float],
        ee_position: Sequence[float],
        ee_orientation: Sequence[float],
        goal_id: str | None,
        min_distance: float | None,
        stale_sensors: int,
        fault: str | None,
        stop_cause: str | None = None,
    ) -> None:
        """Stash the newest state for the telemetry thread; about 1 µs, never blocks.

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
            t, seq, mode, _snap(q), _snap(dq), _snap(ee_position), _snap(ee_orientation),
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
            now = time.monotonic()
            if now >= next_diag:
                self._publish_diagnostics()
                next_diag += period
                if next_diag <= now:
                    next_diag = now + period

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

    def _publish_state(self, snap: _StateSnap) -> None:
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

    def _publish_points(self, snap: _PointsSnap) -> None:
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
        self._put(self._pub_diag, _dumps(doc))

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
            query.reply(key, _dumps(doc), encoding=JSON_ENCODING)
        except zenoh.ZError as exc:
            log.debug("reply on %s failed: %s", key, exc)

    @staticmethod
    def _reply_err(query: zenoh.Query, doc: dict[str, Any]) -> None:
        try:
            query.reply_err(_dumps(doc), encoding=JSON_ENCODING)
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
