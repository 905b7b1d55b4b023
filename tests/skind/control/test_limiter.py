"""The ruckig limiter: the commanded stream never exceeds velocity, acceleration or jerk limits."""

from __future__ import annotations

import numpy as np
import pytest

from skind.config import PANDA_DDDQ_MAX, PANDA_DDQ_MAX, PANDA_DQ_MAX
from skind.control.limiter import Limiter, LimiterOutcome

T = 0.001
V = np.array(PANDA_DQ_MAX)
A = np.array(PANDA_DDQ_MAX)
J = np.array(PANDA_DDDQ_MAX)


def make() -> Limiter:
    return Limiter(PANDA_DQ_MAX, PANDA_DDQ_MAX, PANDA_DDDQ_MAX, T)


def check_stream(vel: np.ndarray) -> None:
    """Finite differences of the commanded velocities stay within the limits."""
    acc = np.diff(vel, axis=0) / T
    jerk = np.diff(acc, axis=0) / T
    assert np.all(np.abs(vel) <= V * (1 + 1e-9))
    assert np.all(np.abs(acc) <= A * (1 + 1e-6))
    assert np.all(np.abs(jerk) <= J * (1 + 1e-6))


@pytest.mark.parametrize("seed", range(5))
def test_random_targets_stay_within_limits(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lim = make()
    vel = [lim.velocity.copy()]
    target = np.zeros(7)
    for k in range(3000):
        if k % int(rng.integers(1, 200)) == 0:
            target = rng.uniform(-1.5 * V, 1.5 * V)  # also beyond the velocity limit
        assert lim.step(target) in (LimiterOutcome.WORKING, LimiterOutcome.FINISHED)
        vel.append(lim.velocity.copy())
        assert np.all(np.abs(lim.acceleration) <= A)
        assert np.all(np.abs(lim.jerk) <= J * (1 + 1e-9))
    check_stream(np.array(vel))


def test_controlled_stop_brakes_to_rest_within_limits() -> None:
    lim = make()
    target = 0.9 * V * np.array([1, -1, 1, -1, 1, -1, 1])
    vel = []
    for _ in range(1500):
        lim.step(target)
        vel.append(lim.velocity.copy())
    steps = 0
    while lim.stop() is not LimiterOutcome.FINISHED:
        vel.append(lim.velocity.copy())
        steps += 1
        assert steps < 2000
    vel.append(lim.velocity.copy())
    assert lim.at_rest()
    check_stream(np.array(vel))


def test_non_finite_target_is_treated_as_zero() -> None:
    lim = make()
    for _ in range(500):
        lim.step(np.full(7, np.nan))
    assert np.all(np.isfinite(lim.velocity))
    assert lim.at_rest()


def test_ruckig_failure_is_counted_and_brakes_within_limits() -> None:
    lim = make()
    for _ in range(800):
        lim.step(0.5 * V)
    # corrupt ruckig's input so it raises: the fallback must brake, count, never explode
    lim._inp.max_jerk = [-1.0] * 7
    vel = [lim.velocity.copy()]
    for _ in range(1500):
        assert lim.step(0.5 * V) is LimiterOutcome.ERROR
        vel.append(lim.velocity.copy())
    assert lim.errors == 1500
    assert lim.last_error is not None and "ruckig" in lim.last_error
    assert lim.at_rest()
    check_stream(np.array(vel))
