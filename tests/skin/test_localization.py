"""Localization math: sensor poses, the beam axis, the three states, filters, no NaN out."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.skin import DIST_FAULT, DIST_FREE
from skind.kinematics import Kinematics
from skind.localization import FREE, POINT, UNKNOWN, Localizer, SphereSelfFilter
from skind.skin_layout import ResolvedLayout, SkinConfig, parse_skin_config, resolve_layout
from skind.types import ObstacleCloud

from .conftest import JOINTS, Q_HOME, URDF

RNG = np.random.default_rng(7)


def one_sensor_layout(link: str = "panda_link5", floor_z: float | None = None) -> ResolvedLayout:
    cfg = parse_skin_config({
        "rings": [],
        "buses": [{"name": "a", "channel": "x"}],
        "floor_z": floor_z,
        "units": [{
            "id": 1, "bus": "a", "link": link,
            "mount": {"xyz": [0.03, -0.02, 0.05], "rpy": [0.3, -0.7, 1.1]},
            "sensors": [{}, {"xyz": [0.0, 0.01, 0.0], "rpy": [0.2, 0.0, 0.0]}],
        }],
    })
    return resolve_layout(cfg)


@functools.cache
def _ring_setup() -> tuple[Kinematics, ResolvedLayout]:
    """A kinematics at q_home and an 8-sensor ring (for hypothesis, which shuns fixtures)."""
    kin = Kinematics(URDF, JOINTS)
    kin.update(Q_HOME)
    lay = resolve_layout(parse_skin_config({
        "rings": [{"link": "panda_link3", "bus": "a", "count": 8, "r": 0.07, "z": -0.1}],
        "buses": [{"name": "a", "channel": "x"}],
    }))
    return kin, lay


def fresh(n: int, now: float = 1.0) -> np.ndarray:
    return np.full(n, now)


def test_known_pose_and_reading_give_p_plus_r_R_z(kin: Kinematics) -> None:
    """A reading r of a sensor at pose (p, R) is the point p + r R e_z: the spec's z axis, not
    the Gazebo code's x axis (algorithms.md defect #3)."""
    lay = one_sensor_layout()
    loc = Localizer(lay, kin)
    cloud = ObstacleCloud(8)
    for _ in range(5):
        q = Q_HOME + RNG.uniform(-0.5, 0.5, 7)
        kin.update(q)
        raw = np.array([437, 1250], dtype=np.uint16)
        loc.update(kin, raw, fresh(2), 1.0, cloud)
        T_link = kin.frame_transform(kin.frame_id("panda_link5"))
        for i, r in enumerate((0.437, 1.250)):
            T = T_link @ lay.sensor_mount[i]
            p, R = T[:3, 3], T[:3, :3]
            expected = p + r * R @ np.array([0.0, 0.0, 1.0])
            np.testing.assert_allclose(loc.points[i], expected, atol=1e-12)
            np.testing.assert_allclose(loc.origins[i], p, atol=1e-12)
            # the beam is the sensor's z axis, perpendicular to its x axis
            assert (loc.points[i] - p) @ R[:, 0] == pytest.approx(0.0, abs=1e-12)
            assert (loc.points[i] - p) @ R[:, 2] == pytest.approx(r, abs=1e-12)
        assert cloud.n == 2
        np.testing.assert_allclose(cloud.valid_points, loc.points[:2])
        assert list(cloud.sensor_ids[:2]) == [0, 1]


