"""Deployment: the systemd unit verifies, sd_notify speaks the protocol, Docker runs skind."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from skind.runtime.sdnotify import Notifier
from tests.support import ROOT


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze missing")
def test_systemd_unit_verifies_without_any_warning(tmp_path: Path) -> None:
    unit = (ROOT / "systemd" / "skind.service").read_text()
    assert "Type=notify" in unit and "WatchdogSec=" in unit and "Restart=on-failure" in unit
    assert "\nRestrictRealtime=yes" not in unit
    # verify needs the ExecStart binary to exist: point it at this interpreter's skind
    exe = shutil.which("skind") or sys.executable
    copy = tmp_path / "skind.service"
    copy.write_text(unit.replace("/opt/skind/bin/skind", exe))
    res = subprocess.run(
        ["systemd-analyze", "verify", "--man=no", str(copy)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert res.stderr.strip() == "", res.stderr


def test_systemd_unit_runs_quiet_with_a_log_level() -> None:
    unit = (ROOT / "systemd" / "skind.service").read_text()
    (exec_start,) = [line for line in unit.splitlines() if line.startswith("ExecStart=")]
    args = exec_start.removeprefix("ExecStart=").split()
    assert args[:3] == ["/opt/skind/bin/skind", "--log-level", "info"]
    assert args[3] == "run" and "--quiet" in args[4:]
    # the command line the unit runs parses (the flags exist)
    from skind.cli import build_parser

    ns = build_parser().parse_args(args[1:])
    assert ns.quiet is True and ns.log_level == "info" and ns.config == "/etc/skind/skind.toml"


def test_notifier_sends_ready_watchdog_stopping(tmp_path: Path) -> None:
    path = tmp_path / "notify.sock"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(str(path))
    server.settimeout(2.0)
    try:
        n = Notifier(
            {
                "NOTIFY_SOCKET": str(path),
                "WATCHDOG_USEC": "2000000",
                "WATCHDOG_PID": str(os.getpid()),
            }
        )
        assert n.enabled and n.watchdog_interval == pytest.approx(1.0)
        assert n.ready(status="running")
        assert server.recv(4096) == b"READY=1\nSTATUS=running"
        assert n.watchdog()
        assert server.recv(4096) == b"WATCHDOG=1"
        assert n.stopping()
        assert server.recv(4096) == b"STOPPING=1"
        n.close()
        n.close()
    finally:
        server.close()


def test_notifier_is_a_no_op_outside_systemd() -> None:
    n = Notifier({})
    assert not n.enabled and n.watchdog_interval is None
    assert n.ready() is False


def test_watchdog_of_another_pid_is_ignored() -> None:
    n = Notifier({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"})
    assert n.watchdog_interval is None


def test_dockerfile_installs_the_package_and_runs_skind() -> None:
    text = (ROOT / "Dockerfile").read_text()
    assert "pip install" in text
    assert 'ENTRYPOINT ["skind"]' in text
    assert '"run"' in text
    for d in ("skind", "hal", "drivers", "config"):
        assert f"COPY {d}" in text
    # the default command runs the simulation, which needs the sim extra (pybullet)
    assert "pip install --no-cache-dir '.[sim,franka]'" in text
    assert '"/etc/skind/skind.toml"' in text and "cp /etc/skind/sim.toml" in text


def test_extras_keep_pybullet_matplotlib_cantools_out_of_the_base_install() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    base = " ".join(project["dependencies"])
    for name in ("pybullet", "matplotlib", "cantools", "pylibfranka"):
        assert name not in base
    extras = project["optional-dependencies"]
    assert any(d.startswith("pybullet") for d in extras["sim"])
    assert "skind[sim]" in extras["bench"]
    assert any(d.startswith("matplotlib") for d in extras["bench"])
    assert any(d.startswith("pylibfranka") for d in extras["franka"])
    assert "skind[sim,bench,franka]" in extras["test"]
    for name in ("franky-sim", "cantools", "import-linter", "pytest"):
        assert any(d.startswith(name) for d in extras["test"]), name
