"""Skin coverage benchmark: how much of the space around the arm the default layout sees.

    python benchmarks/coverage.py [--directions N] [--radius R]

A sphere of radius R (m) is placed 5 cm and 9 cm from each movable capsule of the body model,
in N directions around it (and around both ends), in nine arm poses; a placement counts only if
that capsule is its nearest, it touches neither the robot nor the floor. Each placement is ray
cast in pybullet against the real meshes: every sensor's beam and its field-of-view rays as the
emulator casts them (the beam and 4 rays at 0.7 of the half-angle), up to the sensor's range. A
placement is seen when some ray's first hit is the sphere. Printed: the fraction seen per
capsule and overall, and the sensors that see no placement another sensor does not (candidates
to move).
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import pybullet as pb

from hal.sim.emulator import _cone_directions
from hal.sim.world import SimWorld
from skind.config import load_config
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics, resolve_urdf
from skind.perception.layout import resolve_layout
from skind.perception.localizer import Localizer

#: arm poses (rad): ready, two reaching goals, left and right, low and folded back
POSES = {
    "ready": (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
    "reach-a": (0.2477, -0.0797, 0.3005, -2.119, 0.1591, 2.1086, 0.7752),
    "reach-b": (0.0005, -0.0747, -0.0003, -2.2172, -0.0004, 2.0752, 0.7753),
    "left": (0.5, -0.3, 0.0, -2.0, 0.0, 1.8, 0.785),
    "right": (-0.4, 0.2, 0.3, -1.8, 0.2, 2.0, 0.3),
    "far-left": (0.8, 0.1, -0.2, -1.4, 0.0, 1.5, 1.2),
    "twisted": (-0.248, 0.003, -0.386, -2.101, 0.819, 1.918, 0.974),
    "low": (0.0, 0.3, 0.0, -2.0, 0.0, 2.4, 0.785),
    "tucked": (0.0, -0.5, 0.0, -2.8, 0.0, 2.5, 0.785),
}
GAPS = (0.05, 0.09)  # sphere surface to capsule surface (m)
FLOOR = 0.04  # placements must stay above this height (m)


def fibonacci(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = math.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--directions", type=int, default=160)
    ap.add_argument("--radius", type=float, default=0.06)
    args = ap.parse_args()
    cfg = load_config()
    r = cfg.robot
    lay = resolve_layout(cfg.skin)
    kin = Kinematics(r.urdf, r.joints, r.tool.link, r.tool.xyz, r.tool.rpy)
    body = BodyModel(kin, r.body)
    loc = Localizer(lay, kin)
    world = SimWorld(resolve_urdf(r.sim_urdf), r.joints, list(r.q_home), kinematic=True)
    c = world.client
    R = args.radius
    shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=R, physicsClientId=c)
    sph = pb.createMultiBody(0, shape, basePosition=[5, 5, 5], physicsClientId=c)
    emu = cfg.skin.emulator
    half = 0.7 * math.radians(emu.fov_deg) / 2.0
    rays = 1 + emu.fov_rays
    dirs_all = fibonacci(args.directions)
    n = lay.n_sensors
    seen = np.zeros(body.n, int)
    total = np.zeros(body.n, int)
    unique = np.zeros(n, int)
    for q in POSES.values():
        world.set_joints(list(q))
        kin.update(np.asarray(q))
        body.update(kin)
        loc.update_poses(kin)  # every sensor's origin and beam (m, base frame) at q
        cone = _cone_directions(loc.beams, half, rays - 1).reshape(-1, 3)
        start = np.repeat(loc.origins, rays, axis=0)
        stop = (start + cone * np.repeat(lay.max_range, rays)[:, None]).tolist()
        start_l = start.tolist()
        ctr, ax, hl, rad = body.center, body.axis, body.half_length, body.radius
        for k in range(body.n):
            if not body.movable[k]:
                continue
            for gap in GAPS:
                for end in (-1, 0, 1):
                    base = ctr[k] + end * hl[k] * ax[k]
                    along = dirs_all @ ax[k]
                    keep = along * end >= 0.3 if end else np.abs(along) <= 0.5
                    for d in dirs_all[keep]:
                        p = base + d * (rad[k] + gap + R)
                        if p[2] - R < FLOOR:
                            continue
                        dist = body.distances(p[None])[:, 0] - R
                        if dist.min() < gap - 0.03 or int(np.argmin(dist)) != k:
                            continue
                        pb.resetBasePositionAndOrientation(
                            sph, p.tolist(), [0, 0, 0, 1], physicsClientId=c
                        )
                        if pb.getClosestPoints(world.robot, sph, 0.0, physicsClientId=c):
                            continue
                        hits = pb.rayTestBatch(start_l, stop, physicsClientId=c)
                        by = np.array([h[0] == sph for h in hits]).reshape(n, rays).any(1)
                        total[k] += 1
                        if by.any():
                            seen[k] += 1
                        if by.sum() == 1:
                            unique[int(np.argmax(by))] += 1
    names = [cap.link for cap in r.body.capsules]
    print(f"{n} sensors, {len(POSES)} poses, sphere r = {100 * R:.0f} cm at {GAPS} m")
    for k in range(body.n):
        if total[k]:
            print(f"  capsule {k} {names[k]:18s} {100 * seen[k] / total[k]:5.1f} % of {total[k]}")
    print(f"overall {100 * seen.sum() / total.sum():.1f} % of {total.sum()} placements seen")
    idle = [s for s in range(n) if unique[s] == 0]
    print(f"{len(idle)} sensors see no placement alone: {idle}")
    world.close()


if __name__ == "__main__":
    main()
