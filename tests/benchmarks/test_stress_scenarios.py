"""benchmarks/stress_scenarios.py: seeded, valid per the scenario spec, within its stated bounds."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from skind.config import load_config
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics
from skind.tools.scenario import collect_scenarios, load_scenario
from tests.support import ROOT


def generate(out: Path, seed: int, count: int, family: str = "body") -> list[Path]:
    script = ROOT / "benchmarks" / "stress_scenarios.py"
    args = [str(out), "--seed", str(seed), "--count", str(count), "--family", family]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    subprocess.run([sys.executable, str(script), *args], check=True, env=env, capture_output=True)
    return sorted(out.glob("*.toml"))


def test_stress_scenarios_are_seeded_valid_and_within_bounds(tmp_path: Path) -> None:
    a = generate(tmp_path / "a", 5, 12)
    b = generate(tmp_path / "b", 5, 12)
    c = generate(tmp_path / "c", 6, 12)
    assert len(a) == 12 and [p.name for p in a] == [p.name for p in b]
    assert [p.read_text() for p in a] == [p.read_text() for p in b]  # same seed, same files
    assert [p.read_text() for p in a] != [p.read_text() for p in c]
    assert len(collect_scenarios([str(tmp_path / "a")])) == 12  # what skind bench would run
    r = load_config().robot
    kin = Kinematics(r.urdf, r.joints, r.tool.link, r.tool.xyz, r.tool.rpy)
    body = BodyModel(kin, r.body)
    for path in a:
        sc = load_scenario(path)
        (ob,) = sc.obstacle
        assert ob.shape == "sphere" and ob.radius is not None and 0.05 <= ob.radius <= 0.10
        kin.update(np.asarray(sc.q0))
        body.update(kin)
        for t in np.linspace(0.0, sc.duration, 200):
            p = np.asarray(ob.position_at(float(t)))
            assert p[2] - ob.radius >= 0.03 - 1e-9  # above the floor
            # 8 cm from the base and the column (capsules 0, 1), which cannot give way
            gap = body.distances(p[None])[:2, 0] - ob.radius
            assert gap.min() >= 0.08 - 2e-3, f"{path.name} t={t:.2f}: {gap} m from capsules 0, 1"


def test_reach_scenarios_have_a_reachable_goal_and_a_way_past_the_obstacle(
    tmp_path: Path,
) -> None:
    a = generate(tmp_path / "a", 7, 9, "reach")
    b = generate(tmp_path / "b", 7, 9, "reach")
    assert [p.read_text() for p in a] == [p.read_text() for p in b]
    assert len(collect_scenarios([str(tmp_path / "a")])) == 9
    r = load_config().robot
    kin = Kinematics(r.urdf, r.joints, r.tool.link, r.tool.xyz, r.tool.rpy)
    body = BodyModel(kin, r.body)
    kinds = set()
    for path in a:
        sc = load_scenario(path)
        (ob,) = sc.obstacle
        kin.update(np.asarray(sc.q0))
        body.update(kin)
        goal = np.asarray(sc.goal.position)
        travel = float(np.linalg.norm(goal - kin.tool_pose()[0]))
        assert 0.20 - 1e-3 <= travel <= 0.45 + 1e-3, path.name
        assert 0.15 <= goal[2] <= 0.75 and 0.30 <= np.hypot(goal[0], goal[1]) <= 0.75
        kind = path.stem.split("-")[-1]
        kinds.add(kind)
        p0 = np.asarray(ob.position_at(0.0))
        if kind == "box":
            assert ob.shape == "box" and ob.half_extents is not None and len(ob.path) == 1
            half = np.asarray(ob.half_extents)
            assert p0[2] - half[2] >= 0.03 - 1e-9  # above the floor
            # the start pose keeps 3 cm from the box (its corners, edge and face centres)
            marks = np.array([p0 + half * (np.array(i) - 1) for i in np.ndindex(3, 3, 3)])
            assert body.distances(marks).min() >= 0.03 - 1e-3, path.name
        else:
            assert ob.shape == "sphere" and ob.radius is not None
            assert (body.distances(p0[None]) - ob.radius).min() >= 0.03 - 1e-3, path.name
            assert (len(ob.path) == 1) == (kind == "sphere")
    assert kinds == {"sphere", "box", "crossing"}
