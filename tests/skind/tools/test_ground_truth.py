"""The bench's ground-truth schedule against a closest-point query every cycle."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import skind.tools.bench as bench
from skind.config import load_config
from skind.tools.scenario import Scenario

# a fast sphere sweeps through the shoulder, which cannot get out of its way (contact), a
# static box waits beside the base
SCENARIO = {
    "name": "gt-sweep",
    "duration": 2.5,
    "q0": [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
    "goal": {"position": [0.40, 0.10, 0.42]},
    "obstacle": [
        {
            "shape": "sphere",
            "radius": 0.15,
            "path": [[0.0, 0.15, -1.0, 0.35], [0.5, 0.15, -1.0, 0.35], [1.5, 0.15, 1.0, 0.35]],
        },
        {"shape": "box", "half_extents": [0.05, 0.05, 0.1], "path": [[0.0, -0.3, 0.3, 0.1]]},
    ],
}


class Shadow(bench.ClearanceMonitor):
    """The schedule as run, plus the clearance queried every cycle for comparison."""

    last: Shadow | None = None

    def __init__(self, world: Any, n: int, moving: list[int] | None = None) -> None:
        super().__init__(world, n, moving)
        self.truth = np.full(n, np.nan)
        Shadow.last = self

    def sample(self, k: int) -> None:
        self.truth[k] = self.world.min_clearance(bench.CLEARANCE_CAP)  # no state change
        super().sample(k)


def test_skipping_schedule_measures_what_every_cycle_queries_would(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(bench, "ClearanceMonitor", Shadow)
    sc = Scenario.model_validate(SCENARIO)
    r = bench.run_scenario(sc, load_config(), "qp")
    m = Shadow.last
    assert m is not None
    truth, queried = m.truth, m.queried
    # the spec's fields: the same collisions, the same minimum
    assert r.collisions == int(np.sum(truth <= 0.0)) > 0
    assert r.min_clearance == pytest.approx(float(truth.min()), abs=bench.CLEARANCE_TOL)
    # every skipped cycle was provably clear: above its bound, above the exactness floor
    skipped = ~queried
    assert np.all(truth[skipped] >= m.bound[skipped] - 1e-9)
    assert np.all(truth[skipped] > bench.CLEARANCE_TOL)
    np.testing.assert_array_equal(m.clearance[queried], truth[queried])
    # ... and the schedule does skip: far from the obstacles most cycles are not queried
    assert skipped.mean() > 0.4
    near = truth < bench.EXACT_BELOW
    assert queried[near & (truth <= truth.min() + 0.01)].all()


def test_floor_monitor_counts_every_cycle_with_floor_contact() -> None:
    """The shoulder driven forward until the arm lies on the floor, then lifted off it."""
    from hal.sim.world import SimWorld
    from skind.model.kinematics import resolve_urdf

    r = load_config().robot
    world = SimWorld(resolve_urdf(r.sim_urdf), r.joints, list(r.q_home))
    try:
        mon = bench.FloorMonitor(world)
        every = []
        for k in range(3000):
            down = k < 1500
            cmd = [0.0, 1.2 if down else -1.2, 0.0, 0.6 if down else -0.6, 0.0, 0.0, 0.0]
            world.command_velocity(cmd, [87.0] * 7)
            world.step()
            mon.sample()
            every.append(world.floor_clearance(bench.CLEARANCE_CAP))
        truth = np.array(every)
        assert (truth <= 0.0).sum() > 50  # it did lie on the floor
        assert mon.contacts == (truth <= 0.0).sum()
        assert mon.best == pytest.approx(truth.min(), abs=1e-9)
        assert mon.queries < 3000 / 2  # the bound lets the cycles far from the floor go
    finally:
        world.close()
