"""The emulated skin end to end: real pybullet world, real python-can virtual buses, the real
decoder and the localizer, all in simulated time."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import can
import numpy as np
import pybullet as pb
import pytest

from drivers.skin_can import DIST_FAULT, FrameType, encode_prox, split_id
from hal.sim.emulator import EmulatedUnit, SkinEmulator, open_emulator_buses
from hal.sim.world import SimWorld
from hal.skin import SkinSource
from skind.config import BodyConfig
from skind.config.skin import SkinConfig
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics, resolve_urdf
from skind.perception.layout import ResolvedLayout, resolve_layout
from skind.perception.localizer import POINT, UNKNOWN, Localizer
from skind.perception.self_filter import layout_self_filter
from skind.perception.source import make_skin_source
from skind.runtime.simulation import emulated_units, make_emulator, sensing_proxy
from skind.types import ObstacleCloud
from tests.support import JOINTS, Q_HOME, SIM_URDF

DT = 0.001
SPHERE_C = np.array([0.0, 0.40, 0.60])
SPHERE_R = 0.12


class Rig:
    """World + emulator -> virtual buses -> skin source -> localizer (with the daemon's self
    filter), stepped in sim time."""

    def __init__(
        self,
        world: SimWorld,
        kin: Kinematics,
        cfg: SkinConfig,
        stale_after: float | None = None,
        **emu_kwargs: Any,
    ) -> None:
        self.world = world
        self.kin = kin
        self.layout: ResolvedLayout = resolve_layout(cfg)
        self.source: SkinSource = make_skin_source(self.layout, stale_after)
        self.source.open()
        buses = open_emulator_buses([b.channel for b in self.layout.buses])
        self.emu = SkinEmulator(
            world,
            emulated_units(self.layout, world.link_index),
            buses,
            owns_buses=True,
            **emu_kwargs,
        )
        self.body = BodyModel(kin, BodyConfig())
        self.loc = Localizer(
            self.layout, kin, self_filter=layout_self_filter(self.body, BodyConfig(), self.layout)
        )
        self.cloud = ObstacleCloud(256)
        self.t = 0.0
        self.q = Q_HOME.copy()

    def step(self, q: np.ndarray | None = None) -> None:
        """One cycle at t: set the joints, tick the emulator, receive, localize."""
        if q is not None:
            self.q = np.asarray(q, float)
        self.world.set_joints(self.q.tolist())
        self.emu.tick(self.t)
        self.source.poll(self.t)
        self.kin.update(self.q)
        self.body.update(self.kin)
        self.loc.update(self.kin, self.source.raw_mm, self.source.t_rx, self.t, self.cloud)
        self.t = round(self.t + DT, 9)

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / DT)):
            self.step()

    def close(self) -> None:
        self.emu.close()
        self.source.close()


@pytest.fixture
def rig(world: SimWorld, kin: Kinematics, skin_cfg: SkinConfig, rays: str) -> Iterator[Rig]:
    r = Rig(world, kin, skin_cfg, seed=3, rays=rays)
    try:
        yield r
    finally:
        r.close()


def test_pybullet_link_frames_match_pinocchio(rig: Rig) -> None:
    """The emulator casts from the URDF link frames (getLinkState 4/5), the frames pinocchio
    places; the inertial frames (0/1) would be off by centimetres on the Panda."""
    w = rig.world
    for _ in range(4):
        q = Q_HOME + np.random.default_rng(1).uniform(-0.6, 0.6, 7)
        w.set_joints(q.tolist())
        rig.kin.update(q)
        origins, beams = rig.emu.sensor_poses()  # unit order == global order in this layout
        rig.loc.update_poses(rig.kin)
        np.testing.assert_allclose(origins, rig.loc.origins, atol=1e-6)
        np.testing.assert_allclose(beams, rig.loc.beams, atol=1e-6)
        st = pb.getLinkState(
            w.robot,
            w.link_index["panda_link5"],
            computeForwardKinematics=1,
            physicsClientId=w.client,
        )
        assert np.linalg.norm(np.subtract(st[0], st[4])) > 0.05  # inertial != link frame


def test_sphere_points_lie_on_its_surface_in_the_base_frame_while_moving(rig: Rig) -> None:
    rig.world.add_sphere(SPHERE_R, SPHERE_C.tolist())
    errors: list[float] = []
    stored: list[float] = []
    sensors: set[int] = set()
    for _ in range(1200):
        now = rig.t
        q = Q_HOME + np.array(
            [
                0.25 * np.sin(2 * np.pi * 0.6 * now),
                0.0,
                0.0,
                0.2 * np.sin(2 * np.pi * 0.4 * now),
                0.0,
                0.0,
                0.0,
            ]
        )
        rig.step(q)
        c = rig.cloud
        assert np.all(np.isfinite(c.valid_points))
        for i in range(c.n):
            sid = int(c.sensor_ids[i])
            if rig.source.t_rx[sid] == now:
                # measured this cycle, at this cycle's pose: compare with the true sphere
                errors.append(float(np.linalg.norm(c.points[i] - SPHERE_C) - SPHERE_R))
                sensors.add(sid)
            else:
                # measured in an earlier cycle: the arm moved on, the sphere did not, so the
                # point must still be on its surface (it was placed at measurement time)
                stored.append(float(np.linalg.norm(c.points[i] - SPHERE_C) - SPHERE_R))
    err = np.array(errors)
    sigma = rig.layout.noise_sigma[0]
    res = rig.layout.resolution[0]
    assert len(err) > 100 and len(sensors) >= 8
    assert np.max(np.abs(err)) <= 5 * sigma + res  # every point on the surface within noise
    assert abs(err.mean()) < 0.5 * sigma  # unbiased
    assert 0.5 * sigma < err.std() < 1.5 * sigma  # spread is the configured noise
    # ... indeed exactly where it was when it arrived: each stored point's error is one of
    # the errors measured on arrival (re-projecting it through the moving arm would not be)
    assert len(stored) > 10 * len(errors)
    assert set(stored) <= set(errors)
    assert rig.loc.n_unknown == 0


#: poses the arm holds in the self-filter test: the ready pose, reaching out low, turned left,
#: folded back (the hand's back-facing sensors see the upper arm or the base in some of them)
HOLD_POSES = (
    Q_HOME,
    np.array([0.0, 0.3, 0.0, -2.0, 0.0, 2.4, 0.785]),
    np.array([0.8, 0.1, -0.2, -1.4, 0.0, 1.5, 1.2]),
    np.array([0.0, -0.5, 0.0, -2.8, 0.0, 2.5, 0.785]),
)


def test_sensors_that_see_the_robot_read_it_and_publish_nothing(rig: Rig) -> None:
    """A beam that meets the arm's own body gives a valid reading (POINT, the arm's surface)
    that the self filter keeps out of the cloud, in every held pose; no obstacle, no point.
    (The other POINT readings are the floor, below ``floor_z``.)"""
    seeing: set[int] = set()
    for q in HOLD_POSES:
        rig.step(q)
        rig.run(0.1)  # every sensor reports at least twice at this pose
        assert rig.loc.n_unknown == 0
        assert rig.cloud.n == 0, f"points {rig.cloud.valid_points} published at rest, q={q}"
        floor_z = rig.layout.floor_z
        assert floor_z is not None
        point = np.flatnonzero((rig.loc.state == POINT) & (rig.loc.points[:, 2] > floor_z))
        seeing.update(int(i) for i in point)
        # each such reading is the robot's surface: within the grown capsules, as filtered
        assert rig.loc.self_filter is not None
        assert rig.loc.self_filter(rig.loc.points[point]).all()
    assert seeing  # the test covers sensors that do see the robot


def test_silencing_a_unit_makes_exactly_its_sensors_unknown_after_stale_after(rig: Rig) -> None:
    rig.run(0.1)
    assert rig.loc.n_unknown == 0
    unit = rig.layout.units[7]
    k = rig.emu.unit_index(unit.bus, unit.unit_id)
    t_silent = rig.t
    rig.emu.silent_units.add(k)
    stale = rig.layout.stale_after
    # its last frame left at most one PROX period (20 ms) before: still valid before 40 ms
    while rig.t < t_silent + stale - 0.020 - 1e-9:
        rig.step()
        assert rig.loc.n_unknown == 0
    while rig.t <= t_silent + stale + 1e-9:
        rig.step()
    expected = list(unit.sensors)
    assert list(np.flatnonzero(rig.loc.unknown_mask)) == expected
    assert rig.loc.unknown_count_for(unit.sensors) == unit.n_sensors
    assert np.all(rig.loc.state[expected] == UNKNOWN)
    # the unit comes back: fresh again within one period
    rig.emu.silent_units.clear()
    rig.run(0.025)
    assert rig.loc.n_unknown == 0


def test_a_quiet_bus_turns_all_its_sensors_unknown(rig: Rig) -> None:
    rig.run(0.05)
    rig.emu.quiet_buses.add(1)
    rig.run(0.1)
    on_bus1 = np.flatnonzero(rig.layout.sensor_bus == 1)
    assert list(np.flatnonzero(rig.loc.unknown_mask)) == list(on_bus1)
    assert rig.source.quiet_buses(rig.t - DT) == [rig.layout.buses[1].name]


def test_stuck_sensor_reads_fault_and_is_unknown(rig: Rig) -> None:
    rig.emu.stuck_sensors.add(40)
    rig.run(0.15)
    assert rig.source.raw_mm[40] == DIST_FAULT
    assert list(np.flatnonzero(rig.loc.unknown_mask)) == [40]
    unit = rig.layout.units[int(rig.layout.sensor_unit[40])]
    state, flags, _ = rig.source.status(unit.bus, unit.unit_id)
    assert state == 0 and flags & 1


def test_drop_and_corrupt_knobs_show_in_the_decoder_counters(
    world: SimWorld, kin: Kinematics, skin_cfg: SkinConfig
) -> None:
    # a long stale window so every counter gap is checked (a 3-frame gap at 50 Hz > 60 ms)
    rig = Rig(world, kin, skin_cfg, stale_after=10.0, seed=11)
    try:
        # a clean head: every stream's first frame arrives (losses before it are invisible)
        rig.run(0.15)
        rig.emu.drop_rate, rig.emu.corrupt_rate = 0.05, 0.03
        rig.run(0.5)
        # a clean tail: every stream sends again, so losses at the end are seen as gaps too
        rig.emu.drop_rate = rig.emu.corrupt_rate = 0.0
        rig.run(0.25)
        s = rig.emu.stats
        c = rig.source.counters()
        assert s.dropped > 20 and s.corrupted > 10
        assert c.frames == s.frames
        assert c.crc == s.corrupted
        assert c.accepted == s.frames - s.corrupted
        assert c.lost == s.dropped + s.corrupted
        assert c.dropped == c.crc  # nothing else is wrong with the frames
    finally:
        rig.close()


def test_no_faults_means_clean_counters_and_staggered_frames(rig: Rig) -> None:
    listen = can.Bus(rig.layout.buses[0].channel, interface="virtual")
    try:
        per_tick: list[int] = []
        frames: list[can.Message] = []
        for _ in range(200):
            rig.step()
            got = 0
            while (m := listen.recv(0.0)) is not None:
                frames.append(m)
                got += 1
            per_tick.append(got)
        # the bus's PROX banks and STATUS frames (1,260 frames/s with the default layout):
        # about 1.3 per 1 ms cycle, never a burst of a whole cycle
        on_bus = [u for u in rig.layout.units if u.bus == 0]
        status = rig.layout.rates.status_rate_hz
        rate = sum(u.prox_rate_hz * ((u.n_sensors + 2) // 3) + status for u in on_bus)
        assert sum(per_tick) == pytest.approx(rate * 0.2, rel=0.03)
        assert max(per_tick) <= 6
        c = rig.source.counters()
        assert c.dropped == 0 and c.lost == 0 and c.accepted == c.frames
        # the emulator's PROX bytes are exactly what the codec builds, stamped with sim time
        for m in frames:
            ftype, unit = split_id(m.arbitration_id)
            if ftype == FrameType.PROX:
                bank, ctr = m.data[6] >> 4, m.data[6] & 0xF
                d = [int.from_bytes(m.data[i : i + 2], "little") for i in (0, 2, 4)]
                assert bytes(m.data) == encode_prox(unit, bank, ctr, d)
            assert m.timestamp == pytest.approx(round(m.timestamp, 3), abs=1e-9)
    finally:
        listen.shutdown()


def test_imu_of_a_static_unit_reads_gravity_in_its_frame(
    world: SimWorld, kin: Kinematics, skin_cfg: SkinConfig
) -> None:
    rig = Rig(world, kin, skin_cfg, imu_streaming=True)
    try:
        rig.run(0.05)
        kin.update(Q_HOME)
        for u in rig.layout.units:
            accel, gyro, t = rig.source.imu(u.bus, u.unit_id)
            assert t > 0.0
            R = (kin.frame_transform(kin.frame_id(u.link)) @ u.mount)[:3, :3]
            np.testing.assert_allclose(accel, R.T @ np.array([0.0, 0.0, 9.81]), atol=2e-3)
            np.testing.assert_allclose(gyro, 0.0, atol=1e-3)
            assert np.linalg.norm(accel) == pytest.approx(9.81, abs=2e-3)
    finally:
        rig.close()


def test_imu_of_a_spinning_arm_has_centripetal_and_rate(
    world: SimWorld, kin: Kinematics, skin_cfg: SkinConfig
) -> None:
    """Joint 1 at a constant 1 rad/s: every unit turns at w = (0, 0, 1) and feels -w^2 r_perp."""
    rig = Rig(world, kin, skin_cfg, imu_streaming=True)
    w = 1.0
    try:
        for k in range(60):
            rig.step(Q_HOME + np.array([w * k * DT, 0, 0, 0, 0, 0, 0]))
        for u in rig.layout.units:
            accel, gyro, t = rig.source.imu(u.bus, u.unit_id)
            # a sample sent at t describes the unit one IMU period (10 ms) earlier
            qs = Q_HOME + np.array([w * (t - 0.010), 0, 0, 0, 0, 0, 0])
            kin.update(qs)
            T = kin.frame_transform(kin.frame_id(u.link)) @ u.mount
            R, p = T[:3, :3], T[:3, 3]
            a = -w * w * np.array([p[0], p[1], 0.0])
            np.testing.assert_allclose(gyro, R.T @ np.array([0.0, 0.0, w]), atol=2e-3)
            np.testing.assert_allclose(accel, R.T @ (a + np.array([0.0, 0.0, 9.81])), atol=2e-3)
    finally:
        rig.close()


def test_make_emulator_from_the_configuration(world: SimWorld, skin_cfg: SkinConfig) -> None:
    cfg = skin_cfg.model_copy(
        update={
            "seed": 4,
            "rates": skin_cfg.rates.model_copy(update={"imu_streaming": True}),
            "emulator": skin_cfg.emulator.model_copy(update={"drop_rate": 0.1}),
        }
    )
    layout = resolve_layout(cfg)
    src = make_skin_source(layout)
    src.open()
    emu = make_emulator(layout, world, cfg)
    try:
        assert emu.imu_streaming and emu.drop_rate == 0.1 and emu.owns_buses
        assert len(emu.units) == len(layout.units) and len(emu.buses) == 2
        for k in range(30):
            emu.tick(k * DT)
        src.poll(0.03)
        assert src.counters().accepted > 0 and emu.stats.dropped > 0
    finally:
        emu.close()
        src.close()


def test_readings_follow_the_links_of_a_dynamic_world(
    skin_cfg: SkinConfig, kin: Kinematics, rays: str
) -> None:
    """The emulator's rays follow pybullet's own link transforms: after physics steps (the
    ``world`` mode, not teleported joints) its readings match world-frame ray casts from the
    sensors' URDF-frame poses at the real world, robot meshes included, whether it casts there
    or in the sensing world (to a mm: poses are float32 in pybullet and Bullet's convex casts
    stop up to about a millimetre short of a surface, more along a grazing ray, where the
    sensing world's closed forms are exact, hence the 2 % allowance)."""
    import dataclasses

    layout = resolve_layout(skin_cfg)
    world = SimWorld(resolve_urdf(SIM_URDF), JOINTS, Q_HOME.tolist(), kinematic=False)
    if rays == "sensing":
        world.enable_sensing(sensing_proxy(BodyConfig(), kin, world.link_index))
    listen = [can.Bus(b.channel, interface="virtual") for b in layout.buses]
    emu: SkinEmulator | None = None
    try:
        world.add_sphere(SPHERE_R, SPHERE_C.tolist())
        world.add_box((0.2, 0.2, 0.02), (0.4, 0.0, 0.3))
        units = [
            dataclasses.replace(u, noise_sigma=np.zeros(u.n_sensors))
            for u in emulated_units(layout, world.link_index)
        ]
        emu = SkinEmulator(
            world,
            units,
            open_emulator_buses([b.channel for b in layout.buses]),
            owns_buses=True,
            rays=rays,
        )
        assert emu.rays == rays

        def cast(o: np.ndarray, e: np.ndarray) -> tuple[int, float]:
            # the real world, meshes and all: what either kind of emulator must report
            h = pb.rayTestBatch([o.tolist()], [e.tolist()], physicsClientId=world.client)[0]
            return int(h[0]), float(h[2])

        row_of = {}
        row = 0
        for u in emu.units:
            row_of[(u.bus, u.unit_id)] = (row, u)
            row += u.n_sensors
        diffs: list[int] = []
        free = grazing = 0
        for k in range(300):
            world.command_velocity([0.8, -0.5, 0.6, 0.7, -0.9, 0.8, 1.2], [87.0] * 7)
            world.step()
            emu.tick(k * DT)
            origins, beams = emu.sensor_poses()
            for b, bus in enumerate(listen):
                while (m := bus.recv(0.0)) is not None:
                    ftype, uid = split_id(m.arbitration_id)
                    if ftype != FrameType.PROX:
                        continue
                    first, u = row_of[(b, uid)]
                    bank = m.data[6] >> 4
                    for s in range(3 * bank, min(3 * bank + 3, u.n_sensors)):
                        j = 2 * (s - 3 * bank)
                        code = int.from_bytes(m.data[j : j + 2], "little")
                        o, e = origins[first + s], beams[first + s] * u.max_range[s]
                        body, frac = cast(o, o + e)
                        if body < 0 or code == 0xFFFF:
                            if code == 0xFFFF and body < 0:
                                free += 1
                            else:
                                grazing += 1  # a hit for one, a miss for the other
                            continue
                        d = min(
                            max(round(frac * u.max_range[s], 3), u.min_range[s]), u.max_range[s]
                        )
                        diffs.append(abs(code - round(d * 1000)))
        err = np.array(diffs)
        assert len(err) > 300 and free > 300
        assert np.mean(err <= 1) >= 0.98 and np.median(err) == 0 and np.mean(err) < 0.1
        assert grazing <= 0.002 * (len(err) + free)
    finally:
        if emu is not None:
            emu.close()
        for bus in listen:
            bus.shutdown()
        world.close()


@pytest.mark.parametrize("fov_deg", [0.0, 25.0])
def test_field_of_view_sees_an_off_axis_target_at_its_nearest_range(
    world: SimWorld, kin: Kinematics, skin_cfg: SkinConfig, fov_deg: float, rays: str
) -> None:
    """A small sphere 7° off a sensor's beam: a pencil beam misses it; a 25° cone reports it
    at its nearest range, never farther than the sphere's surface along the cone."""
    r = Rig(world, kin, skin_cfg, seed=1, fov=np.radians(fov_deg), fov_rays=6, rays=rays)
    try:
        r.run(0.05)
        # a forearm sensor that reads free space at rest
        s = next(
            i
            for i in range(r.layout.n_sensors)
            if r.layout.sensor_link[i] == "panda_link5" and r.source.raw_mm[i] == 0xFFFF
        )
        o, a = r.loc.origins[s].copy(), r.loc.beams[s].copy()
        u = np.cross(a, [0.0, 0.0, 1.0])
        u /= np.linalg.norm(u)
        centre = o + 0.30 * (np.cos(np.radians(7.0)) * a + np.sin(np.radians(7.0)) * u)
        world.add_sphere(0.03, centre.tolist())  # 5.7° seen from the sensor
        r.run(0.05)
        code = int(r.source.raw_mm[s])
        if fov_deg == 0.0:
            assert code == 0xFFFF  # free: the beam passes beside the sphere
        else:
            d = code / 1000.0
            assert 0.30 - 0.03 - 0.01 <= d <= 0.30 - 0.03 + 0.02
            assert s in r.cloud.sensor_ids[: r.cloud.n]
    finally:
        r.close()


def test_a_unit_on_the_base_link_measures_from_the_base_urdf_frame(
    world: SimWorld, tag: str, rays: str
) -> None:
    """The base's URDF frame is the world origin (pybullet's base pose is its inertial frame,
    5 cm higher on the Panda): a sensor 0.1 m up the base, looking along +x at a sphere whose
    near side is 0.3 m away, reads 300 mm in either world."""
    mount = np.eye(4)
    mount[:3, :3] = [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]  # sensor z = base x
    mount[:3, 3] = (0.2, 0.0, 0.1)
    unit = EmulatedUnit(
        unit_id=9,
        bus=0,
        link_index=world.link_index["panda_link0"],
        mount=np.eye(4),
        sensor_mounts=mount[None],
        sensor_axis=np.array([[0.0, 0.0, 1.0]]),
        min_range=np.array([0.02]),
        max_range=np.array([2.0]),
        resolution=np.array([0.001]),
        noise_sigma=np.array([0.0]),
        first_index=0,
    )
    assert unit.link_index == -1
    world.add_sphere(0.1, (0.6, 0.0, 0.1))
    channel = f"base-{tag}"
    listen = can.Bus(channel, interface="virtual")
    emu = SkinEmulator(world, [unit], open_emulator_buses([channel]), owns_buses=True, rays=rays)
    try:
        origins, beams = emu.sensor_poses()
        np.testing.assert_allclose(origins[0], (0.2, 0.0, 0.1), atol=1e-9)
        np.testing.assert_allclose(beams[0], (1.0, 0.0, 0.0), atol=1e-9)
        emu.tick(0.0)
        codes = []
        while (m := listen.recv(0.0)) is not None:
            if split_id(m.arbitration_id)[0] == FrameType.PROX:
                codes.append(int.from_bytes(m.data[0:2], "little"))
        assert codes and abs(codes[0] - 300) <= 1
    finally:
        emu.close()
        listen.shutdown()


def test_sensing_rays_need_a_sensing_world(skin_cfg: SkinConfig) -> None:
    bare = SimWorld(resolve_urdf(SIM_URDF), JOINTS, Q_HOME.tolist(), kinematic=True)
    try:
        layout = resolve_layout(skin_cfg)
        with pytest.raises(ValueError, match="sensing world"):
            SkinEmulator(bare, emulated_units(layout, bare.link_index), [], rays="sensing")
        with pytest.raises(ValueError, match="rays must be"):
            SkinEmulator(bare, [], [], rays="bullet")
        assert SkinEmulator(bare, [], []).rays == "meshes"  # auto: the meshes without one
    finally:
        bare.close()


def test_sensing_world_reads_what_the_meshes_read(
    world: SimWorld, skin_cfg: SkinConfig, tag: str
) -> None:
    """Two emulators, one casting in the sensing world, one at the robot's meshes, along the same
    motion among a moving sphere, a box and the floor, noise and faults alike: the same frames
    but for Bullet's tolerance (its convex casts stop up to about a millimetre short of a
    surface): nearly every reading equal, the rest within a few mm or a grazing hit/miss. Only
    the rays the proxy's capsules may stop are cast again at the meshes."""
    import math

    layout = resolve_layout(skin_cfg)
    # around the arm, never touched by it (a sensor inside an obstacle reads what Bullet's
    # convex cast happens to report, see SensingWorld)
    sphere = world.add_sphere(0.12, (0.0, 0.75, 0.60))
    world.add_box((0.3, 0.3, 0.02), (0.45, 0.0, 0.02))
    units = emulated_units(layout, world.link_index)
    emus: list[SkinEmulator] = []
    listen: list[list[can.BusABC]] = []
    try:
        for mode in ("sensing", "meshes"):
            channels = [f"{b.channel}-{mode}" for b in layout.buses]
            listen.append([can.Bus(c, interface="virtual") for c in channels])
            emus.append(
                SkinEmulator(
                    world,
                    units,
                    open_emulator_buses(channels),
                    owns_buses=True,
                    seed=5,
                    fov=math.radians(25.0),
                    fov_rays=4,
                    rays=mode,
                )
            )
            emus[-1].stuck_sensors.add(17)
        codes: list[list[int]] = [[], []]
        for k in range(1500):
            t = k * DT
            q = Q_HOME + 0.5 * np.sin(np.arange(7) * 0.7 + t * 2.0)
            world.set_joints(q.tolist())
            world.move_obstacle(sphere, (0.3 * np.sin(t), 0.75, 0.6))
            if k % 10 == 0:
                assert world.min_clearance() > 0.0
            for i, emu in enumerate(emus):
                emu.tick(t)
                for bus in listen[i]:
                    while (m := bus.recv(0.0)) is not None:
                        if split_id(m.arbitration_id)[0] == FrameType.PROX:
                            codes[i] += [
                                int.from_bytes(m.data[j : j + 2], "little") for j in (0, 2, 4)
                            ]
        a, b = np.array(codes[0]), np.array(codes[1])
        assert len(a) == len(b) > 10000
        same = a == b
        close = same | ((a < 0xFFFE) & (b < 0xFFFE) & (np.abs(a - b) <= 3))
        assert same.mean() > 0.99 and close.mean() > 0.999
        assert np.sum(b < 0xFFFE) > 0.2 * len(b)  # plenty of hits: robot, sphere, box, floor
        s = emus[0].stats
        assert 0 < s.recast < 0.2 * s.rays and s.rays == emus[1].stats.rays
    finally:
        for emu in emus:
            emu.close()
        for buses in listen:
            for bus in buses:
                bus.shutdown()
