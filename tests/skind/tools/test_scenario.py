"""Scenario files per shared/spec/scenario.md: validation errors name the file and the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from skind.errors import ConfigError
from skind.tools.scenario import collect_scenarios, load_scenario
from tests.support import ROOT

SHARED = ROOT.parent / "shared" / "scenarios"

GOOD = """
name = "s"
duration = 2.0
q0 = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
[goal]
position = [0.45, 0.30, 0.35]
[[obstacle]]
shape = "sphere"
radius = 0.08
path = [[0.0, 0.7, -0.4, 0.4], [6.0, 0.2, 0.4, 0.4]]
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_project_and_shared_scenarios_load() -> None:
    found = collect_scenarios([str(ROOT / "benchmarks" / "scenarios")])
    assert len(found) >= 15
    if SHARED.is_dir():
        assert collect_scenarios([str(SHARED)])


def test_defaults_and_piecewise_linear_path(tmp_path: Path) -> None:
    sc = load_scenario(write(tmp_path, GOOD))
    assert sc.goal.tolerance == 0.01 and sc.goal.orientation is None and sc.seed == 0
    ob = sc.obstacle[0]
    np.testing.assert_allclose(ob.position_at(-1.0), [0.7, -0.4, 0.4])
    np.testing.assert_allclose(ob.position_at(3.0), [0.45, 0.0, 0.4])
    np.testing.assert_allclose(ob.position_at(100.0), [0.2, 0.4, 0.4])  # held after the last row


@pytest.mark.parametrize(
    ("old", "new", "key", "needle"),
    [
        ('name = "s"\n', 'name = "s"\ncolour = "red"\n', "colour", "unknown key"),
        ("duration = 2.0\n", "", "duration", "Field required"),
        ("[goal]\nposition = [0.45, 0.30, 0.35]\n", "[goal]\n", "goal.position", "required"),
        ("[6.0, 0.2, 0.4, 0.4]", "[-1.0, 0.2, 0.4, 0.4]", "obstacle[0].path", "back in time"),
        ("radius = 0.08", "radius = -0.08", "obstacle[0].radius", "greater than 0"),
        ("radius = 0.08", "radius = 0.0", "obstacle[0].radius", "greater than 0"),
        ('shape = "sphere"', 'shape = "cone"', "obstacle[0].shape", "sphere"),
        ("radius = 0.08", "half_extents = [0.1, 0.1, 0.1]", "obstacle[0]", "radius"),
        ("duration = 2.0", "duration = 0.0", "duration", "greater than 0"),
    ],
)
def test_invalid_scenarios_name_file_and_key(
    tmp_path: Path, old: str, new: str, key: str, needle: str
) -> None:
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.key == key
    assert needle in info.value.problem
    assert str(path) in str(info.value)


def test_duplicate_names_are_refused(tmp_path: Path) -> None:
    write(tmp_path, GOOD, "a.toml")
    write(tmp_path, GOOD, "b.toml")
    with pytest.raises(ConfigError, match="also the name"):
        collect_scenarios([str(tmp_path)])
