"""Obstacle approach velocity from consecutive readings of the same sensor."""

from __future__ import annotations

import numpy as np

from skind.config.skin import SkinConfig
from skind.model.kinematics import Kinematics
from skind.perception.layout import resolve_layout
from skind.perception.localizer import Localizer
from skind.types import ObstacleCloud
from tests.support import Q_HOME


def test_approaching_target_gets_an_approach_velocity_receding_gets_none(kin: Kinematics) -> None:
    layout = resolve_layout(SkinConfig())
    loc = Localizer(layout, kin)
    cloud = ObstacleCloud(256)
    kin.update(Q_HOME)
    n = layout.n_sensors
    raw = np.full(n, 0xFFFF, dtype=np.uint16)
    t_rx = np.zeros(n)
    loc.update_poses(kin)
    s = next(i for i in range(n) if (loc.origins[i] + 0.6 * loc.beams[i])[2] > 0.2)
    period = 1.0 / layout.rates.prox_rate_hz
    t = 0.0
    speeds = []
    for k in range(8):  # a target approaching sensor s at 0.2 m/s
        t = k * period
        raw[s] = round(1000 * (0.50 - 0.2 * t))
        t_rx[s] = t
        loc.update(kin, raw, t_rx, t, cloud)
        i = list(cloud.sensor_ids[: cloud.n]).index(s)
        speeds.append(float(cloud.velocities[i] @ loc.beams[s]))
    assert speeds[0] == 0.0  # first reading: nothing to difference
    assert -0.25 < speeds[-1] < -0.15  # approaching along the beam at about 0.2 m/s
    for k in range(8, 12):  # it recedes: never loosen a constraint on a receding estimate
        t = k * period
        raw[s] = round(1000 * (0.50 + 0.2 * (t - 7 * period)))
        t_rx[s] = t
        loc.update(kin, raw, t_rx, t, cloud)
    i = list(cloud.sensor_ids[: cloud.n]).index(s)
    assert float(cloud.velocities[i] @ loc.beams[s]) == 0.0
    # a jump to another object (beyond 2 m/s) is not a velocity
    t += period
    raw[s] = 100
    t_rx[:] = t
    loc.update(kin, raw, t_rx, t, cloud)
    i = list(cloud.sensor_ids[: cloud.n]).index(s)
    assert float(np.abs(cloud.velocities[i]).max()) == 0.0


def test_obstacle_memory_keeps_a_point_after_the_beam_turns_away(kin: Kinematics) -> None:
    layout = resolve_layout(SkinConfig())
    loc = Localizer(layout, kin)
    loc.memory_s = 0.5
    cloud = ObstacleCloud(256)
    kin.update(Q_HOME)
    loc.update_poses(kin)
    n = layout.n_sensors
    s = next(i for i in range(n) if (loc.origins[i] + 0.6 * loc.beams[i])[2] > 0.2)
    raw = np.full(n, 0xFFFF, dtype=np.uint16)
    t_rx = np.zeros(n)
    raw[s] = 400
    loc.update(kin, raw, t_rx, 0.0, cloud)
    p = loc.points[s].copy()
    assert s in cloud.sensor_ids[: cloud.n]
    # the beam turns away: the sensor now reads free, but the target is remembered
    for k, t in enumerate((0.02, 0.2, 0.45)):
        raw[s] = 0xFFFF
        t_rx[:] = t
        loc.update(kin, raw, t_rx, t, cloud)
        ids = list(cloud.sensor_ids[: cloud.n])
        assert ids == [s], k
        np.testing.assert_allclose(cloud.points[0], p)
        assert not cloud.velocities[0].any()
        assert loc.state[s] == 0  # the sensor itself reports free space
    t_rx[:] = 0.55
    loc.update(kin, raw, t_rx, 0.55, cloud)
    assert cloud.n == 0  # forgotten after memory_s
