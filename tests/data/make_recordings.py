"""Regenerate the skin sessions under tests/data with the emulated skin (deterministic, seeded).

    PYTHONPATH=. python tests/data/make_recordings.py [OUT_DIR]

Each session is recorded the way the daemon's lockstep loop runs (skind/runtime/cycle.py): cycle k
reads the state at t_k, the skin is received and localized at t_k, the joints are recorded, then
the world moves to t_{k+1} and the emulator sends what the skin measured there, stamped t_{k+1}.
While recording, the same perception code runs live, and what it produced each cycle (points,
unknown sensors) and the final driver counters are saved next to the session (``expected.npz``,
``session.json``'s ``expected``), so a replay can be checked against the live run exactly.

Sessions (default layout: 162 sensors on the default channels ``skin0``/``skin1``):

* ``skin_sphere_silent``: 1.0 s, joints 1 and 4 swinging, a sphere (r = 0.12 m) at
  (0, 0.40, 0.60) m; unit 4 on bus skin0 goes silent at t = 0.6 s.
* ``skin_faults_imu``: 0.5 s at rest, IMU streaming on, 5 % of frames dropped and 2 % corrupted
  between t = 0.15 s and 0.35 s.
"""

from __future__ import annotations

import json
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hal.sim.emulator import SkinEmulator, open_emulator_buses
from hal.sim.world import SimWorld
from skind.config import PANDA_Q_READY
from skind.config.skin import SkinConfig, SkinRates
from skind.model.kinematics import Kinematics, resolve_urdf
from skind.perception.layout import resolve_layout
from skind.perception.source import source_buses
from skind.perception.stage import SkinPerception
from skind.runtime.simulation import emulated_units
from skind.tools.recording import Recorder
from skind.types import ObstacleCloud

HERE = Path(__file__).resolve().parent
URDF = "pybullet_data:franka_panda/panda.urdf"
JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
Q_HOME = np.array(PANDA_Q_READY)
DT = 0.001
SPHERE_C = (0.0, 0.40, 0.60)
SPHERE_R = 0.12


def swing(t: float) -> tuple[np.ndarray, np.ndarray]:
    """Joints 1 and 4 swinging (rad, rad/s)."""
    a = np.array([0.25, 0, 0, 0.2, 0, 0, 0])
    f = np.array([0.6, 0, 0, 0.4, 0, 0, 0])
    w = 2 * np.pi * f
    return Q_HOME + a * np.sin(w * t), a * w * np.cos(w * t)


def still(t: float) -> tuple[np.ndarray, np.ndarray]:
    """The ready pose."""
    return Q_HOME.copy(), np.zeros(7)


def record(
    out: Path,
    duration: float,
    motion: Callable[[float], tuple[np.ndarray, np.ndarray]],
    scenario: dict[str, Any],
    events: Callable[[SkinEmulator, float], None],
    seed: int,
    imu: bool = False,
    sphere: bool = True,
) -> None:
    """Record one session into ``out`` (replaced)."""
    if out.exists():
        shutil.rmtree(out)
    cfg = SkinConfig(seed=seed, rates=SkinRates(imu_streaming=imu))
    layout = resolve_layout(cfg)
    world = SimWorld(resolve_urdf(URDF), JOINTS, Q_HOME.tolist(), kinematic=True)
    kin = Kinematics(URDF, JOINTS)
    if sphere:
        world.add_sphere(SPHERE_R, SPHERE_C)
    cloud = ObstacleCloud(256)
    perception = SkinPerception.from_layout(layout, kin, cloud)
    perception.open()
    recorder = Recorder(
        out,
        source_buses(layout),
        JOINTS,
        frame_clock="loop",
        clock="sim",
        manifest={"scenario": scenario, "skin": cfg.model_dump(mode="json")},
    )
    emu = SkinEmulator(
        world,
        emulated_units(layout, world.link_index),
        open_emulator_buses([b.channel for b in layout.buses]),
        imu_streaming=imu,
        seed=seed,
        owns_buses=True,
    )
    n = round(duration / DT)
    n_points = np.zeros(n, dtype=np.int64)
    n_unknown = np.zeros(n, dtype=np.int64)
    point_sum = np.zeros((n, 3))
    try:
        q, dq = motion(0.0)
        world.set_joints(q.tolist(), dq.tolist())
        for k in range(n):
            t = round(k * DT, 9)
            q, dq = motion(t)  # the state read at t_k
            kin.update(q)
            perception.update(t, kin)
            n_points[k] = cloud.n
            n_unknown[k] = perception.n_unknown
            point_sum[k] = cloud.valid_points.sum(axis=0)
            recorder.record_joints(t, q, dq)
            t_next = round((k + 1) * DT, 9)  # the world moves one period, the skin measures
            q1, dq1 = motion(t_next)
            world.set_joints(q1.tolist(), dq1.tolist())
            events(emu, t_next)
            emu.tick(t_next)
        recorder.manifest["expected"] = {
            "counters": perception.source.counters().as_dict(),
            "emulator": {
                "sent": emu.stats.sent,
                "dropped": emu.stats.dropped,
                "corrupted": emu.stats.corrupted,
            },
        }
    finally:
        emu.close()
        recorder.close()
        perception.close()
        world.close()
    np.savez_compressed(
        out / "expected.npz", n_points=n_points, n_unknown=n_unknown, point_sum=point_sum
    )
    size = sum(p.stat().st_size for p in out.iterdir())
    print(
        f"{out.name}: {n} cycles, {size / 1024:.0f} KiB, "
        f"counters {json.dumps(recorder.manifest['expected']['counters'])}"
    )


def main(argv: list[str]) -> int:
    root = Path(argv[1]) if len(argv) > 1 else HERE
    layout = resolve_layout(SkinConfig())
    silent = layout.unit_by_id("skin0", 4)

    def silence(emu: SkinEmulator, t: float) -> None:
        if t >= 0.6:
            emu.silent_units.add(emu.unit_index(silent.bus, silent.unit_id))

    record(
        root / "skin_sphere_silent",
        1.0,
        swing,
        {
            "sphere": {"center": SPHERE_C, "radius": SPHERE_R},
            "motion": "q_home + 0.25 sin(2 pi 0.6 t) on joint 1, 0.2 sin(2 pi 0.4 t) on joint 4",
            "silent_unit": {
                "bus": "skin0",
                "unit_id": silent.unit_id,
                "t": 0.6,
                "sensors": [silent.first_index, silent.n_sensors],
            },
        },
        silence,
        seed=5,
    )

    def faults(emu: SkinEmulator, t: float) -> None:
        on = 0.15 <= t < 0.35
        emu.drop_rate = 0.05 if on else 0.0
        emu.corrupt_rate = 0.02 if on else 0.0

    record(
        root / "skin_faults_imu",
        0.5,
        still,
        {
            "sphere": None,
            "motion": "at rest in q_home",
            "imu_streaming": True,
            "faults": {"drop_rate": 0.05, "corrupt_rate": 0.02, "from": 0.15, "until": 0.35},
        },
        faults,
        seed=9,
        imu=True,
        sphere=False,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
