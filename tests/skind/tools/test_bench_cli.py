"""`skind bench` end to end: spec fields, a plot per scenario, exit status."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from tests.support import ROOT

FIELDS = {
    "name",
    "controller",
    "reached",
    "time_to_goal",
    "final_error",
    "min_clearance",
    "collisions",
    "max_velocity_ratio",
    "max_acceleration_ratio",
    "max_jerk_ratio",
    "deadline_misses",
    "cycle_us_p50",
    "cycle_us_p99",
}


def skind(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "skind", *args], capture_output=True, text=True, timeout=600, env=env
    )


def test_bench_runs_scenarios_and_writes_spec_json(tmp_path: Path) -> None:
    sc = tmp_path / "short.toml"
    sc.write_text(
        'name = "short-static"\nduration = 3.0\n'
        "q0 = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]\n"
        "[goal]\nposition = [0.40, 0.10, 0.42]\n"
        '[[obstacle]]\nshape = "box"\nhalf_extents = [0.05, 0.05, 0.05]\n'
        "path = [[0.0, 0.30, -0.35, 0.30]]\n"
    )
    out = tmp_path / "res.json"
    plots = tmp_path / "plots"
    res = skind("bench", str(sc), "--controller", "qp", "--json", str(out), "--out", str(plots))
    assert res.returncode == 0, res.stderr
    assert "short-static" in res.stdout
    data = json.loads(out.read_text())
    assert isinstance(data, list) and len(data) == 1
    r = data[0]
    assert set(r) == FIELDS
    assert r["name"] == "short-static" and r["controller"] == "qp"
    assert r["reached"] is True and r["final_error"] < 0.01
    assert 0.0 < r["time_to_goal"] < 3.0
    assert r["collisions"] == 0 and r["min_clearance"] > 0.02
    for k in ("max_velocity_ratio", "max_acceleration_ratio", "max_jerk_ratio"):
        assert 0.0 < r[k] <= 1.0
    assert r["cycle_us_p99"] >= r["cycle_us_p50"] > 0
    assert (plots / "short-static-qp.png").stat().st_size > 1000


def test_bench_refuses_an_invalid_file_with_a_clear_message(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nduration = 1.0\n')
    res = skind("bench", str(bad))
    assert res.returncode != 0
    assert str(bad) in res.stderr and "q0" in res.stderr
