"""Client helpers for skind's Zenoh interface, used by the ``skind`` CLI and the tests.

Each helper speaks only the wire contract of ``shared/spec/zenoh-api.md``: it sends JSON with
encoding ``application/json`` and decodes JSON replies. Errors are skind errors, so the CLI
prints them as one line:

- :class:`NoDaemonError` (also a ``TimeoutError``): nothing answered, or the endpoint cannot
  be reached;
- :class:`~skind.errors.GoalError`: the daemon refused a goal (the message is its error text);
- :class:`DaemonError`: the daemon sent an error reply to stop or recover;
- :class:`StateTimeoutError` (also a ``TimeoutError``): states arrived, none matched in time.
"""

from __future__ import annotations

import json
import queue
import re
import time
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from skind.errors import GoalError, SkindError

__all__ = [
    "DEFAULT_ENDPOINT",
    "DaemonError",
    "NoDaemonError",
    "StateTimeoutError",
    "open_client_session",
    "query_json",
    "send_goal",
    "send_recover",
    "send_stop",
    "wait_for_daemon",
    "wait_for_state",
    "zenoh_error_text",
]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
JSON_ENCODING = zenoh.Encoding.APPLICATION_JSON


class NoDaemonError(SkindError, TimeoutError):
    """No skind daemon answered (or the endpoint could not be reached)."""


class DaemonError(SkindError):
    """The daemon answered with an error reply.

    Attributes:
        reply: the decoded error reply (``{"error": ...}`` and possibly more fields).

    """

    def __init__(self, message: str, reply: dict[str, Any]) -> None:
        super().__init__(message)
        self.reply = reply


class StateTimeoutError(SkindError, TimeoutError):
    """States arrived but none satisfied the condition in time.

    Attributes:
        last: the last state received.

    """

    def __init__(self, message: str, last: dict[str, Any]) -> None:
        super().__init__(message)
        self.last = last


def zenoh_error_text(exc: BaseException) -> str:
    """Return Zenoh's error message without the Rust source location it ends with."""
    return re.sub(r"\s+at \S+\.rs:\d+\.?\s*$", "", str(exc))


def open_client_session(endpoint: str = DEFAULT_ENDPOINT, mode: str = "client") -> zenoh.Session:
    """Open a Zenoh session that connects to ``endpoint`` with multicast scouting off.

    Args:
        endpoint: the daemon's (or a router's) locator, e.g. ``tcp/127.0.0.1:7447``.
        mode: ``client`` (fails at once if the endpoint is unreachable) or ``peer``.

    Returns:
        The open session; close it (or use it as a context manager).

    Raises:
        NoDaemonError: the endpoint cannot be reached (client mode).
        SkindError: Zenoh refused the configuration.

    """
    conf = zenoh.Config()
    try:
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("listen/endpoints", "[]")
        conf.insert_json5("scouting/multicast/enabled", "false")
    except zenoh.ZError as exc:
        raise SkindError(
            f"bad Zenoh client settings (mode {mode!r}, {endpoint!r}): {exc}"
        ) from None
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise NoDaemonError(
            f"cannot connect to {endpoint} (is skind running and listening there?): "
            f"{zenoh_error_text(exc)}"
        ) from None


def wait_for_daemon(
    endpoint: str,
    prefix: str,
    robot: str,
    timeout: float,
    on_wait: Callable[[], None] | None = None,
    poll: float = 0.25,
) -> zenoh.Session:
    """Open a client session once the daemon's liveliness token (``<prefix>/<robot>/alive``) is up.

    The daemon declares the token only when its loop runs and its skin has reported, so a goal
    sent right after this returns is taken. Until then (a first start compiles the numba kernels
    for tens of seconds) the endpoint may refuse connections or answer without the token: both
    are retried every ``poll`` seconds.

    Args:
        endpoint: the daemon's locator, e.g. ``tcp/127.0.0.1:7447``.
        prefix: the daemon's key prefix (``zenoh.prefix``).
        robot: the robot's name (``robot.name``).
        timeout: how long to wait (s).
        on_wait: called once, when the first attempt finds no daemon (e.g. to print a line).
        poll: interval between attempts (s).

    Returns:
        The open session; close it (or use it as a context manager).

    Raises:
        NoDaemonError: no token appeared within ``timeout``.
    """
    key = f"{prefix}/{robot}/alive"
    deadline = time.monotonic() + timeout
    waited = False
    last = "nothing answered"
    while True:
        try:
            session = open_client_session(endpoint)
        except NoDaemonError as exc:
            last = str(exc)
        else:
            try:
                replies = session.liveliness().get(key, timeout=max(poll, 0.1))
                if any(r.ok is not None for r in replies):
                    return session
                last = f"{endpoint} answers, but no {key} token is declared"
            except zenoh.ZError as exc:
                last = zenoh_error_text(exc)
            session.close()
        if time.monotonic() >= deadline:
            raise NoDaemonError(f"no skind daemon became ready within {timeout:g} s: {last}")
        if not waited and on_wait is not None:
            on_wait()
        waited = True
        time.sleep(poll)


def _endpoint_hint(session: zenoh.Session) -> str:
    try:
        links = session.info.links()
    except (zenoh.ZError, AttributeError):
        return "unknown endpoint"
    peers = sorted({link.dst for link in links})
    return ", ".join(peers) if peers else "no connection"