def test_batched_poses_match_a_per_sensor_reference(kin: Kinematics) -> None:
    lay = resolve_layout(SkinConfig())
    loc = Localizer(lay, kin)
    q = Q_HOME + RNG.uniform(-0.3, 0.3, 7)
    kin.update(q)
    loc.update_poses(kin)
    for i in range(lay.n_sensors):
        T = kin.frame_transform(kin.frame_id(lay.sensor_link[i])) @ lay.sensor_mount[i]
        np.testing.assert_allclose(loc.origins[i], T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(loc.beams[i], T[:3, :3] @ lay.sensor_axis[i], atol=1e-12)


def test_states_point_free_unknown(kin: Kinematics) -> None:
    lay = resolve_layout(parse_skin_config({
        "rings": [{"link": "panda_link3", "bus": "a", "count": 8, "r": 0.07, "z": -0.1}],
        "buses": [{"name": "a", "channel": "x"}],
        "floor_z": None,
    }))
    loc = Localizer(lay, kin)
    kin.update(Q_HOME)
    cloud = ObstacleCloud(16)
    now = 5.0
    raw = np.array([500, DIST_FREE, DIST_FAULT, 500, 500, 2500, 10, 20], dtype=np.uint16)
    t_rx = np.array([now, now, now, now - 0.061, -np.inf, now, now, now - 0.060])
    loc.update(kin, raw, t_rx, now, cloud)
    assert list(loc.state) == [POINT, FREE, UNKNOWN, UNKNOWN, UNKNOWN, FREE, UNKNOWN, POINT]
    #                          ok     free  fault   stale    never    >max  <min    at limit
    assert loc.n_unknown == 4
    assert list(np.flatnonzero(loc.unknown_mask)) == [2, 3, 4, 6]
    assert loc.unknown_count_for(range(0, 4)) == 2
    assert loc.unknown_count_for([4, 6, 7]) == 2
    assert cloud.n == 2 and list(cloud.sensor_ids[:2]) == [0, 7]
    assert cloud.t == now
    assert loc.nearest == pytest.approx(0.020)
    # a NaN clock makes everything unknown, never free
    loc.update(kin, raw, t_rx, math.nan, cloud)
    assert loc.n_unknown == 8 and cloud.n == 0


@settings(max_examples=200, deadline=None)
@given(
    codes=st.lists(st.integers(0, 0xFFFF), min_size=8, max_size=8),
    ages=st.lists(
        st.one_of(st.floats(-0.01, 0.2), st.just(math.inf), st.just(math.nan)),
        min_size=8, max_size=8,
    ),
)
def test_unknown_never_becomes_free(codes: list[int], ages: list[float]) -> None:
    kin, lay = _ring_setup()
    loc = Localizer(lay, kin)
    cloud = ObstacleCloud(16)
    now = 10.0
    raw = np.array(codes, dtype=np.uint16)
    t_rx = now - np.array(ages)
    loc.update(kin, raw, t_rx, now, cloud)
    for i in range(8):
        stale_or_fault = not (ages[i] <= lay.stale_after) or codes[i] == DIST_FAULT
        if stale_or_fault:
            assert loc.state[i] == UNKNOWN
        if loc.state[i] == FREE:
            assert codes[i] == DIST_FREE or codes[i] / 1000.0 > lay.max_range[i]
    assert np.all(np.isfinite(cloud.valid_points))
    assert set(cloud.sensor_ids[: cloud.n]) <= set(np.flatnonzero(loc.state == POINT))


def test_nan_is_never_published(kin: Kinematics) -> None:
    lay = one_sensor_layout()
    loc = Localizer(lay, kin)
    cloud = ObstacleCloud(8)
    kin.update(np.full(7, np.nan))
    loc.update(kin, np.array([300, 400], dtype=np.uint16), fresh(2), 1.0, cloud)
    assert cloud.n == 0
    assert list(loc.state) == [POINT, POINT]  # valid readings, but no finite point to publish
    kin.update(Q_HOME)
    loc.update(kin, np.array([300, 400], dtype=np.uint16), fresh(2), 1.0, cloud)
    assert cloud.n == 2 and np.all(np.isfinite(cloud.valid_points))


def test_floor_and_self_filters(kin: Kinematics) -> None:
    lay = resolve_layout(SkinConfig())
    kin.update(Q_HOME)
    spheres = SphereSelfFilter(kin, [("panda_link5", (0.0, 0.0, -0.1), 0.25)])
    loc = Localizer(lay, kin, self_filter=spheres, floor_z=0.3)
    cloud = ObstacleCloud(256)
    raw = np.full(lay.n_sensors, 300, dtype=np.uint16)  # every sensor sees something at 0.3 m
    loc.update(kin, raw, fresh(lay.n_sensors), 1.0, cloud)
    assert np.all(loc.state == POINT)
    pts = loc.points
    centre = spheres.centres()[0]
    inside = np.linalg.norm(pts - centre, axis=1) <= 0.25
    below = pts[:, 2] < 0.3
    assert inside.any() and below.any()
    assert list(np.flatnonzero(loc.kept)) == list(np.flatnonzero(~inside & ~below))
    assert list(cloud.sensor_ids[: cloud.n]) == list(np.flatnonzero(~inside & ~below))
    np.testing.assert_allclose(cloud.valid_points, pts[~inside & ~below])
    assert np.all(cloud.valid_points[:, 2] >= 0.3)
    assert np.all(cloud.velocities[: cloud.n] == 0.0)
    assert Localizer(lay, kin).floor_z == 0.04  # the layout's default (algorithms.md)
    # floor removal off keeps the low points (self filter still on)
    loc2 = Localizer(lay, kin, self_filter=spheres, floor_z=None)
    loc2.update(kin, raw, fresh(lay.n_sensors), 1.0, cloud)
    assert cloud.n == int(np.count_nonzero(~inside))
