"""`skind run` as a separate process, driven by a client written only from the Zenoh spec."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration.conftest import free_port, wait_for_port
from tests.support import ROOT


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@pytest.mark.slow
def test_spec_client_against_skind_run(tmp_path: Path) -> None:
    port = free_port()
    cfg = tmp_path / "run.toml"
    base = (ROOT / "config" / "sim.toml").read_text()
    cfg.write_text(base.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}"))
    daemon = subprocess.Popen(
        [sys.executable, "-m", "skind", "run", "--config", str(cfg)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
        start_new_session=True,
    )
    try:
        wait_for_port(port, proc=daemon)
        client = subprocess.run(
            [
                sys.executable,
                str(ROOT / "tests" / "clients" / "spec_client.py"),
                "--endpoint",
                f"tcp/127.0.0.1:{port}",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert client.returncode == 0, client.stdout + client.stderr
    finally:
        daemon.send_signal(signal.SIGTERM)
        try:
            out, err = daemon.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(daemon.pid, signal.SIGKILL)
            out, err = daemon.communicate()
    assert daemon.returncode == 0, err
    # logging at info (the default): the API's lines reach stderr in the one console format
    logged = err.splitlines()
    assert any(
        ln.startswith("INFO skind.api.server: goal spec-client-") and " accepted: " in ln
        for ln in logged
    ), err
    assert any(ln.startswith("INFO skind.api.server: goal refused: ") for ln in logged), err
    assert "INFO skind.api.server: stop requested (mode " in err, err
    assert any(
        ln.startswith("INFO skind: ready ") and "control loop running, API open" in ln
        for ln in logged
    ), err
    # one status line per second: mode, EE position, loop p50/p99, overruns
    lines = [ln for ln in out.splitlines() if ln.startswith("t=")]
    assert lines, out
    assert all(
        "mode=" in ln and "ee=(" in ln and "p99=" in ln and "overruns=" in ln for ln in lines
    )
