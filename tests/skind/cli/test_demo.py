"""``skind demo`` (the README's first command) as a new user runs it: a cold kernel cache."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration.conftest import free_port
from tests.support import ROOT


@pytest.mark.slow
def test_demo_reaches_every_goal_from_a_cold_kernel_cache(tmp_path: Path) -> None:
    """The client waits for the daemon's liveliness token while the kernels compile."""
    port = free_port()
    cfg = tmp_path / "demo.toml"
    cfg.write_text(f'[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    cache = tmp_path / "numba-cache"  # empty: every kernel compiles, as on a fresh machine
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_CACHE_DIR": str(cache)}
    res = subprocess.run(
        [sys.executable, "-m", "skind", "demo", "--config", str(cfg)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=600,
    )
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert "demo: 4 of 4 goals reached" in res.stdout
    assert any(cache.rglob("*.nbi")), "the kernels were not compiled into NUMBA_CACHE_DIR"
