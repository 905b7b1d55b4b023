"""Localization math: sensor poses, the beam axis, the three states, filters, no NaN out."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.skin import DIST_FAULT, DIST_FREE
from skind.config.skin import SensorParams, SkinConfig
from skind.model.kinematics import Kinematics
from skind.perception.layout import ResolvedLayout, resolve_layout
from skind.perception.layout_io import parse_skin_config
from skind.perception.localizer import FREE, POINT, UNKNOWN, Localizer
from skind.perception.self_filter import SphereSelfFilter
from skind.types import ObstacleCloud
from tests.support import JOINTS, Q_HOME, URDF

RNG = np.random.default_rng(7)


def one_sensor_layout(link: str = "panda_link5", floor_z: float | None = None) -> ResolvedLayout:
    cfg = parse_skin_config(
        {
            "rings": [],
            "buses": [{"name": "a", "channel": "x"}],
            "floor_z": floor_z,
            "units": [
                {
                    "id": 1,
                    "bus": "a",
                    "link": link,
                    "mount": {"xyz": [0.03, -0.02, 0.05], "rpy": [0.3, -0.7, 1.1]},
                    "sensors": [{}, {"xyz": [0.0, 0.01, 0.0], "rpy": [0.2, 0.0, 0.0]}],
                }
            ],
        }
    )
    return resolve_layout(cfg)


@functools.cache
def _ring_setup() -> tuple[Kinematics, ResolvedLayout]:
    """A kinematics at q_home and an 8-sensor ring (for hypothesis, which shuns fixtures)."""
    kin = Kinematics(URDF, JOINTS)
    kin.update(Q_HOME)
    lay = resolve_layout(
        parse_skin_config(
            {
                "rings": [{"link": "panda_link3", "bus": "a", "count": 8, "r": 0.07, "z": -0.1}],
                "units": [],
                "buses": [{"name": "a", "channel": "x"}],
            }
        )
    )
    return kin, lay


def fresh(n: int, now: float = 1.0) -> np.ndarray:
    return np.full(n, now)


def test_known_pose_and_reading_give_p_plus_r_R_z(kin: Kinematics) -> None:
    """A reading r of a sensor at pose (p, R) is the point p + r R e_z: the spec's z axis, not
    the Gazebo code's x axis (algorithms.md defect #3)."""
    lay = one_sensor_layout()
    loc = Localizer(lay, kin)
    cloud = ObstacleCloud(8)
    for k in range(5):
        q = Q_HOME + RNG.uniform(-0.5, 0.5, 7)
        kin.update(q)
        raw = np.array([437, 1250], dtype=np.uint16)
        now = 1.0 + 0.001 * k  # a new reading each cycle, measured at this pose
        loc.update(kin, raw, fresh(2, now), now, cloud)
        assert loc.n_placed == 2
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
    cloud = ObstacleCloud(256)
    q = Q_HOME + RNG.uniform(-0.3, 0.3, 7)
    kin.update(q)
    loc.update_poses(kin)
    for i in range(lay.n_sensors):
        T = kin.frame_transform(kin.frame_id(lay.sensor_link[i])) @ lay.sensor_mount[i]
        np.testing.assert_allclose(loc.origins[i], T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(loc.beams[i], T[:3, :3] @ lay.sensor_axis[i], atol=1e-12)
    # the first update places every sensor (one run per link) at the cycle's pose, and
    # update_poses re-places every current reading at the current pose
    raw = np.full(lay.n_sensors, 800, dtype=np.uint16)
    loc.update(kin, raw, fresh(lay.n_sensors), 1.0, cloud)
    assert loc.n_placed == lay.n_sensors
    np.testing.assert_allclose(loc.points, loc.origins + 0.8 * loc.beams, atol=1e-12)
    q2 = Q_HOME + RNG.uniform(-0.3, 0.3, 7)
    kin.update(q2)
    loc.update_poses(kin)
    for i in range(lay.n_sensors):
        T = kin.frame_transform(kin.frame_id(lay.sensor_link[i])) @ lay.sensor_mount[i]
        np.testing.assert_allclose(loc.origins[i], T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(
            loc.points[i], T[:3, 3] + 0.8 * T[:3, :3] @ lay.sensor_axis[i], atol=1e-12
        )


def test_states_point_free_unknown(kin: Kinematics) -> None:
    lay = resolve_layout(
        parse_skin_config(
            {
                "rings": [{"link": "panda_link3", "bus": "a", "count": 8, "r": 0.07, "z": -0.1}],
                "units": [],
                "buses": [{"name": "a", "channel": "x"}],
                "floor_z": None,
            }
        )
    )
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
        min_size=8,
        max_size=8,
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
    # those readings had no pose when they arrived: never published at a later pose
    loc.update(kin, np.array([300, 400], dtype=np.uint16), fresh(2), 1.001, cloud)
    assert cloud.n == 0 and loc.n_placed == 0
    # the next readings, measured at finite joints, are
    loc.update(kin, np.array([300, 400], dtype=np.uint16), fresh(2, 1.002), 1.002, cloud)
    assert cloud.n == 2 and np.all(np.isfinite(cloud.valid_points))
    # a NaN pose mid-run: only the readings that arrive then are lost, not the stored ones
    kin.update(np.full(7, np.nan))
    t_rx = np.array([1.002, 1.003])
    loc.update(kin, np.array([300, 500], dtype=np.uint16), t_rx, 1.003, cloud)
    assert list(cloud.sensor_ids[: cloud.n]) == [0]
    assert np.all(np.isfinite(cloud.valid_points))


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


def _sensor_point(kin: Kinematics, lay: ResolvedLayout, i: int, d: float) -> np.ndarray:
    """Reference: sensor i's point for reading d (m) at the kinematics' current pose."""
    T = kin.frame_transform(kin.frame_id(lay.sensor_link[i])) @ lay.sensor_mount[i]
    out: np.ndarray = T[:3, 3] + d * T[:3, :3] @ lay.sensor_axis[i]
    return out


def test_a_reading_stays_where_it_was_measured_while_the_arm_moves(kin: Kinematics) -> None:
    """A reading describes where the obstacle was when measured: moving the arm afterwards
    moves neither its point nor its sensor's stored pose, until the sensor's next reading."""
    lay = one_sensor_layout()
    loc = Localizer(lay, kin, floor_z=None)
    cloud = ObstacleCloud(8)
    raw = np.array([437, 1250], dtype=np.uint16)
    t_rx = np.array([1.0, 1.0])
    q1 = Q_HOME + RNG.uniform(-0.5, 0.5, 7)
    kin.update(q1)
    loc.update(kin, raw, t_rx, 1.0, cloud)
    at_q1 = [_sensor_point(kin, lay, i, d) for i, d in enumerate((0.437, 1.250))]
    origin_q1 = loc.origins.copy()
    for k in range(1, 4):  # the arm moves on, no new reading (still fresh)
        kin.update(q1 + 0.1 * k)
        loc.update(kin, raw, t_rx, 1.0 + 0.01 * k, cloud)
        assert loc.n_placed == 0
        assert list(loc.state) == [POINT, POINT] and cloud.n == 2
        np.testing.assert_allclose(cloud.valid_points, at_q1, atol=1e-12)
        np.testing.assert_allclose(loc.origins, origin_q1, atol=0)
    # sensor 1 reports again: only it is placed, at the pose of that cycle
    t_rx = np.array([1.0, 1.04])
    loc.update(kin, raw, t_rx, 1.04, cloud)
    assert loc.n_placed == 1
    np.testing.assert_allclose(loc.points[0], at_q1[0], atol=1e-12)
    np.testing.assert_allclose(loc.points[1], _sensor_point(kin, lay, 1, 1.25), atol=1e-12)
    assert cloud.t == 1.04
    # a new code at the same receive time is a new reading too
    raw2 = np.array([600, 1250], dtype=np.uint16)
    loc.update(kin, raw2, t_rx, 1.04, cloud)
    assert loc.n_placed == 1
    np.testing.assert_allclose(loc.points[0], _sensor_point(kin, lay, 0, 0.6), atol=1e-12)
    assert loc.distances[0] == pytest.approx(0.6)
    # once stale, a stored reading is unknown and leaves the cloud
    loc.update(kin, raw2, t_rx, 1.0 + lay.stale_after + 0.001, cloud)
    assert list(loc.state) == [UNKNOWN, POINT] and list(cloud.sensor_ids[: cloud.n]) == [1]


def _reference_state(code: int, age: float, lay: ResolvedLayout, i: int) -> int:
    """The state of sensor i from first principles (the module docstring's three states)."""
    if not age <= lay.stale_after or code == DIST_FAULT:
        return UNKNOWN
    if code == DIST_FREE or code / 1000.0 > lay.max_range[i] + 1e-9:
        return FREE
    return POINT if code / 1000.0 >= lay.min_range[i] - 1e-9 else UNKNOWN


@settings(max_examples=60, deadline=None)
@given(
    steps=st.lists(
        st.tuples(
            st.lists(st.booleans(), min_size=8, max_size=8),  # which sensors report this cycle
            st.lists(
                st.one_of(st.integers(0, 2100), st.just(DIST_FREE), st.just(DIST_FAULT)),
                min_size=8,
                max_size=8,
            ),  # their codes
            st.lists(st.floats(-0.4, 0.4), min_size=7, max_size=7),  # the joints' offsets
            st.one_of(
                st.floats(0.0, 0.05), st.just(0.0), st.floats(-0.05, 0.0), st.just(math.nan)
            ),  # the clock's step (s): on, still, back, NaN
        ),
        min_size=1,
        max_size=16,
    )
)
def test_incremental_localization_matches_a_measurement_time_reference(
    steps: list[tuple[list[bool], list[int], list[float], float]],
) -> None:
    """Any pattern of readings and clock steps: each point is its reading through the pose of
    the cycle it arrived in; states, unknowns and the cloud follow from the current time."""
    kin, lay = _ring_setup()
    try:
        loc = Localizer(lay, kin, floor_z=None)
        cloud = ObstacleCloud(16)
        raw = np.full(8, DIST_FAULT, dtype=np.uint16)
        t_rx = np.full(8, -np.inf)
        ref = np.full((8, 3), np.nan)
        clock = 1.0
        for report, codes, dq, dt in steps:
            now = math.nan if math.isnan(dt) else clock + dt
            if not math.isnan(dt):
                clock = now
            kin.update(Q_HOME + np.array(dq))
            for i in range(8):
                # a new reading: a new code or receive time (the same pair is the same reading)
                if report[i] and not (raw[i] == codes[i] and t_rx[i] == now):
                    raw[i], t_rx[i] = codes[i], now
                    ref[i] = _sensor_point(kin, lay, i, codes[i] / 1000.0)
            loc.update(kin, raw, t_rx, now, cloud)
            received = np.isfinite(t_rx)
            np.testing.assert_allclose(loc.points[received], ref[received], atol=1e-9)
            want = [_reference_state(int(raw[i]), now - t_rx[i], lay, i) for i in range(8)]
            assert list(loc.state) == want
            assert list(loc.unknown_mask) == [w == UNKNOWN for w in want]
            assert loc.n_unknown == want.count(UNKNOWN)
            ids = [i for i in range(8) if want[i] == POINT]
            assert list(cloud.sensor_ids[: cloud.n]) == ids
            assert list(np.flatnonzero(loc.kept)) == ids
            np.testing.assert_allclose(cloud.valid_points, ref[ids], atol=1e-9)
            assert cloud.t == (t_rx[ids].max() if ids else now) or math.isnan(now)
            if ids:
                assert loc.nearest == pytest.approx(raw[ids].min() / 1000.0)
    finally:
        kin.update(Q_HOME)


def test_a_reading_expires_exactly_at_stale_after(kin: Kinematics) -> None:
    """Between new readings the states are kept, yet a reading turns unknown in the first
    cycle in which it is older than stale_after, however the cycles fall."""
    kin.update(Q_HOME)
    lay = one_sensor_layout()
    loc = Localizer(lay, kin, floor_z=None)
    cloud = ObstacleCloud(8)
    raw = np.array([300, 400], dtype=np.uint16)
    t_rx = np.array([2.0, 2.0 + 0.013])
    for k in range(120):
        now = 2.013 + 0.0007 * k
        loc.update(kin, raw, t_rx, now, cloud)
        want = [POINT if now - t <= lay.stale_after else UNKNOWN for t in t_rx]
        assert list(loc.state) == want
        assert cloud.n == want.count(POINT)
        if not cloud.n:
            assert cloud.t == now


def test_the_self_filter_runs_at_measurement_time_only(kin: Kinematics) -> None:
    """A point on the body when measured is dropped; a point measured off the body stays in
    the cloud when the arm later moves onto it (that is contact, not a self-reading)."""
    lay = one_sensor_layout()
    kin.update(Q_HOME)
    big = SphereSelfFilter(kin, [("panda_link5", (0.0, 0.0, 0.0), 0.5)])
    raw = np.array([437, 1250], dtype=np.uint16)
    t_rx = np.array([1.0, 1.0])
    calls: list[int] = []
    radius = [0.0]

    def shrinking(points: np.ndarray) -> np.ndarray:
        calls.append(len(points))
        c = big.centres()[0]
        out: np.ndarray = np.linalg.norm(points - c, axis=1) <= radius[0]
        return out

    loc = Localizer(lay, kin, self_filter=shrinking, floor_z=None)
    cloud = ObstacleCloud(8)
    loc.update(kin, raw, t_rx, 1.0, cloud)  # measured: both points off the (empty) body
    assert calls == [2] and cloud.n == 2
    radius[0] = 5.0  # now the body covers both stored points
    loc.update(kin, raw, t_rx, 1.01, cloud)
    assert calls == [2]  # not evaluated again: no new reading
    assert cloud.n == 2 and list(loc.kept) == [True, True]
    # new readings are filtered when measured, and stay filtered while they are current
    t_rx = np.array([1.02, 1.02])
    loc.update(kin, raw, t_rx, 1.02, cloud)
    assert calls == [2, 2] and cloud.n == 0
    assert list(loc.state) == [POINT, POINT] and not loc.kept.any()
    radius[0] = 0.0
    loc.update(kin, raw, t_rx, 1.03, cloud)
    assert calls == [2, 2] and cloud.n == 0
    # only candidate points reach the filter: free and unknown readings are not points
    raw3 = np.array([DIST_FREE, 437], dtype=np.uint16)
    loc.update(kin, raw3, np.array([1.04, 1.04]), 1.04, cloud)
    assert calls == [2, 2, 1] and list(cloud.sensor_ids[: cloud.n]) == [1]


def test_per_sensor_range_limits(kin: Kinematics) -> None:
    """Units with different sensor limits classify each reading by its own sensor's range."""
    lay = resolve_layout(
        parse_skin_config(
            {
                "rings": [],
                "buses": [{"name": "a", "channel": "x"}],
                "floor_z": None,
                "units": [
                    {
                        "id": 1,
                        "bus": "a",
                        "link": "panda_link5",
                        "mount": {"xyz": [0.0, 0.0, 0.0]},
                        "sensors": [{}, {}],
                        "sensor": {"min_range": 0.05, "max_range": 0.5},
                    },
                    {
                        "id": 2,
                        "bus": "a",
                        "link": "panda_link5",
                        "mount": {"xyz": [0.0, 0.0, 0.0]},
                        "sensors": [{}, {}],
                        "sensor": {"min_range": 0.01, "max_range": 1.0},
                    },
                ],
            }
        )
    )
    assert list(lay.max_range) == [0.5, 0.5, 1.0, 1.0]
    kin.update(Q_HOME)
    loc = Localizer(lay, kin)
    cloud = ObstacleCloud(8)
    raw = np.array([30, 700, 30, 700], dtype=np.uint16)
    loc.update(kin, raw, fresh(4), 1.0, cloud)
    assert list(loc.state) == [UNKNOWN, FREE, POINT, POINT]
    raw = np.array([50, 500, 10, 1001], dtype=np.uint16)
    loc.update(kin, raw, fresh(4, 1.001), 1.001, cloud)
    assert list(loc.state) == [POINT, POINT, POINT, FREE]
    assert list(cloud.sensor_ids[: cloud.n]) == [0, 1, 2]


@pytest.mark.parametrize("uniform", [True, False])
def test_scalar_and_array_placement_agree(
    kin: Kinematics, monkeypatch: pytest.MonkeyPatch, uniform: bool
) -> None:
    """The row-by-row path (few new readings) and the whole-array path give the same poses,
    points, states, filters and cloud, cycle after cycle, with both kinds of range limits."""
    import skind.perception.localizer as localization

    cfg = (
        SkinConfig()
        if uniform
        else SkinConfig().model_copy(
            update={
                "units": (
                    SkinConfig()
                    .units[0]
                    .model_copy(update={"sensor": SensorParams(min_range=0.1, max_range=0.9)}),
                ),
            }
        )
    )
    lay = resolve_layout(cfg)
    assert (len(set(lay.max_range.tolist())) == 1) is uniform
    kin.update(Q_HOME)
    spheres = SphereSelfFilter(kin, [("panda_link5", (0.0, 0.0, -0.1), 0.25)])
    scalar = Localizer(lay, kin, self_filter=spheres, floor_z=0.3)
    array = Localizer(lay, kin, self_filter=spheres, floor_z=0.3)
    c1, c2 = ObstacleCloud(256), ObstacleCloud(256)
    n = lay.n_sensors
    rng = np.random.default_rng(3)
    raw = rng.integers(0, 2200, n).astype(np.uint16)
    t_rx = np.full(n, -np.inf)
    try:
        for k in range(40):
            now = 0.001 * k
            q = Q_HOME + rng.uniform(-0.3, 0.3, 7)
            if k == 17:
                q[:] = np.nan
            kin.update(q)
            new = rng.choice(n, int(rng.integers(1, 20)), replace=False)
            raw[new] = rng.choice([50, 300, 1200, 2100, DIST_FREE, DIST_FAULT, 10], new.size)
            t_rx[new] = now
            scalar.update(kin, raw, t_rx, now, c1)
            with monkeypatch.context() as m:
                m.setattr(localization, "_SCALAR_MAX", 0)  # every placement array-wise
                array.update(kin, raw, t_rx, now, c2)
            for name in ("origins", "beams", "points", "distances"):
                np.testing.assert_allclose(
                    getattr(scalar, name), getattr(array, name), atol=1e-12, equal_nan=True
                )
            for name in ("state", "unknown_mask", "kept"):
                np.testing.assert_array_equal(getattr(scalar, name), getattr(array, name))
            assert c1.n == c2.n and c1.t == c2.t and scalar.n_placed == array.n_placed
            np.testing.assert_array_equal(c1.sensor_ids[: c1.n], c2.sensor_ids[: c2.n])
            np.testing.assert_allclose(c1.valid_points, c2.valid_points, atol=1e-12)
    finally:
        kin.update(Q_HOME)
