"""wait_for_daemon: readiness is the daemon's liveliness token, not a sleep."""

from __future__ import annotations

import json
import threading
import time

import pytest
import zenoh

from skind.api.client import NoDaemonError, wait_for_daemon
from tests.integration.conftest import free_port


def _peer(endpoint: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def test_no_daemon_is_a_clear_error_at_the_deadline() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    calls: list[float] = []
    t0 = time.monotonic()
    with pytest.raises(NoDaemonError, match=r"within 0\.6 s") as info:
        wait_for_daemon(endpoint, "skind", "panda", 0.6, on_wait=lambda: calls.append(1.0))
    assert time.monotonic() - t0 >= 0.6
    assert calls == [1.0]  # told once that it waits
    assert "127.0.0.1" in str(info.value)


def test_a_listening_peer_without_the_token_is_not_ready() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with _peer(endpoint), pytest.raises(NoDaemonError, match="no skind/panda/alive token"):
        wait_for_daemon(endpoint, "skind", "panda", 0.8)


def test_returns_once_the_token_is_declared() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    tokens: list[zenoh.LivelinessToken] = []  # a token lives as long as its object
    with _peer(endpoint) as daemon:
        timer = threading.Timer(
            0.5, lambda: tokens.append(daemon.liveliness().declare_token("skind/panda/alive"))
        )
        timer.start()
        try:
            t0 = time.monotonic()
            session = wait_for_daemon(endpoint, "skind", "panda", 20.0, poll=0.1)
            waited = time.monotonic() - t0
            session.close()
        finally:
            timer.cancel()
    assert waited >= 0.4
