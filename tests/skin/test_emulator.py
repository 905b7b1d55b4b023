"""The emulated skin end to end: real pybullet world, real python-can virtual buses, the real
decoder and the localizer, all in simulated time."""

from __future__ import annotations

from collections.abc import Iterator

import can
import numpy as np
import pybullet as pb
import pytest

from drivers.skin_can import DIST_FAULT, FrameType, encode_prox, split_id
from hal.sim_world import SimWorld
from hal.skin import SkinSource
from hal.skin_emulator import SkinEmulator, open_emulator_buses
from skind.kinematics import Kinematics
from skind.localization import UNKNOWN, Localizer
from skind.skin_layout import (
    ResolvedLayout,
    SkinConfig,
    emulated_units,
    make_emulator,
    make_skin_source,
    resolve_layout,
)
from skind.types import ObstacleCloud

from .conftest import Q_HOME

DT = 0.001
SPHERE_C = np.array([0.0, 0.40, 0.60])
SPHERE_R = 0.12


class Rig:
    """World + emulator -> virtual buses -> skin source -> localizer, stepped in sim time."""

    def __init__(
        self, world: SimWorld, kin: Kinematics, cfg: SkinConfig, stale_after: float | None = None,
        **emu_kwargs: object,
    ) -> None:
        self.world = world
        self.kin = kin
        self.layout: ResolvedLayout = resolve_layout(cfg)
        self.source: SkinSource = make_skin_source(self.layout, stale_after)
        self.source.open()
        buses = open_emulator_buses([b.channel for b in self.layout.buses])
        self.emu = SkinEmulator(
            world, emulated_units(self.layout, world.link_index), buses, owns_buses=True,
            **emu_kwargs,  # type: ignore[arg-type]
        )
        self.loc = Localizer(self.layout, kin)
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
        self.loc.update(self.kin, self.source.raw_mm, self.source.t_rx, self.t, self.cloud)
        self.t = round(self.t + DT, 9)

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / DT)):
            self.step()

    def close(self) -> None:
        self.emu.close()
        self.source.close()


@pytest.fixture
def rig(world: SimWorld, kin: Kinematics, skin_cfg: SkinConfig) -> Iterator[Rig]:
    r = Rig(world, kin, skin_cfg, seed=3)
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
        st = pb.getLinkState(w.robot, w.link_index["panda_link5"], computeForwardKinematics=1,
                             physicsClientId=w.client)
        assert np.linalg.norm(np.subtract(st[0], st[4])) > 0.05  # inertial != link frame


def test_sphere_points_lie_on_its_surface_in_the_base_frame_while_moving(rig: Rig) -> None:
    rig.world.add_sphere(SPHERE_R, SPHERE_C.tolist())
    errors: list[float] = []
    sensors: set[int] = set()
    for _ in range(1200):
        now = rig.t
        q = Q_HOME + np.array([0.25 * np.sin(2 * np.pi * 0.6 * now), 0.0, 0.0,
                               0.2 * np.sin(2 * np.pi * 0.4 * now), 0.0, 0.0, 0.0])
        rig.step(q)
        c = rig.cloud
        assert np.all(np.isfinite(c.valid_points))
        for i in range(c.n):
            sid = int(c.sensor_ids[i])
            if rig.source.t_rx[sid] == now:
                # measured this cycle, at this cycle's pose: compare with the true sphere
                errors.append(float(np.linalg.norm(c.points[i] - SPHERE_C) - SPHERE_R))
                sensors.add(sid)
    err = np.array(errors)
    sigma = rig.layout.noise_sigma[0]
    res = rig.layout.resolution[0]
    assert len(err) > 100 and len(sensors) >= 8
    assert np.max(np.abs(err)) <= 5 * sigma + res  # every point on the surface within noise
    assert abs(err.mean()) < 0.5 * sigma  # unbiased
    assert 0.5 * sigma < err.std() < 1.5 * sigma  # spread is the configured noise
    assert rig.loc.n_unknown == 0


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
        # 1,480 frames/s on this bus: about 1.5 per 1 ms cycle, never a burst of a whole cycle
        assert sum(per_tick) == pytest.approx(1480 * 0.2, rel=0.03)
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
    cfg = skin_cfg.model_copy(update={
        "seed": 4,
        "rates": skin_cfg.rates.model_copy(update={"imu_streaming": True}),
        "emulator": skin_cfg.emulator.model_copy(update={"drop_rate": 0.1}),
    })
    layout = resolve_layout(cfg)
    src = make_skin_source(layout)
    src.open()
    emu = make_emulator(layout, world, cfg)
    try:
        assert emu.imu_streaming and emu.drop_rate == 0.1 and emu.owns_buses
        assert len(emu.units) == 26 and len(emu.buses) == 2
        for k in range(30):
            emu.tick(k * DT)
        src.poll(0.03)
        assert src.counters().accepted > 0 and emu.stats.dropped > 0
    finally:
        emu.close()
        src.close()
