"""Skin perception benchmark: localization of 162 sensors per cycle, and the emulated skin's cost.

    PYTHONPATH=. python benchmarks/localization.py [--cycles N] [--gc] [--self-filter]
        [--capsule-filter] [--memory S] [--daemon]

In a lockstep 1 kHz simulation (pybullet world, the default 162-sensor layout, a sphere near the
arm, joints 1 and 4 swinging), each cycle runs what the daemon runs for the skin, and each stage
is timed separately with ``perf_counter``:

* ``poll``: ``SkinSource.poll``: drain both virtual buses, decode.
* ``localize``: :meth:`Localizer.update` alone: place the new readings (about 8 of 162 per
  cycle, reported as "placed"), states of all sensors, cloud fill. ``--self-filter`` adds the
  daemon's self filter (``BodyModel.points_inside`` with the configured margin, called from
  Python as skind.runtime.builder wires it), evaluated on the newly placed points only;
  ``--capsule-filter`` the same test as a :class:`~skind.perception.self_filter.CapsuleSelfFilter`,
  evaluated inside the localizer's compiled kernel. ``--memory S`` turns the obstacle memory
  on. ``--daemon`` is the daemon's configuration: ``--self-filter`` and the configured memory.
* ``perception``: ``poll`` + ``localize``: the skin's share of the control cycle.
* ``emulator``: :meth:`SkinEmulator.tick` (ray casts of the due units, frames encoded and sent
  on two virtual buses with one listener each, or two with ``--recorder``), which the daemon
  runs in the arm's advance(), after the cycle's compute time.
* ``skin loop``: ``kin.update`` + ``perception`` + ``emulator``: a loop with the emulated skin
  and no controller (with a self filter, ``kin.update`` includes the body model's update, as
  in the daemon's cycle).

As in the daemon's loop thread (skind.runtime.rt with the default RealtimeConfig), the GC is frozen
and
disabled during the timed cycles (``--gc`` keeps it on) and Python's thread switch interval is
0.1 ms (it matters with ``--recorder``, whose notifier threads write the logs).
"""

from __future__ import annotations

import argparse
import gc
import sys
import tempfile
import time
import uuid

import numpy as np

from hal.sim.emulator import SkinEmulator, open_emulator_buses
from hal.sim.world import SimWorld
from skind.config import PANDA_Q_READY, load_config
from skind.config.skin import SkinConfig
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics, resolve_urdf
from skind.perception.layout import resolve_layout
from skind.perception.self_filter import CapsuleSelfFilter, SelfFilter
from skind.perception.source import source_buses
from skind.perception.stage import SkinPerception
from skind.runtime.simulation import emulated_units
from skind.tools.recording import Recorder
from skind.types import ObstacleCloud

URDF = "pybullet_data:franka_panda/panda.urdf"
JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))