def _decode(payload: bytes, key: str) -> dict[str, Any]:
    try:
        doc = json.loads(payload)
    except (ValueError, RecursionError) as exc:
        raise SkindError(f"reply on {key} is not JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise SkindError(f"reply on {key} is not a JSON object: {doc!r}")
    return doc


def query_json(
    session: zenoh.Session, key: str, payload: dict[str, Any] | bytes | None, timeout: float
) -> tuple[bool, dict[str, Any]]:
    """Send a query to ``key`` and return the first reply as ``(ok, decoded JSON)``.

    Args:
        session: an open session.
        key: the queryable's key, e.g. ``skind/panda/goal``.
        payload: a JSON-able mapping, raw bytes sent as they are, or None for no payload.
        timeout: seconds to wait for a reply.

    Returns:
        ``(True, reply)`` for an ordinary reply, ``(False, reply)`` for an error reply.

    Raises:
        NoDaemonError: no reply within ``timeout``.
        SkindError: the reply is not a JSON object.

    """
    kwargs: dict[str, Any] = {}
    if payload is not None:
        body = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
        kwargs = {"payload": body, "encoding": JSON_ENCODING}
    replies = session.get(key, timeout=timeout, **kwargs)
    for reply in replies:
        if reply.ok is not None:
            return True, _decode(reply.ok.payload.to_bytes(), key)
        if reply.err is not None:
            return False, _decode(reply.err.payload.to_bytes(), key)
    raise NoDaemonError(
        f"no skind daemon answered on {key} within {timeout:g} s "
        f"(is it running? endpoint {_endpoint_hint(session)})"
    )


def send_goal(
    session: zenoh.Session,
    prefix: str,
    robot: str,
    position: Sequence[float],
    orientation: Sequence[float] | None = None,
    max_speed: float | None = None,
    goal_id: str | None = None,
    timeout: float = 5.0,
) -> dict[str, Any]:
    """Send a goal; return the acceptance reply ``{"accepted": true, "id": ...}``.

    Args:
        session: an open session.
        prefix: the key prefix (default ``skind``).
        robot: the robot name (default ``panda``).
        position: target end-effector position [x, y, z] (m, base frame).
        orientation: target quaternion [x, y, z, w], or None for a position-only goal.
        max_speed: end-effector speed limit (m/s); None for the daemon's default.
        goal_id: the goal's id; None lets the daemon generate one.
        timeout: seconds to wait for the reply.

    Raises:
        GoalError: the daemon refused the goal; the message is the daemon's error text.
        NoDaemonError: no reply within ``timeout``.

    """
    doc: dict[str, Any] = {"position": [float(v) for v in position]}
    if orientation is not None:
        doc["orientation"] = [float(v) for v in orientation]
    if max_speed is not None:
        doc["max_speed"] = float(max_speed)
    if goal_id is not None:
        doc["id"] = goal_id
    ok, reply = query_json(session, f"{prefix}/{robot}/goal", doc, timeout)
    if not ok:
        raise GoalError(str(reply.get("error", reply)))
    return reply


def _command(session: zenoh.Session, key: str, what: str, timeout: float) -> dict[str, Any]:
    ok, reply = query_json(session, key, b"{}", timeout)
    if not ok:
        raise DaemonError(f"{what} refused: {reply.get('error', reply)}", reply)
    return reply


def send_stop(
    session: zenoh.Session, prefix: str, robot: str, timeout: float = 5.0
) -> dict[str, Any]:
    """Ask for a controlled stop; return the reply ``{"stopped": true, "mode": ...}``.

    Raises:
        DaemonError: the daemon sent an error reply.
        NoDaemonError: no reply within ``timeout``.

    """
    return _command(session, f"{prefix}/{robot}/stop", "stop", timeout)


def send_recover(
    session: zenoh.Session, prefix: str, robot: str, timeout: float = 30.0
) -> dict[str, Any]:
    """Ask the daemon to clear a fault; return the reply ``{"mode": ...}``.

    Recovery may take seconds (the arm's error recovery), hence the longer default timeout.

    Raises:
        DaemonError: the fault cannot be cleared (the reply says why), or a recovery is
            already running.
        NoDaemonError: no reply within ``timeout``.

    """
    return _command(session, f"{prefix}/{robot}/recover", "recovery", timeout)


def wait_for_state(
    session: zenoh.Session,
    prefix: str,
    robot: str,
    predicate: Callable[[dict[str, Any]], bool],
    timeout: float,
) -> dict[str, Any]:
    """Wait for the first state sample for which ``predicate`` is true and return it.

    Args:
        session: an open session.
        prefix: the key prefix.
        robot: the robot name.
        predicate: called with each decoded state in the caller's thread.
        timeout: seconds to wait in total.

    Raises:
        NoDaemonError: no state arrived at all within ``timeout``.
        StateTimeoutError: states arrived, but none satisfied ``predicate`` in time.

    """
    key = f"{prefix}/{robot}/state"
    inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    deadline = time.monotonic() + timeout
    last: dict[str, Any] | None = None
    # The callback only hands the bytes over; decoding happens here, off Zenoh's threads.
    with session.declare_subscriber(key, lambda s: inbox.put(s.payload.to_bytes())):
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                break
            try:
                raw = inbox.get(timeout=remaining)
            except queue.Empty:
                break
            try:
                state = json.loads(raw)
            except ValueError:
                continue
            if not isinstance(state, dict):
                continue
            last = state
            if predicate(state):
                return state
    if last is None:
        raise NoDaemonError(
            f"no state on {key} within {timeout:g} s "
            f"(is skind running? endpoint {_endpoint_hint(session)})"
        )
    raise StateTimeoutError(
        f"no matching state on {key} within {timeout:g} s (last mode {last.get('mode')!r}, "
        f"goal_id {last.get('goal_id')!r}, fault {last.get('fault')!r})",
        last,
    )
