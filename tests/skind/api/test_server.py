"""ZenohInterface over a real loopback Zenoh session, driven through a fake DaemonPort.

The daemon side is a real :class:`ZenohInterface` (peer listening on tcp/127.0.0.1 at a free
port, multicast scouting off); clients use a separate client-mode session.
"""

import json
import math
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from skind.api.client import (
    DaemonError,
    NoDaemonError,
    StateTimeoutError,
    open_client_session,
    send_goal,
    send_recover,
    send_stop,
    wait_for_state,
)
from skind.api.goals import Goal
from skind.api.keys import Keys
from skind.api.payloads import state_payload
from skind.api.server import ZenohInterface
from skind.api.session import build_zenoh_config
from skind.cli import main as cli_main
from skind.config import IkConfig, Workspace, ZenohConfig
from skind.errors import ConfigError, GoalError, SkindError
from tests.support import ROOT

STATE_FIELDS: dict[str, type | tuple[type, ...]] = {
    "t": float,
    "seq": int,
    "mode": str,
    "q": list,
    "dq": list,
    "ee_position": list,
    "ee_orientation": list,
    "goal_id": (str, type(None)),
    "min_distance": (float, type(None)),
    "stale_sensors": int,
    "fault": (str, type(None)),
    # skind's addition (the spec allows added fields): why a protective stop holds
    "stop_cause": (str, type(None)),
}
Q = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
EE = (0.307, 0.0, 0.59)
EE_Q = (1.0, 0.0, 0.0, 0.0)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class FakePort:
    """Records what the interface asks of the daemon."""

    def __init__(self) -> None:
        self.mode = "idle"
        self.goals: list[Goal] = []
        self.stops = 0
        self.recover_threads: list[str] = []
        self.recover_started = threading.Event()
        self.recover_release = threading.Event()
        self.recover_error: str | None = None
        self.goal_exception: Exception | None = None
        self.lock = threading.Lock()

    def submit_goal(self, goal: Goal) -> None:
        if self.goal_exception is not None:
            raise self.goal_exception
        if self.mode == "fault":
            raise GoalError("daemon in fault: reflex (clear it with recover)")
        with self.lock:
            self.goals.append(goal)

    def submit_stop(self) -> None:
        self.stops += 1

    def recover(self) -> str:
        self.recover_threads.append(threading.current_thread().name)
        self.recover_started.set()
        self.recover_release.wait(0.2)  # a recovery that takes 0.2 s (less if released)
        if self.recover_error is not None:
            raise SkindError(self.recover_error)
        self.mode = "idle"
        return self.mode

    def diagnostics(self) -> dict[str, Any]:
        return {"loop": {"overruns": np.int64(3), "jitter_us": float("nan")}, "stale": [1, 2]}


@pytest.fixture(scope="module")
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture(scope="module")
def zcfg(endpoint: str) -> ZenohConfig:
    return ZenohConfig(listen=(endpoint,), state_rate_hz=100.0, diagnostics_rate_hz=10.0)


@pytest.fixture(scope="module")
def server(zcfg: ZenohConfig) -> Iterator[tuple[ZenohInterface, FakePort]]:
    port = FakePort()
    iface = ZenohInterface(zcfg, "panda", port, Workspace(), IkConfig())
    iface.open()
    yield iface, port
    iface.close()


@pytest.fixture
def port(server: tuple[ZenohInterface, FakePort]) -> FakePort:
    """The module server's port, reset before each test."""
    fresh = FakePort()
    server[1].__dict__.update(fresh.__dict__)
    return server[1]


@pytest.fixture
def iface(server: tuple[ZenohInterface, FakePort], port: FakePort) -> ZenohInterface:
    return server[0]


@pytest.fixture(scope="module")
def client(server: object, endpoint: str) -> Iterator[zenoh.Session]:
    session = open_client_session(endpoint)
    yield session
    session.close()


