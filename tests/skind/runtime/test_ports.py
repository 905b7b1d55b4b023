"""The runtime's seams: the real classes satisfy the protocols the daemon is typed against."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from skind.api.server import ZenohInterface
from skind.perception.stage import SkinPerception
from skind.runtime.daemon import Daemon
from skind.runtime.ports import ApiServer, Closable, DaemonPort, JointRecorder, Mode, Perception
from skind.tools.recording import Recorder
from tests.support import ROOT


def as_ports(
    perception: SkinPerception, server: ZenohInterface, daemon: Daemon, recorder: Recorder
) -> tuple[Perception, ApiServer, DaemonPort, JointRecorder, Closable]:
    """The real classes as the ports: mypy checks this (``mypy --strict`` on this file, below)."""
    return perception, server, daemon, recorder, recorder


def test_mode_is_a_str_enum_with_the_published_values() -> None:
    assert [m.value for m in Mode] == ["idle", "moving", "reached", "stopping", "stopped", "fault"]
    assert Mode("moving") is Mode.MOVING and isinstance(Mode.MOVING, str)
    assert f"{Mode.FAULT}" == "fault" and str(Mode.STOPPED) == "stopped"
    assert json.dumps({"mode": Mode.REACHED}) == '{"mode": "reached"}'


@pytest.mark.slow
def test_mypy_checks_the_real_classes_against_the_protocols() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", str(Path(__file__).relative_to(ROOT))],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr
