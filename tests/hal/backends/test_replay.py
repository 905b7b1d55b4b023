"""The ``replay`` backend on the committed recordings: ReplayArm + SkinSource + Localizer in
lockstep reproduce, cycle by cycle, what the live run produced (tests/data/make_recordings.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from hal.backends.replay import END_OF_RECORDING, ReplayArm, load_session
from hal.errors import HardwareInitError
from hal.interface import ArmBackend, ClockKind, HalStatus, JointState
from hal.registry import backend_class
from hal.sim.emulator import SkinEmulator, open_emulator_buses
from hal.sim.world import SimWorld
from skind.config import (
    PANDA_Q_READY,
    SkindConfig,
)
from skind.config.skin import SkinConfig
from skind.model.kinematics import Kinematics
from skind.perception.layout import resolve_layout
from skind.perception.source import source_buses
from skind.perception.stage import SkinPerception
from skind.runtime.builder import robot_spec
from skind.runtime.simulation import emulated_units
from skind.tools.recording import Recorder
from skind.types import ObstacleCloud
from tests.hal.backends.contract import ArmBackendContract
from tests.support import DATA, JOINTS, ROOT, unique_channels

SPEC = robot_spec(SkindConfig())


@dataclass
class Run:
    t: np.ndarray
    n_points: np.ndarray
    n_unknown: np.ndarray
    point_sum: np.ndarray
    fresh_errors: list[float]
    counters: dict[str, int]
    unknown_sets: dict[int, list[int]]
    arm: ReplayArm
    #: per cycle with points: largest deviation (m) of a cloud point from its reading placed
    #: through the pose of the cycle that reading arrived in
    ref_errors: list[float]


def replay(
    session: Path, tag: str, kin: Kinematics, sphere: tuple[np.ndarray, float] | None
) -> Run:
    """The daemon's cycle on a recording: read -> kin -> perception -> write -> advance."""
    doc = load_session(session)
    cfg = unique_channels(SkinConfig.model_validate(doc["skin"]), tag)
    layout = resolve_layout(cfg)
    cloud = ObstacleCloud(256)
    perception = SkinPerception.from_layout(layout, kin, cloud)
    arm = ReplayArm(SPEC, str(session), channels={b.name: b.channel for b in cfg.buses})
    st = JointState.zeros(7)
    ts: list[float] = []
    n_points: list[int] = []
    n_unknown: list[int] = []
    sums: list[np.ndarray] = []
    errors: list[float] = []
    unknown_sets: dict[int, list[int]] = {}
    # reference: each reading through its sensor's pose of the cycle it arrived in
    ref = np.full((layout.n_sensors, 3), np.nan)
    ref_t = np.full(layout.n_sensors, np.nan)
    fids = [kin.frame_id(link) for link in layout.sensor_link]
    ref_errors: list[float] = []
    perception.open()  # listening before the first frame is sent
    try:
        arm.configure()
        arm.activate()
        while (status := arm.read(st)) is HalStatus.OK:
            kin.update(st.q)
            perception.update(st.t, kin)
            src = perception.source
            for j in np.flatnonzero(src.t_rx != ref_t):
                T = kin.frame_transform(fids[j]) @ layout.sensor_mount[j]
                d = src.raw_mm[j] / 1000.0
                ref[j] = T[:3, 3] + d * T[:3, :3] @ layout.sensor_axis[j]
                ref_t[j] = src.t_rx[j]
            if cloud.n:
                dev = cloud.valid_points - ref[cloud.sensor_ids[: cloud.n]]
                ref_errors.append(float(np.abs(dev).max()))
            k = len(ts)
            ts.append(st.t)
            n_points.append(cloud.n)
            n_unknown.append(perception.n_unknown)
            sums.append(cloud.valid_points.sum(axis=0))
            if perception.n_unknown:
                unknown_sets[k] = list(np.flatnonzero(perception.localizer.unknown_mask))
            if sphere is not None:
                c, r = sphere
                for i in range(cloud.n):
                    if perception.source.t_rx[cloud.sensor_ids[i]] == st.t:
                        errors.append(float(np.linalg.norm(cloud.points[i] - c) - r))
            assert arm.write(np.zeros(7)) is HalStatus.OK
            arm.advance()
        assert status is HalStatus.DISCONNECTED
        assert arm.last_error == END_OF_RECORDING
        counters = perception.source.counters().as_dict()
    finally:
        arm.shutdown()
        perception.close()
    return Run(
        np.array(ts),
        np.array(n_points),
        np.array(n_unknown),
        np.array(sums),
        errors,
        counters,
        unknown_sets,
        arm,
        ref_errors,
    )


def test_replay_reproduces_the_live_sphere_run(tag: str, kin: Kinematics) -> None:
    session = DATA / "skin_sphere_silent"
    doc = load_session(session)
    sc = doc["scenario"]
    c = np.array(sc["sphere"]["center"])
    r = float(sc["sphere"]["radius"])
    run = replay(session, tag, kin, (c, r))
    exp = np.load(session / "expected.npz")
    # lockstep: every recorded sample once, in order, and the same perception every cycle
    assert len(run.t) == doc["joints"]["samples"] == 1000
    np.testing.assert_allclose(run.t, np.arange(1000) * 0.001, atol=1e-12)
    np.testing.assert_array_equal(run.n_points, exp["n_points"])
    np.testing.assert_array_equal(run.n_unknown, exp["n_unknown"])
    # every point is its reading at the pose of the cycle it arrived in (measurement time).
    # (expected.npz's point_sum was recorded when stored readings were re-projected through
    # the current pose every cycle, so only its counts still describe this localizer.)
    assert len(run.ref_errors) > 500 and max(run.ref_errors) < 1e-9
    assert run.counters == doc["expected"]["counters"]
    assert run.counters["accepted"] == run.counters["frames"] > 2800
    assert run.arm.commands_ignored == 1000
    # the sphere: points on its surface within the sensor noise (2 mm), in the base frame
    err = np.array(run.fresh_errors)
    assert len(err) > 100
    assert np.max(np.abs(err)) <= 5 * 0.002 + 0.001
    assert run.n_points.max() >= 5
    # unit 5 of skin0 went silent at 0.6 s: exactly its 6 sensors unknown 60 ms later
    first, n = sc["silent_unit"]["sensors"]
    unit_sensors = list(range(first, first + n))
    k_all_fresh = int(np.argmax(run.n_unknown == 0))
    assert k_all_fresh <= 25  # every sensor reported within the first PROX period (+ 1 cycle)
    before = run.n_unknown[k_all_fresh:600]
    assert np.all(before == 0)
    after = range(round((0.6 + 0.060) / 0.001) + 1, 1000)
    for k in after:
        assert run.unknown_sets.get(k) == unit_sensors


def test_replay_reproduces_faults_and_imu(tag: str, kin: Kinematics, tmp_path: Path) -> None:
    session = DATA / "skin_faults_imu"
    doc = load_session(session)
    run = replay(session, tag, kin, None)
    exp = np.load(session / "expected.npz")
    np.testing.assert_array_equal(run.n_unknown, exp["n_unknown"])
    np.testing.assert_array_equal(run.n_points, exp["n_points"])
    assert run.counters == doc["expected"]["counters"]
    emu = doc["expected"]["emulator"]
    assert run.counters["crc"] == emu["corrupted"] > 0
    assert run.counters["lost"] > 0
    # skind replay on one bus's log, with the session's own layout, decodes the same frames
    # through the same driver
    layout = resolve_layout(SkinConfig.model_validate(doc["skin"]))
    on_bus0 = [u for u in layout.units if u.bus == 0]
    cfg = tmp_path / "session-skin.toml"
    cfg.write_text(f"[skin]\n{_toml_table(doc['skin'])}\n", encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "skind",
            "replay",
            str(session / "can_skin0.log"),
            "--bus",
            "skin0",
            "--config",
            str(cfg),
        ],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
        check=True,
    )
    out = json.loads(res.stdout)
    assert out["counters"]["crc"] > 0 and out["units_seen"] == len(on_bus0)
    assert out["sensors_seen"] == sum(u.n_sensors for u in on_bus0) > 0
    assert out["counters"]["frames"] == doc["buses"][0]["frames"]
    assert out["counters"]["unit"] == 0  # every unit of the log is in the layout


def _toml_value(v: object) -> str:
    """A JSON-like value as a TOML value (inline tables; None keys are left out)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return (
            "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items() if x is not None) + "}"
        )
    raise TypeError(f"no TOML for {v!r}")


def _toml_table(d: dict[str, object]) -> str:
    """The body of a TOML table: one ``key = value`` line per non-None entry."""
    return "\n".join(f"{k} = {_toml_value(v)}" for k, v in d.items() if v is not None)


class TestReplayContract(ArmBackendContract):
    name = "replay"
    clock = ClockKind.SIM
    #: nothing loaded: the recording is over before it began
    read_unconfigured = HalStatus.DISCONNECTED
    #: commands are accepted and ignored, in any state
    write_unconfigured = HalStatus.OK
    write_inactive = HalStatus.OK
    #: the loaded samples stay readable (the buses are closed)
    read_finalized = HalStatus.OK

    @pytest.fixture
    def arm(self, tag: str) -> Iterator[ArmBackend]:
        doc = load_session(DATA / "skin_sphere_silent")
        channels = {b["name"]: f"{b['channel']}-{tag}" for b in doc["buses"]}
        a = ReplayArm(SPEC, str(DATA / "skin_sphere_silent"), channels=channels)
        try:
            yield a
        finally:
            a.shutdown()


def test_replay_backend_is_registered_and_checks_its_input(tmp_path: Path) -> None:
    assert backend_class("replay") is ReplayArm
    arm = ReplayArm(SPEC, str(tmp_path / "nothing"))
    with pytest.raises(HardwareInitError, match=r"session\.json"):
        arm.configure()
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "session.json").write_text('{"format": "other"}')
    with pytest.raises(HardwareInitError, match="not a skind session"):
        ReplayArm(SPEC, str(tmp_path / "s")).configure()


def test_end_of_recording_is_disconnected_and_unrecoverable(tag: str) -> None:
    doc = load_session(DATA / "skin_sphere_silent")
    channels = {b["name"]: f"{b['channel']}-{tag}" for b in doc["buses"]}
    arm = ReplayArm(SPEC, str(DATA / "skin_sphere_silent"), channels=channels)
    st = JointState.zeros(7)
    try:
        arm.configure()
        assert arm.recover() is None
        arm.k = arm.n_samples - 1
        assert arm.read(st) is HalStatus.OK
        assert arm.read(st) is HalStatus.OK  # same sample again until advance()
        arm.advance()
        assert arm.read(st) is HalStatus.DISCONNECTED
        assert arm.last_error == END_OF_RECORDING and arm.finished
        assert arm.recover() == END_OF_RECORDING
        assert st.t == pytest.approx(0.999)
    finally:
        arm.shutdown()


def test_record_then_replay_round_trip(
    tag: str, kin: Kinematics, world: SimWorld, skin_cfg: SkinConfig, tmp_path: Path
) -> None:
    """A session recorded live (the daemon's cycle order) replays to the same cycles."""
    layout = resolve_layout(skin_cfg)
    cloud = ObstacleCloud(256)
    live = SkinPerception.from_layout(layout, kin, cloud)
    live.open()
    out = tmp_path / "session"
    rec = Recorder(out, source_buses(layout), JOINTS, manifest={"note": "round trip"})
    emu = SkinEmulator(
        world,
        emulated_units(layout, world.link_index),
        open_emulator_buses([b.channel for b in layout.buses]),
        owns_buses=True,
        seed=2,
    )
    world.add_sphere(0.12, (0.0, 0.40, 0.60))
    q0 = np.array(PANDA_Q_READY)
    live_counts: list[tuple[int, int]] = []
    live_sums: list[np.ndarray] = []
    replayed_sums: list[np.ndarray] = []
    try:
        for k in range(150):
            t = round(k * 0.001, 9)
            q = q0 + np.array([0.3 * t, 0, 0, 0, 0, 0, 0])
            kin.update(q)
            live.update(t, kin)
            live_counts.append((cloud.n, live.n_unknown))
            live_sums.append(cloud.valid_points.sum(axis=0))
            rec.record_joints(t, q, np.zeros(7))
            t1 = round((k + 1) * 0.001, 9)
            world.set_joints((q0 + np.array([0.3 * t1, 0, 0, 0, 0, 0, 0])).tolist())
            emu.tick(t1)
    finally:
        emu.close()
        rec.close()
        rec.close()  # idempotent
        live.close()
    doc = load_session(out)
    assert doc["note"] == "round trip" and doc["frame_clock"] == "loop"
    assert doc["joints"]["samples"] == 150
    assert sum(b["frames"] for b in doc["buses"]) == emu.stats.frames
    with np.load(out / "joints.npz") as z:
        assert z["q"].shape == (150, 7) and list(z["names"]) == list(JOINTS)
    # replay on fresh channels
    tag2 = tag + "r"
    cfg2 = unique_channels(SkinConfig(), tag2)
    perception = SkinPerception.from_layout(resolve_layout(cfg2), kin, cloud)
    arm = ReplayArm(SPEC, str(out), channels={b.name: b.channel for b in cfg2.buses})
    st = JointState.zeros(7)
    replayed: list[tuple[int, int]] = []
    perception.open()
    try:
        arm.configure()
        while arm.read(st) is HalStatus.OK:
            kin.update(st.q)
            perception.update(st.t, kin)
            replayed.append((cloud.n, perception.n_unknown))
            replayed_sums.append(cloud.valid_points.sum(axis=0))
            arm.write(np.zeros(7))
            arm.advance()
    finally:
        arm.shutdown()
        perception.close()
    assert replayed == live_counts
    np.testing.assert_allclose(replayed_sums, live_sums, atol=1e-12)
    assert any(n for n, _ in live_counts)


def test_record_command_builds_the_recorder_for_the_daemon(
    tmp_path: Path, tag: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``skind record`` hands run_daemon a Recorder on every skin bus and closes it after."""
    import skind.runtime.daemon
    from skind.cli import main

    seen: dict[str, object] = {}

    def fake_run_daemon(
        cfg: object,
        duration: float | None = None,
        recorder: object = None,
        status_lines: bool = True,
    ) -> int:
        assert isinstance(recorder, Recorder)
        seen["buses"] = [b.channel for b in recorder.buses]
        seen["duration"] = duration
        for k in range(3):
            recorder.record_joints(k * 0.001, np.zeros(7), np.zeros(7))
        return 0

    monkeypatch.setattr(skind.runtime.daemon, "run_daemon", fake_run_daemon)
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        f'[skin]\nbuses = [{{name = "skin0", channel = "a-{tag}"}}, '
        f'{{name = "skin1", channel = "b-{tag}"}}]\n'
    )
    out = tmp_path / "rec"
    assert main(["record", str(out), "--config", str(cfg), "--duration", "0.5"]) == 0
    assert seen["duration"] == 0.5
    doc = load_session(out)
    assert doc["joints"]["samples"] == 3
    assert doc["frame_clock"] == "loop" and doc["backend"] == "pybullet"
    assert [b["name"] for b in doc["buses"]] == ["skin0", "skin1"]
    assert seen["buses"] == [f"a-{tag}", f"b-{tag}"]