def _pct(xs: list[float]) -> str:
    a = np.array(xs) * 1e6
    p50, p99 = np.percentile(a, [50, 99])
    return f"p50 {p50:7.1f} us  p99 {p99:7.1f} us  max {a.max():7.1f} us"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cycles", type=int, default=10000)
    ap.add_argument("--gc", action="store_true", help="leave the garbage collector on")
    ap.add_argument("--recorder", action="store_true", help="attach a session recorder")
    ap.add_argument(
        "--self-filter",
        action="store_true",
        help="the daemon's self filter (body capsules + margin), called from Python",
    )
    ap.add_argument(
        "--capsule-filter",
        action="store_true",
        help="the same self filter, evaluated inside the localizer's kernel",
    )
    ap.add_argument("--memory", type=float, default=0.0, help="obstacle memory (s), 0 off")
    ap.add_argument(
        "--daemon", action="store_true", help="as the daemon: --self-filter, configured memory"
    )
    args = ap.parse_args()
    if args.daemon:
        args.self_filter = True
        args.memory = load_config().skin.memory_s

    tag = uuid.uuid4().hex[:8]
    base = SkinConfig()
    cfg = base.model_copy(
        update={
            "buses": tuple(
                b.model_copy(update={"channel": f"bench-{b.channel}-{tag}"}) for b in base.buses
            )
        }
    )
    layout = resolve_layout(cfg)
    q0 = np.array(PANDA_Q_READY)
    world = SimWorld(resolve_urdf(URDF), JOINTS, q0.tolist(), kinematic=True)
    world.add_sphere(0.12, (0.0, 0.40, 0.60))
    kin = Kinematics(URDF, JOINTS)
    cloud = ObstacleCloud(256)
    self_filter: SelfFilter | None = None
    body: BodyModel | None = None
    if args.self_filter or args.capsule_filter:
        body_cfg = load_config().robot.body
        body = BodyModel(kin, body_cfg)
        margin = body_cfg.self_filter_margin

        def python_filter(points: np.ndarray) -> np.ndarray:
            return body.points_inside(points, margin)

        self_filter = CapsuleSelfFilter(body, margin) if args.capsule_filter else python_filter

    perception = SkinPerception.from_layout(layout, kin, cloud, self_filter=self_filter)
    perception.localizer.memory_s = args.memory
    perception.open()
    tmp = tempfile.TemporaryDirectory()
    recorder = (
        Recorder(f"{tmp.name}/session", source_buses(layout), JOINTS) if args.recorder else None
    )
    emu = SkinEmulator(
        world,
        emulated_units(layout, world.link_index),
        open_emulator_buses([b.channel for b in layout.buses]),
        owns_buses=True,
    )
    loc = perception.localizer
    src = perception.source
    a = np.array([0.25, 0, 0, 0.2, 0, 0, 0])
    w = 2 * np.pi * np.array([0.6, 0, 0, 0.4, 0, 0, 0])
    t_poll: list[float] = []
    t_loc: list[float] = []
    t_per: list[float] = []
    placed = 0
    t_emu: list[float] = []
    t_loop: list[float] = []
    pc = time.perf_counter
    warm = 200
    sys.setswitchinterval(1e-4)
    try:
        gc.collect()
        gc.freeze()
        if not args.gc:
            gc.disable()
        for k in range(warm + args.cycles):
            t = k * 0.001
            q = q0 + a * np.sin(w * t)
            world.set_joints(q.tolist())
            c0 = pc()
            kin.update(q)
            if body is not None:
                body.update(kin)  # the capsules the self filter tests against
            c1 = pc()
            src.poll(t)
            c2 = pc()
            loc.update(kin, src.raw_mm, src.t_rx, t, cloud)
            c3 = pc()
            emu.tick(t + 0.001)
            c4 = pc()
            if recorder is not None:
                recorder.record_joints(t, q, q)
            if k >= warm:
                placed += loc.n_placed
                t_poll.append(c2 - c1)
                t_loc.append(c3 - c2)
                t_per.append(c3 - c1)
                t_emu.append(c4 - c3)
                t_loop.append(c4 - c0)
    finally:
        gc.enable()
        emu.close()
        if recorder is not None:
            recorder.close()
        perception.close()
        world.close()
        tmp.cleanup()
    s = emu.stats
    filter_name = (
        "capsule (in kernel)" if args.capsule_filter else ("python" if args.self_filter else "off")
    )
    print(
        f"skin benchmark: {layout.n_sensors} sensors, {len(layout.units)} units, "
        f"{args.cycles} cycles at 1 kHz (sim time), gc {'on' if args.gc else 'off'}, "
        f"recorder {'on' if recorder is not None else 'off'}, "
        f"self filter {filter_name}, memory {args.memory:g} s"
    )
    print(f"  poll (2 virtual buses)   {_pct(t_poll)}")
    print(
        f"  localize   ({layout.n_sensors} sensors) {_pct(t_loc)}   "
        f"({placed / args.cycles:.1f} placed per cycle)"
    )
    print(f"  perception (poll+locate) {_pct(t_per)}")
    print(
        f"  emulator tick            {_pct(t_emu)}   "
        f"({s.frames / (args.cycles + warm):.2f} frames, "
        f"{s.rays / (args.cycles + warm):.1f} rays per tick)"
    )
    print(f"  skin loop (kin+perc+emu) {_pct(t_loop)}")
    print(
        f"  last cycle: {cloud.n} points, {loc.n_unknown} unknown sensors, "
        f"counters {src.counters().as_dict()}"
    )


if __name__ == "__main__":
    main()
