"""benchmarks/stress_scenarios.py: seeded, valid per the scenario spec, within its stated bounds."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from skind.config import load_config
from skind.control.body import BodyModel
from skind.kinematics import Kinematics
from skind.scenario import collect_scenarios, load_scenario

ROOT = Path(__file__).resolve().parents[2]


def generate(out: Path, seed: int, count: int) -> list[Path]:
    script = ROOT / "benchmarks" / "stress_scenarios.py"
    args = [str(out), "--seed", str(seed), "--count", str(count)]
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
    assert len(collect_scenarios([tmp_path / "a"])) == 12  # what skind bench would run
    r = load_config().robot
    kin = Kinematics(r.urdf, r.joints, r.tool.link, r.tool.xyz, r.tool.rpy)
    body = BodyModel(kin, r.body)
    for path in a:
        sc = load_scenario(path)
        (ob,) = sc.obstacle
        assert ob.shape == "sphere" and 0.05 <= ob.radius <= 0.10
        kin.update(np.asarray(sc.q0))
        body.update(kin)
        for t in np.linspace(0.0, sc.duration, 200):
            p = np.asarray(ob.position_at(float(t)))
            assert p[2] - ob.radius >= 0.03 - 1e-9  # above the floor
            # 8 cm from the base and the column (capsules 0, 1), which cannot give way
            gap = body.distances(p[None])[:2, 0] - ob.radius
            assert gap.min() >= 0.08 - 2e-3, f"{path.name} t={t:.2f}: {gap} m from capsules 0, 1"
