#!/usr/bin/env python3
"""A Zenoh client of skind written only from ``shared/spec/zenoh-api.md`` (version 1).

It does not import skind: it checks the wire contract the way any third-party client sees it.

Run against a daemon (``skind run``) listening on the default endpoint::

    python tests/clients/spec_client.py [--endpoint tcp/127.0.0.1:7447] [--robot panda]

Steps: find the liveliness token; read state samples and check their fields and types; send a
goal (by default 5 cm from the current end-effector position, or ``--goal X Y Z``) and wait for
mode ``reached`` with the end effector within ``--tolerance`` (1 cm) of it; send malformed
goals and expect error replies that change nothing; send stop; read one diagnostics sample.
Prints one JSON summary on stdout. Exit status: 0 when every check passed, 1 when one failed,
2 when the endpoint cannot be reached.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import time
import uuid
from collections.abc import Callable
from typing import Any

import zenoh

MODES = ("idle", "moving", "reached", "stopping", "stopped", "fault")
JSON = zenoh.Encoding.APPLICATION_JSON


class Checks:
    """The list of checks made, each with its outcome and a detail."""

    def __init__(self) -> None:
        self.items: list[dict[str, Any]] = []

    def add(self, name: str, ok: bool, detail: Any = None) -> bool:
        self.items.append({"name": name, "ok": bool(ok), "detail": detail})
        return bool(ok)

    @property
    def ok(self) -> bool:
        return bool(self.items) and all(c["ok"] for c in self.items)


def is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def is_vector(v: Any, n: int) -> bool:
    return isinstance(v, list) and len(v) == n and all(is_number(x) for x in v)


def state_problems(s: Any) -> list[str]:
    """What in a state sample departs from the spec (empty when it conforms)."""
    if not isinstance(s, dict):
        return [f"not a JSON object: {s!r}"]
    out = []
    checks: dict[str, Callable[[Any], bool]] = {
        "t": is_number,
        "seq": lambda v: isinstance(v, int) and not isinstance(v, bool),
        "mode": lambda v: v in MODES,
        "q": lambda v: is_vector(v, 7),
        "dq": lambda v: is_vector(v, 7),
        "ee_position": lambda v: is_vector(v, 3),
        "ee_orientation": lambda v: is_vector(v, 4),
        "goal_id": lambda v: v is None or isinstance(v, str),
        "min_distance": lambda v: v is None or is_number(v),
        "stale_sensors": lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
        "fault": lambda v: v is None or isinstance(v, str),
    }
    for key, check in checks.items():
        if key not in s:
            out.append(f"{key}: missing")
        elif not check(s[key]):
            out.append(f"{key}: bad value {s[key]!r}")
    if not out and abs(math.hypot(*s["ee_orientation"]) - 1.0) > 1e-3:
        out.append(f"ee_orientation: not a unit quaternion {s['ee_orientation']}")
    return out


class Client:
    """One session plus state and diagnostics inboxes."""

    def __init__(self, endpoint: str, prefix: str, robot: str) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.base = f"{prefix}/{robot}"
        self.states: queue.SimpleQueue[tuple[bytes, str]] = queue.SimpleQueue()
        self.diags: queue.SimpleQueue[tuple[bytes, str]] = queue.SimpleQueue()
        self.subs = [
            self.session.declare_subscriber(f"{self.base}/state", self._inbox(self.states)),
            self.session.declare_subscriber(f"{self.base}/diagnostics", self._inbox(self.diags)),
        ]
        self.bad_states: list[str] = []
        self.states_seen = 0

    @staticmethod
    def _inbox(q: queue.SimpleQueue[tuple[bytes, str]]) -> Any:
        return lambda sample: q.put((sample.payload.to_bytes(), str(sample.encoding)))

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()

    def next_state(self, timeout: float) -> dict[str, Any] | None:
        """The next state sample (checked against the spec), or None on timeout."""
        try:
            raw, encoding = self.states.get(timeout=timeout)
        except queue.Empty:
            return None
        self.states_seen += 1
        try:
            s = json.loads(raw)
        except ValueError as exc:
            self.bad_states.append(f"not JSON: {exc}")
            return None
        problems = state_problems(s)
        if encoding != "application/json":
            problems.append(f"encoding {encoding}")
        if problems and len(self.bad_states) < 10:
            self.bad_states.append("; ".join(problems))
        return s if isinstance(s, dict) else None

    def fresh_state(self, timeout: float) -> dict[str, Any] | None:
        """A state published after this call (older queued samples are skipped)."""
        while True:
            try:
                self.states.get_nowait()
            except queue.Empty:
                break
        return self.next_state(timeout)

    def wait_state(self, predicate: Any, timeout: float) -> dict[str, Any] | None:
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            s = self.next_state(remaining)
            if s is not None and predicate(s):
                return s
        return None

    def query(self, name: str, payload: bytes, timeout: float = 5.0) -> dict[str, Any]:
        """Send a query; return {"kind": "ok"|"err"|"none", "body", "encoding"}."""
        for reply in self.session.get(
            f"{self.base}/{name}", payload=payload, encoding=JSON, timeout=timeout
        ):
            sample = reply.ok if reply.ok is not None else reply.err
            if sample is None:
                continue
            kind = "ok" if reply.ok is not None else "err"
            try:
                body = json.loads(sample.payload.to_bytes())
            except ValueError:
                body = sample.payload.to_bytes().decode("utf-8", "replace")
            return {"kind": kind, "body": body, "encoding": str(sample.encoding)}
        return {"kind": "none", "body": None, "encoding": None}


def run(args: argparse.Namespace, c: Client, checks: Checks, summary: dict[str, Any]) -> None:
    base = c.base
    # The daemon may still be starting: query its token until it appears. (Not via a liveliness
    # subscriber with history: with zenoh 1.x a liveliness get issued right after one received
    # its history sometimes comes back empty.)
    deadline = time.monotonic() + args.startup_timeout
    while True:
        replies = c.session.liveliness().get(f"{base}/alive", timeout=3.0)
        alive = [r.ok for r in replies if r.ok]
        if alive or time.monotonic() >= deadline:
            break
        time.sleep(0.2)
    checks.add("liveliness token present", bool(alive), f"{base}/alive")

    state = c.next_state(args.startup_timeout)
    if not checks.add("state published", state is not None, f"{base}/state"):
        return
    assert state is not None
    if state.get("mode") == "fault":
        rec = c.query("recover", b"{}", timeout=30.0)
        checks.add("recover from initial fault", rec["kind"] == "ok", rec)
        state = c.wait_state(lambda s: s.get("mode") != "fault", 5.0) or state

    if args.goal is not None:
        target = [float(v) for v in args.goal]
    else:
        target = [p + d for p, d in zip(state["ee_position"], args.offset, strict=True)]
    goal_id = f"spec-client-{uuid.uuid4().hex[:8]}"
    summary["goal"] = {"id": goal_id, "position": target}
    reply = c.query("goal", json.dumps({"id": goal_id, "position": target}).encode())
    accepted = (
        reply["kind"] == "ok"
        and reply["encoding"] == "application/json"
        and isinstance(reply["body"], dict)
        and reply["body"].get("accepted") is True
        and reply["body"].get("id") == goal_id
    )
    if not checks.add("goal accepted with its id", accepted, reply):
        return

    t0 = time.monotonic()

    def reached(s: dict[str, Any]) -> bool:
        if s.get("goal_id") != goal_id or s.get("mode") != "reached":
            return False
        return bool(math.dist(s["ee_position"], target) <= args.tolerance)

    final = c.wait_state(
        lambda s: reached(s) or (s.get("mode") == "fault" and s.get("goal_id") == goal_id),
        args.timeout,
    )
    ok = final is not None and reached(final)
    detail: dict[str, Any] = {"elapsed_s": round(time.monotonic() - t0, 3)}
    if final is not None:
        detail["mode"] = final.get("mode")
        detail["error_m"] = round(math.dist(final["ee_position"], target), 5)
        detail["fault"] = final.get("fault")
    summary["reach"] = detail
    checks.add(f"reached within {args.tolerance} m", ok, detail)

    malformed = {
        "not JSON": b"position: [0.4, 0, 0.5]",
        "missing position": json.dumps({"id": "bad-1"}).encode(),
        "non-finite number": b'{"id": "bad-2", "position": [0.4, NaN, 0.5]}',
        "number too large": b'{"id": "bad-3", "position": [0.4, 1e999, 0.5]}',
        "non-unit quaternion": json.dumps(
            {"id": "bad-4", "position": target, "orientation": [0.0, 0.0, 0.0, 1.3]}
        ).encode(),
        "outside any workspace": json.dumps({"id": "bad-5", "position": [50.0, 0.0, 0.5]}).encode(),
        "wrong type": json.dumps({"id": "bad-6", "position": "0.4 0 0.5"}).encode(),
    }
    for name, payload in malformed.items():
        r = c.query("goal", payload)
        body = r["body"]
        ok = (
            r["kind"] == "err"
            and r["encoding"] == "application/json"
            and isinstance(body, dict)
            and body.get("accepted") is False
            and isinstance(body.get("error"), str)
            and bool(body.get("error"))
        )
        checks.add(f"malformed goal refused: {name}", ok, body)

    after = c.fresh_state(3.0)
    unchanged = (
        after is not None and after.get("goal_id") == goal_id and after.get("mode") != "moving"
    )
    checks.add(
        "refused goals changed nothing",
        unchanged,
        None if after is None else {"goal_id": after.get("goal_id"), "mode": after.get("mode")},
    )

    r = c.query("stop", b"{}")
    checks.add("stop answered", r["kind"] == "ok", r["body"])
    after = c.fresh_state(3.0)
    summary["mode_after_stop"] = None if after is None else after.get("mode")
    checks.add(
        "no fault after stop",
        after is not None and after.get("mode") != "fault",
        summary["mode_after_stop"],
    )

    try:
        raw, encoding = c.diags.get(timeout=3.0)
        diag = json.loads(raw)
        checks.add(
            "diagnostics published",
            isinstance(diag, dict) and encoding == "application/json",
            sorted(diag)[:12] if isinstance(diag, dict) else diag,
        )
    except (queue.Empty, ValueError) as exc:
        checks.add("diagnostics published", False, repr(exc))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--endpoint", default="tcp/127.0.0.1:7447")
    parser.add_argument("--prefix", default="skind")
    parser.add_argument("--robot", default="panda")
    parser.add_argument("--goal", type=float, nargs=3, metavar=("X", "Y", "Z"))
    parser.add_argument(
        "--offset",
        type=float,
        nargs=3,
        default=[0.0, 0.05, -0.05],
        metavar=("DX", "DY", "DZ"),
        help="goal offset from the current end-effector position when --goal is not given (m)",
    )
    parser.add_argument("--tolerance", type=float, default=0.01, help="reach tolerance (m)")
    parser.add_argument("--timeout", type=float, default=60.0, help="time to reach (s)")
    parser.add_argument(
        "--startup-timeout",
        type=float,
        default=20.0,
        help="time for the token and the first state to appear (s)",
    )
    args = parser.parse_args(argv)

    summary: dict[str, Any] = {"endpoint": args.endpoint, "key_base": f"{args.prefix}/{args.robot}"}
    t0 = time.monotonic()
    try:
        client = Client(args.endpoint, args.prefix, args.robot)
    except zenoh.ZError as exc:
        summary.update(ok=False, error=f"cannot connect to {args.endpoint}: {exc}")
        print(json.dumps(summary))
        return 2
    checks = Checks()
    try:
        run(args, client, checks, summary)
    finally:
        checks.add("every state sample matched the spec", not client.bad_states, client.bad_states)
        summary["states_seen"] = client.states_seen
        client.close()
    summary["elapsed_s"] = round(time.monotonic() - t0, 3)
    summary["ok"] = checks.ok
    summary["failed"] = [c["name"] for c in checks.items if not c["ok"]]
    summary["checks"] = checks.items
    print(json.dumps(summary))
    return 0 if checks.ok else 1


if __name__ == "__main__":
    sys.exit(main())
