"""``benchmarks/franka_loop.py`` runs as the README shows it: a script, from any folder."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.franka_sim import franky_sim_available
from tests.support import ROOT


@pytest.mark.franka
@pytest.mark.skipif(not franky_sim_available(), reason="franky-sim/MuJoCo not importable")
def test_franka_loop_benchmark_prints_its_figures(tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "franka_loop.py"), "--duration", "1"],
        capture_output=True,
        text=True,
        cwd=tmp_path,  # not the repository: the script finds its own imports
        timeout=180,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert "control_command_success_rate" in res.stdout
    assert "period ms p50" in res.stdout