def get_one(session: zenoh.Session, key: str, payload: bytes | None) -> zenoh.Reply:
    kwargs: dict[str, Any] = {} if payload is None else {"payload": payload}
    replies: list[zenoh.Reply] = list(session.get(key, timeout=5.0, **kwargs))
    assert len(replies) == 1, replies
    return replies[0]


def ok_json(reply: zenoh.Reply) -> Any:
    assert reply.ok is not None, reply.err and reply.err.payload.to_bytes()
    assert str(reply.ok.encoding) == "application/json"
    return json.loads(reply.ok.payload.to_bytes())


def err_json(reply: zenoh.Reply) -> Any:
    assert reply.err is not None, reply.ok and reply.ok.payload.to_bytes()
    assert str(reply.err.encoding) == "application/json"
    return json.loads(reply.err.payload.to_bytes())


class Collector:
    """A subscriber that keeps decoded samples and signals when one matches."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.samples: list[tuple[Any, str]] = []
        self.matched = threading.Event()
        self.want: Any = lambda _doc: False
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        doc = json.loads(sample.payload.to_bytes())
        self.samples.append((doc, str(sample.encoding)))
        if self.want(doc):
            self.matched.set()

    def wait(self, want: Any, timeout: float = 5.0) -> bool:
        self.matched.clear()
        self.want = want
        if any(want(doc) for doc, _ in list(self.samples)):
            return True
        return self.matched.wait(timeout)

    def warm_up(self, send: Any, timeout: float = 5.0) -> None:
        """Repeat ``send()`` until a sample arrives: the subscription has then reached the
        publisher, so later single publications are not lost to declaration propagation."""
        deadline = time.monotonic() + timeout
        self.matched.clear()
        self.want = lambda _doc: True
        while not self.samples:
            assert time.monotonic() < deadline, "subscription never became active"
            send()
            self.matched.wait(0.02)
        self.samples.clear()

    def close(self) -> None:
        self.sub.undeclare()


@pytest.fixture
def collect(client: zenoh.Session) -> Iterator[Any]:
    made: list[Collector] = []

    def make(key: str) -> Collector:
        c = Collector(client, key)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


def offer(iface: ZenohInterface, seq: int, **over: Any) -> None:
    args: dict[str, Any] = {
        "t": seq * 0.01,
        "seq": seq,
        "mode": "moving",
        "q": Q,
        "dq": (0.0,) * 7,
        "ee_position": EE,
        "ee_orientation": EE_Q,
        "goal_id": "g1",
        "min_distance": 0.12,
        "stale_sensors": 0,
        "fault": None,
    }
    args.update(over)
    iface.offer_state(**args)


# ----------------------------------------------------------------------------------- goals


def test_goal_accepted_with_its_id(client: zenoh.Session, port: FakePort) -> None:
    doc = {"id": "g-42", "position": [0.4, 0.1, 0.5], "max_speed": 9.0, "future_field": 1}
    body = ok_json(get_one(client, "skind/panda/goal", json.dumps(doc).encode()))
    assert body == {"accepted": True, "id": "g-42"}
    assert len(port.goals) == 1
    goal = port.goals[0]
    assert goal.id == "g-42" and goal.position == (0.4, 0.1, 0.5)
    assert goal.max_speed == IkConfig().max_speed  # capped


def test_goal_without_id_gets_the_generated_one(client: zenoh.Session, port: FakePort) -> None:
    reply = send_goal(client, "skind", "panda", [0.4, 0.0, 0.5], orientation=[0, 0, 0, 1])
    assert reply["accepted"] is True
    assert reply["id"] == port.goals[0].id and len(reply["id"]) == 32
    assert port.goals[0].orientation == (0.0, 0.0, 0.0, 1.0)


@pytest.mark.parametrize(
    ("payload", "error"),
    [
        (None, "not JSON: empty payload"),
        (b"{nope", "not JSON: Expecting property name enclosed in double quotes"),
        (b"{}", "position: field required"),
        (b'{"position": [0.4, NaN, 0.5]}', "position[1]: must be finite"),
        (b'{"position": [0.4, 0.0, 1e999]}', "position[2]: must be finite"),
        (b'{"position": [0.4, 0.0, 0.5], "orientation": [0, 0, 0, 1.3]}',
         "orientation: not a unit quaternion (norm 1.3"),
        (b'{"position": [2.0, 0.0, 0.5]}', "position: x = 2.000 m is outside the workspace box"),
        (b'{"position": ["a", 0.0, 0.5]}', "position[0]: must be a number"),
        (b'{"position": [0.4, 0.0, 0.5], "max_speed": -1}', "max_speed: must be greater than 0"),
    ],
)  # fmt: skip
def test_malformed_goal_gets_error_reply_and_changes_nothing(
    client: zenoh.Session, port: FakePort, iface: ZenohInterface, payload: bytes | None, error: str
) -> None:
    refused_before = iface.goals_refused
    body = err_json(get_one(client, "skind/panda/goal", payload))
    assert body["accepted"] is False
    assert body["error"].startswith(error), body
    assert port.goals == []
    assert iface.goals_refused == refused_before + 1


def test_goal_refused_by_port_in_fault(client: zenoh.Session, port: FakePort) -> None:
    port.mode = "fault"
    with pytest.raises(GoalError, match=r"^daemon in fault: reflex"):
        send_goal(client, "skind", "panda", [0.4, 0.0, 0.5])
    assert port.goals == []


def test_port_crash_is_an_error_reply(client: zenoh.Session, port: FakePort) -> None:
    port.goal_exception = RuntimeError("queue full")
    body = err_json(get_one(client, "skind/panda/goal", b'{"position": [0.4, 0.0, 0.5]}'))
    assert body == {"accepted": False, "error": "internal error: RuntimeError('queue full')"}


# ------------------------------------------------------------------------ stop and recover


def test_stop(client: zenoh.Session, port: FakePort) -> None:
    port.mode = "moving"
    body = ok_json(get_one(client, "skind/panda/stop", b"anything at all"))
    assert body == {"stopped": True, "mode": "moving"}
    assert send_stop(client, "skind", "panda") == {"stopped": True, "mode": "moving"}
    assert port.stops == 2


def test_recover_replies_from_worker_and_refuses_concurrent(
    client: zenoh.Session, port: FakePort
) -> None:
    port.mode = "fault"
    first = client.get("skind/panda/recover", timeout=5.0)  # in flight, not yet answered
    assert port.recover_started.wait(5.0)
    # While the first one runs (0.2 s), a second one is refused at once.
    second = err_json(get_one(client, "skind/panda/recover", None))
    assert second == {"error": "recovery already in progress"}
    replies = list(first)
    assert len(replies) == 1
    assert ok_json(replies[0]) == {"mode": "idle"}
    assert port.recover_threads == ["skind-recover"]
    # The worker is done: the next recovery runs again.
    port.recover_release.set()
    assert send_recover(client, "skind", "panda") == {"mode": "idle"}
    assert len(port.recover_threads) == 2


def test_recover_failure_is_error_reply_with_reason(client: zenoh.Session, port: FakePort) -> None:
    port.mode = "fault"
    port.recover_error = "the reflex is still active: move the arm by hand"
    port.recover_release.set()
    with pytest.raises(DaemonError, match="reflex is still active") as info:
        send_recover(client, "skind", "panda")
    assert info.value.reply == {"error": port.recover_error, "mode": "fault"}


# ------------------------------------------------------------------------------- telemetry


def test_state_samples_have_exactly_the_spec_fields(iface: ZenohInterface, collect: Any) -> None:
    states = collect("skind/panda/state")
    states.warm_up(lambda: offer(iface, -1))
    n = 40
    start_pub, start_drop = iface.published_states, iface.dropped_states
    q = np.array(Q)
    for seq in range(n):
        # numpy arrays, as the loop has them; tuples elsewhere
        offer(iface, seq, q=q, dq=np.zeros(7), min_distance=None if seq % 2 else 0.1)
        time.sleep(0.005)  # pacing like a 200 Hz loop, not synchronisation
    assert states.wait(lambda d: d["seq"] == n - 1)
    docs = [d for d, _ in states.samples]
    assert {enc for _, enc in states.samples} == {"application/json"}
    for doc in docs:
        assert set(doc) == set(STATE_FIELDS)
        for key, kind in STATE_FIELDS.items():
            assert isinstance(doc[key], kind), (key, doc[key])
        assert len(doc["q"]) == 7 and len(doc["dq"]) == 7
        assert len(doc["ee_position"]) == 3 and len(doc["ee_orientation"]) == 4
        assert all(isinstance(v, float) for v in doc["q"] + doc["ee_position"])
    assert docs[-1]["q"] == list(Q)
    seqs = [d["seq"] for d in docs]
    assert seqs == sorted(seqs)
    # loose bounds: most states arrive; every offered one is published or counted as dropped
    assert len(docs) >= n // 4
    handled = (iface.published_states - start_pub) + (iface.dropped_states - start_drop)
    assert n <= handled <= n + 1  # + the last warm-up state if it was still pending


def test_offered_arrays_are_snapshotted(iface: ZenohInterface, collect: Any) -> None:
    states = collect("skind/panda/state")
    states.warm_up(lambda: offer(iface, -1))
    q = np.array(Q)
    offer(iface, 1000, q=q)
    q[:] = 9.0  # the loop reuses its buffer at once
    assert states.wait(lambda d: d["seq"] == 1000)
    assert next(d for d, _ in states.samples if d["seq"] == 1000)["q"] == list(Q)


def test_non_finite_state_values(iface: ZenohInterface, collect: Any) -> None:
    states = collect("skind/panda/state")
    states.warm_up(lambda: offer(iface, -1))
    offer(iface, 2000, min_distance=float("inf"))
    assert states.wait(lambda d: d["seq"] == 2000)
    invalid, dropped = iface.invalid_states, iface.dropped_states
    offer(iface, 2001, q=(float("nan"),) * 7)  # refused: q may not be null
    offer(iface, 2002, min_distance=float("nan"))
    assert states.wait(lambda d: d["seq"] == 2002)
    by_seq = {d["seq"]: d for d, _ in states.samples}
    assert by_seq[2000]["min_distance"] is None
    assert by_seq[2002]["min_distance"] is None
    assert 2001 not in by_seq
    # 2001 was either refused or overwritten by 2002 before the thread saw it
    assert (iface.invalid_states - invalid) + (iface.dropped_states - dropped) == 1


def test_state_payload_refuses_non_finite_and_bad_lengths() -> None:
    snap = (0.5, 7, "idle", Q, (0.0,) * 7, EE, EE_Q, None, float("-inf"), 2, None)
    assert json.loads(state_payload(snap))["min_distance"] is None
    with pytest.raises(ValueError, match="non-finite value in dq"):
        state_payload((*snap[:4], (float("nan"),) * 7, *snap[5:]))
    with pytest.raises(ValueError, match="non-finite value in t"):
        state_payload((float("inf"), *snap[1:]))
    with pytest.raises(ValueError, match="ee_position: expected 3 values, got 2"):
        state_payload((*snap[:5], (0.1, 0.2), *snap[6:]))


def test_points(iface: ZenohInterface, collect: Any) -> None:
    pts = collect("skind/panda/points")
    pts.warm_up(lambda: iface.offer_points(0.0, np.zeros((1, 3)), np.zeros(1, dtype=np.int64)))
    points = np.array([[0.1, 0.2, 0.3], [np.nan, 0.0, 0.0], [0.4, 0.5, 0.6]])
    ids = np.array([3, 4, 5])
    iface.offer_points(1.5, points, ids)
    points[:] = 0.0
    assert pts.wait(lambda d: d["t"] == 1.5)
    doc, enc = pts.samples[-1]
    assert enc == "application/json"
    assert doc == {"t": 1.5, "points": [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]], "sensor_ids": [3, 5]}
    iface.offer_points(1.6, np.zeros((0, 3)), np.zeros(0, dtype=np.int64))
    assert pts.wait(lambda d: d["t"] == 1.6)
    assert pts.samples[-1][0] == {"t": 1.6, "points": [], "sensor_ids": []}


def test_diagnostics_merge_port_and_interface_counters(iface: ZenohInterface, collect: Any) -> None:
    diags = collect("skind/panda/diagnostics")
    assert diags.wait(lambda d: True, timeout=3.0)  # 10 Hz in this fixture
    doc, enc = diags.samples[-1]
    assert enc == "application/json"
    assert doc["loop"] == {"overruns": 3, "jitter_us": None}
    assert doc["stale"] == [1, 2]
    zc = doc["zenoh"]
    for key in ("published_states", "dropped_states", "invalid_states", "goals_accepted"):
        assert isinstance(zc[key], int)
    assert set(zc["state_publish_us"]) == {"p50", "p99", "max"}


# ------------------------------------------------------------------------ client helpers


def test_wait_for_state_predicate_and_timeouts(
    iface: ZenohInterface, client: zenoh.Session
) -> None:
    result: queue.Queue[dict[str, Any]] = queue.Queue()
    waiter = threading.Thread(
        target=lambda: result.put(
            wait_for_state(client, "skind", "panda", lambda s: s["seq"] == 3003, 5.0)
        )
    )
    waiter.start()
    stop = threading.Event()

    def feed() -> None:
        seq = 3000
        while not stop.is_set():
            offer(iface, seq if seq < 3003 else 3003)
            seq += 1
            stop.wait(0.01)

    feeder = threading.Thread(target=feed)
    feeder.start()
    try:
        assert result.get(timeout=6.0)["seq"] == 3003
        waiter.join()
        with pytest.raises(StateTimeoutError, match="no matching state") as info:
            wait_for_state(client, "skind", "panda", lambda s: False, 0.3)
        assert info.value.last["seq"] == 3003
    finally:
        stop.set()
        feeder.join()
    with pytest.raises(NoDaemonError, match=r"^no state on skind/ghost/state within 0.2 s"):
        wait_for_state(client, "skind", "ghost", lambda s: True, 0.2)


def test_no_daemon_answers(client: zenoh.Session, endpoint: str) -> None:
    with pytest.raises(NoDaemonError) as info:
        send_goal(client, "skind", "ghost", [0.4, 0.0, 0.5], timeout=0.5)
    msg = str(info.value)
    assert msg.startswith("no skind daemon answered on skind/ghost/goal within 0.5 s")
    assert f"endpoint {endpoint}" in msg


def test_unreachable_endpoint() -> None:
    with pytest.raises(NoDaemonError, match=r"^cannot connect to tcp/127.0.0.1:\d+"):
        open_client_session(f"tcp/127.0.0.1:{free_port()}")


# ------------------------------------------------------------------------------------ CLI


def test_cli_goal_stop_recover_state(
    endpoint: str, iface: ZenohInterface, port: FakePort, capsys: pytest.CaptureFixture[str]
) -> None:
    common = ["--endpoint", endpoint]
    assert (
        cli_main(["goal", "0.4", "-0.1", "0.5", "--id", "cli-1", "--max-speed", "0.1", *common])
        == 0
    )
    assert json.loads(capsys.readouterr().out) == {"accepted": True, "id": "cli-1"}
    assert port.goals[-1].position == (0.4, -0.1, 0.5) and port.goals[-1].max_speed == 0.1

    assert cli_main(["goal", "5", "0", "0.5", *common]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["accepted"] is False and out["error"].startswith("position: x = 5.000 m")

    assert cli_main(["stop", *common]) == 0
    assert json.loads(capsys.readouterr().out)["stopped"] is True

    port.recover_release.set()
    assert cli_main(["recover", *common]) == 0
    assert json.loads(capsys.readouterr().out) == {"mode": "idle"}
    port.recover_error = "cause still present"
    assert cli_main(["recover", *common]) == 1
    assert json.loads(capsys.readouterr().out)["error"] == "cause still present"

    ghost = ["--robot", "ghost", "--timeout", "0.3", "--ready-timeout", "0.5", *common]
    assert cli_main(["goal", "0.4", "0", "0.5", *ghost]) == 2
    err = capsys.readouterr().err
    assert "skind goal: waiting for skind on" in err
    assert "no skind daemon became ready within 0.5 s" in err
    assert "no skind/ghost/alive token" in err


def test_cli_goal_wait_and_state(
    endpoint: str, iface: ZenohInterface, capsys: pytest.CaptureFixture[str]
) -> None:
    stop = threading.Event()

    def loop() -> None:  # a daemon that reaches goal cli-w shortly after it was accepted
        seq = 4000
        while not stop.is_set():
            mode = "reached" if seq > 4010 else "moving"
            offer(iface, seq, mode=mode, goal_id="cli-w")
            seq += 1
            stop.wait(0.01)

    feeder = threading.Thread(target=loop)
    feeder.start()
    try:
        args = ["goal", "0.4", "0", "0.5", "--id", "cli-w", "--wait", "--endpoint", endpoint]
        assert cli_main(args) == 0
        lines = capsys.readouterr().out.splitlines()
        assert json.loads(lines[0]) == {"accepted": True, "id": "cli-w"}
        final = json.loads(lines[1])
        assert final["mode"] == "reached" and final["goal_id"] == "cli-w"
        assert cli_main(["state", "--endpoint", endpoint]) == 0
        assert set(json.loads(capsys.readouterr().out)) == set(STATE_FIELDS)
    finally:
        stop.set()
        feeder.join()


# ------------------------------------------------------------------------------ lifecycle


def test_liveliness_token_while_open_and_close_is_idempotent(
    client: zenoh.Session, endpoint: str
) -> None:
    # A second daemon joins the module server's network; the client watches it through that.
    own = f"tcp/127.0.0.1:{free_port()}"
    cfg = ZenohConfig(listen=(own,), connect=(endpoint,))
    iface = ZenohInterface(cfg, "arm2", FakePort(), Workspace(), IkConfig())
    iface.open()
    try:
        with open_client_session(own) as direct:
            replies = direct.liveliness().get("skind/arm2/alive", timeout=2.0)
            assert [str(r.ok.key_expr) for r in replies if r.ok] == ["skind/arm2/alive"]
        put, delete = threading.Event(), threading.Event()
        sub = client.liveliness().declare_subscriber(
            "skind/arm2/alive",
            lambda s: (put if s.kind == zenoh.SampleKind.PUT else delete).set(),
            history=True,
        )
        try:
            assert put.wait(5.0)
            iface.close()
            assert delete.wait(5.0)
        finally:
            sub.undeclare()
        # A fresh session: with zenoh 1.x a liveliness get from a session whose liveliness
        # subscriber just got its history (or was just undeclared) sometimes comes back empty.
        with open_client_session(endpoint) as fresh:
            replies = fresh.liveliness().get("skind/**", timeout=2.0)
            tokens = [str(r.ok.key_expr) for r in replies if r.ok]
        assert "skind/arm2/alive" not in tokens and "skind/panda/alive" in tokens
    finally:
        iface.close()
        iface.close()
    with pytest.raises(SkindError, match="only be opened once"):
        iface.open()


def test_port_in_use_is_a_clear_error(endpoint: str, server: object) -> None:
    other = ZenohInterface(
        ZenohConfig(listen=(endpoint,)), "panda", FakePort(), Workspace(), IkConfig()
    )
    with pytest.raises(SkindError, match=r"^cannot open the Zenoh session \(mode peer, listen"):
        other.open()
    other.close()


def test_bad_prefix_and_config_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"zenoh\.prefix"):
        Keys.for_robot("skind//x", "panda")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ this is not json5 ")
    with pytest.raises(ConfigError, match=r"zenoh\.config_file"):
        build_zenoh_config(ZenohConfig(config_file=str(bad)))
    good = tmp_path / "z.json5"
    good.write_text(
        '{ connect: { endpoints: ["tcp/127.0.0.1:9"] },'
        ' listen: { endpoints: ["tcp/127.0.0.1:8"] } }'
    )
    conf = build_zenoh_config(ZenohConfig(config_file=str(good), listen=(), mode="client"))

    def get(key: str) -> Any:
        return json.loads(conf.get_json(key))

    assert get("connect/endpoints") == ["tcp/127.0.0.1:9"]  # kept from the file
    assert get("listen/endpoints") == ["tcp/127.0.0.1:8"]
    assert get("mode") == "client"
    assert get("scouting/multicast/enabled") is False
    conf = build_zenoh_config(ZenohConfig(config_file=str(good)))
    assert get("listen/endpoints") == ["tcp/127.0.0.1:7447"]  # configuration wins
    conf = build_zenoh_config(ZenohConfig(listen=()))
    assert get("listen/endpoints") == []  # no file: empty means do not listen


# --------------------------------------------------------------- spec client end to end


class MovingPort(FakePort):
    """A tiny simulated daemon: the end effector moves straight to the goal at 0.5 m/s."""

    def __init__(self, iface_box: list[ZenohInterface]) -> None:
        super().__init__()
        self.box = iface_box
        self.ee = np.array(EE)
        self.goal: Goal | None = None
        self.stop_evt = threading.Event()
        self.thread = threading.Thread(target=self._loop)

    def submit_goal(self, goal: Goal) -> None:
        super().submit_goal(goal)
        self.goal = goal
        self.mode = "moving"

    def submit_stop(self) -> None:
        super().submit_stop()
        self.mode = "stopped"

    def _loop(self) -> None:
        seq, dt = 0, 0.01
        while not self.stop_evt.wait(dt):
            goal = self.goal
            if goal is not None and self.mode == "moving":
                err = np.asarray(goal.position) - self.ee
                dist = float(np.linalg.norm(err))
                step = min(dist, 0.5 * dt)
                self.ee = self.ee + (err / dist * step if dist > 0 else 0.0)
                if math.isclose(dist, step):
                    self.mode = "reached"
            self.box[0].offer_state(
                seq * dt, seq, self.mode, Q, (0.0,) * 7, tuple(self.ee), EE_Q,
                None if goal is None else goal.id, None, 0, None,
            )  # fmt: skip
            seq += 1


def test_spec_client_against_simulated_daemon() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    box: list[ZenohInterface] = []
    port = MovingPort(box)
    iface = ZenohInterface(
        ZenohConfig(listen=(ep,), diagnostics_rate_hz=5.0), "panda", port, Workspace(), IkConfig()
    )
    box.append(iface)
    iface.open()
    port.thread.start()
    try:
        proc = subprocess.run(
            [sys.executable, str(ROOT / "tests/clients/spec_client.py"), "--endpoint", ep,
             "--timeout", "10"],
            capture_output=True, text=True, timeout=30,
            env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"},
        )  # fmt: skip
    finally:
        port.stop_evt.set()
        port.thread.join()
        iface.close()
    summary = json.loads(proc.stdout)
    assert proc.returncode == 0, summary["failed"]
    assert summary["ok"] is True
    assert summary["reach"]["error_m"] <= 0.01
    assert len(summary["checks"]) >= 12
