"""The skin layout: the default 162 sensors, bus loads, mounts, no self-sight at rest."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest

from hal.sim.world import SimWorld
from skind.config.skin import BITS_PER_FRAME, DEFAULT_RINGS, DEFAULT_UNITS, SkinConfig, SkinRates
from skind.errors import ConfigError
from skind.perception.layout import cylindrical_matrix, resolve_layout
from skind.perception.layout_io import load_skin_config, parse_skin_config


def test_default_layout_has_162_sensors_on_small_units() -> None:
    r = resolve_layout(SkinConfig())
    assert r.n_sensors == 162
    # 14 ring units, 5 on the hand, 2 on the wrist, 2 on the elbow, 1 on the forearm
    assert len(r.units) == 24
    assert sum(u.n_sensors for u in r.units) == 162
    assert all(3 <= u.n_sensors <= 12 for u in r.units)  # realistic boards, far below 48
    links = {f"panda_link{i}" for i in range(1, 8)} | {"panda_hand"}
    assert {link for link in r.sensor_link} == links
    assert sum(1 for link in r.sensor_link if link == "panda_hand") == 29
    for b in r.buses:  # ids unique per bus
        ids = [r.units[u].unit_id for u in b.units]
        assert len(ids) == len(set(ids))
    # global indices are contiguous per unit, slots run 0..n-1
    for u in r.units:
        rows = slice(u.first_index, u.first_index + u.n_sensors)
        assert list(r.sensor_unit[rows]) == [u.index] * u.n_sensors
        assert list(r.sensor_slot[rows]) == list(range(u.n_sensors))
    assert len(DEFAULT_RINGS) == 13


def test_bus_load_is_computed_from_the_layout() -> None:
    r = resolve_layout(SkinConfig())
    assert [b.name for b in r.buses] == ["skin0", "skin1"]
    for b in r.buses:
        banks = sum(r.units[u].n_banks for u in b.units)
        frames = banks * 50.0 + len(b.units) * 10.0
        assert b.frames_per_s == pytest.approx(frames)
        assert b.load == pytest.approx(frames * BITS_PER_FRAME / 1e6)
        assert b.load_imu == pytest.approx((frames + len(b.units) * 200.0) * BITS_PER_FRAME / 1e6)
        assert b.load_imu < 0.70  # IMU calibration fits on every default bus
    # 61 banks at 50 Hz: 3,050 PROX frames/s for 162 sensors (the spec's 2,700 plus the banks
    # that the units of 4, 5, 7 and 10 sensors leave partly empty)
    assert sum(r.units[u].n_banks for b in r.buses for u in b.units) == 61
    assert sum(r.units[u].n_sensors for b in r.buses for u in b.units) == 162


def test_layout_over_70_percent_is_refused_naming_bus_and_load() -> None:
    one_bus = SkinConfig(
        rings=tuple(ring.model_copy(update={"bus": "skin0"}) for ring in DEFAULT_RINGS),
        units=tuple(unit.model_copy(update={"bus": "skin0"}) for unit in DEFAULT_UNITS),
        rates=SkinRates(imu_streaming=True),
    )
    # the whole skin on one bus: 3,050 PROX (61 banks) + 24 x 10 STATUS + 24 x 200 IMU
    # frames/s, 130 bit, at 1 Mbit/s
    expected = (3050 + 240 + 4800) * 130 / 1e6
    with pytest.raises(ConfigError) as info:
        resolve_layout(one_bus, path="skin.toml")
    err = info.value
    assert err.key == "skin.buses[0]"
    assert err.path == "skin.toml"
    assert "'skin0'" in err.problem
    assert f"{100 * expected:.1f} %" in err.problem  # 105.2 %
    assert "70 %" in err.problem
    # the same buses without IMU streaming fit
    ok = resolve_layout(one_bus.model_copy(update={"rates": SkinConfig().rates}))
    assert ok.buses[0].load == pytest.approx(3290 * 130 / 1e6)


def test_cylindrical_mount_points_radially_outward() -> None:
    for theta in np.linspace(-3.0, 3.0, 7):
        T = cylindrical_matrix(0.07, float(theta), -0.1, x0=0.01, y0=-0.02)
        np.testing.assert_allclose(
            T[:3, 3], [0.01 + 0.07 * math.cos(theta), -0.02 + 0.07 * math.sin(theta), -0.1]
        )
        np.testing.assert_allclose(T[:3, 2], [math.cos(theta), math.sin(theta), 0.0], atol=1e-12)
        np.testing.assert_allclose(T[:3, 0], [0.0, 0.0, 1.0], atol=1e-12)
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    # a cylinder frame about the link's -y axis: "outward" is perpendicular to -y
    T = cylindrical_matrix(0.07, 0.3, 0.1, frame_rpy=(math.pi / 2, 0.0, 0.0))
    assert T[:3, 2] @ np.array([0.0, -1.0, 0.0]) == pytest.approx(0.0, abs=1e-12)
    assert T[:3, 3] @ np.array([0.0, -1.0, 0.0]) == pytest.approx(0.1)


def test_explicit_units_and_errors(tmp_path: Path) -> None:
    cfg = parse_skin_config(
        {
            "rings": [],
            "buses": [{"name": "a", "channel": "x"}],
            "units": [
                {
                    "id": 3,
                    "bus": "a",
                    "link": "panda_link5",
                    "mount": {"r": 0.07, "theta": 0.5, "z": -0.2},
                    "sensors": [{"xyz": [0.0, 0.01, 0.0]}, {"xyz": [0.0, -0.01, 0.0]}],
                },
                {
                    "id": 4,
                    "bus": "a",
                    "link": "panda_link7",
                    "mount": {"xyz": [0.0, 0.06, 0.08], "rpy": [-math.pi / 2, 0.0, 0.0]},
                },
            ],
        }
    )
    r = resolve_layout(cfg, links={"panda_link5", "panda_link7"})
    assert r.n_sensors == 3
    u = r.units[0]
    np.testing.assert_allclose(
        r.sensor_mount[1],
        u.mount @ np.array([[1, 0, 0, 0], [0, 1, 0, -0.01], [0, 0, 1, 0], [0, 0, 0, 1.0]]),
    )
    # a pose mount with roll -90 deg looks along the link's +y
    np.testing.assert_allclose(r.sensor_mount[2][:3, 2], [0.0, 1.0, 0.0], atol=1e-12)
    with pytest.raises(ConfigError, match=r"skin\.units\[0\]\.link.*'panda_link5'"):
        resolve_layout(cfg, links={"panda_link7"})
    dup = cfg.model_copy(update={"units": (cfg.units[0], cfg.units[0])})
    with pytest.raises(ConfigError, match=r"units\[1\]\.id: unit id 3 is used twice on bus 'a'"):
        resolve_layout(dup)
    with pytest.raises(ConfigError) as info:
        parse_skin_config(
            {"rings": [{"link": "panda_link1", "bus": "nope", "count": 3, "r": 0.07, "z": 0.0}]},
            "f.toml",
        )
    assert info.value.path == "f.toml" and "nope" in info.value.problem
    bad = tmp_path / "bad.toml"
    bad.write_text("[skin]\nstale_after = -1\n")
    with pytest.raises(ConfigError) as info:
        load_skin_config(bad)
    assert info.value.key == "skin.stale_after" and info.value.path == str(bad)


def test_no_sensor_sees_the_robot_near_at_rest_and_origins_sit_on_the_hull(
    world: SimWorld,
) -> None:
    """At q_home, no beam meets the robot within 0.25 m (a sensor sees the space around its
    own link; the back of the hand looks towards the upper arm, 0.3 m away, whose own skin
    covers it); every sensor origin lies outside its link's pybullet collision hull, at most
    25 mm from it."""
    r = resolve_layout(SkinConfig())
    c = world.client
    origins = np.zeros((r.n_sensors, 3))
    beams = np.zeros((r.n_sensors, 3))
    for i in range(r.n_sensors):
        link = world.link_index[r.sensor_link[i]]
        st = pb.getLinkState(world.robot, link, computeForwardKinematics=1, physicsClientId=c)
        R = np.array(pb.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        T = r.sensor_mount[i]
        origins[i] = R @ T[:3, 3] + st[4]
        beams[i] = R @ T[:3, :3] @ r.sensor_axis[i]
    ends = origins + beams * r.max_range[:, None]
    hits = pb.rayTestBatch(origins.tolist(), ends.tolist(), physicsClientId=c)
    near = [i for i, h in enumerate(hits) if h[0] == world.robot and h[2] * r.max_range[i] < 0.25]
    assert near == [], f"sensors {near} see the robot's own body within 0.25 m at rest"
    # from 50 mm outside, towards the link: the surface is met at or behind the origin
    start = origins + 0.05 * beams
    stop = origins - 0.05 * beams
    back = pb.rayTestBatch(start.tolist(), stop.tolist(), physicsClientId=c)
    for i, h in enumerate(back):
        assert h[0] == world.robot, f"sensor {i}: no surface behind it"
        assert h[1] == world.link_index[r.sensor_link[i]], f"sensor {i}: wrong link behind it"
        gap = 0.1 * h[2] - 0.05  # from the origin back to the surface along the beam
        assert 0.001 <= gap <= 0.025, f"sensor {i}: {1000 * gap:.1f} mm from the hull"
