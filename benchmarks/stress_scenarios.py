"""Random stress scenarios: spheres that cross or approach the arm's capsules, seeded.

    python benchmarks/stress_scenarios.py OUT_DIR [--seed S] [--count N]
    skind bench OUT_DIR --no-plots --json J

Each scenario starts the arm in one of five poses and picks a movable capsule from the upper arm
outwards, a point along it and a direction around it. A sphere (radius 5-10 cm) then either
*crosses*: it passes that point at 0.1-0.5 m/s on a straight line tangent to the capsule, its
surface 3 cm inside to 5 cm outside the capsule's (a static arm would be hit in about a third of
them); or *approaches*: it comes in along the normal at 0.1-0.3 m/s and stops 0-4 cm from the
capsule's surface, so the arm must give way to keep 2 cm. The goal is the start pose's end
effector (hold) or a point up to 15 cm from it. Paths stay 3 cm above the floor and 8 cm from the
base and the column (links 0-1, which cannot give way), and start 10 cm from the arm. These are
not hand-checked: some are not escapable within the arm's limits (a fast 10 cm sphere sweeping
the upper arm); look at a scenario's timeline before calling its outcome a defect.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

from skind.config import load_config
from skind.control.body import BodyModel
from skind.kinematics import Kinematics

START_POSES = (
    (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
    (0.5, -0.3, 0.0, -2.0, 0.0, 1.8, 0.785),
    (-0.4, 0.2, 0.3, -1.8, 0.2, 2.0, 0.3),
    (0.0, 0.3, 0.0, -2.0, 0.0, 2.4, 0.785),
    (0.8, -0.4, 0.0, -2.2, 0.0, 1.9, 0.785),
)
FLOOR = 0.03  # sphere bottom above the floor (m)
FIXED_CLEARANCE = 0.08  # from capsules 0 and 1 along the whole path (m)
START_CLEARANCE = 0.10  # from every capsule at t = 0 (m)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--count", type=int, default=60)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    r = load_config().robot
    kin = Kinematics(r.urdf, r.joints, r.tool.link, r.tool.xyz, r.tool.rpy)
    body = BodyModel(kin, r.body)
    args.out.mkdir(parents=True, exist_ok=True)
    made = 0
    while made < args.count:
        q0 = np.array(START_POSES[rng.integers(len(START_POSES))])
        kin.update(q0)
        body.update(kin)
        k = int(rng.choice([c for c in range(body.n) if body.movable[c] and c >= 2]))
        on_axis = body.center[k] + rng.uniform(-1, 1) * body.half_length[k] * body.axis[k]
        out = rng.normal(size=3)
        out -= (out @ body.axis[k]) * body.axis[k]
        out /= np.linalg.norm(out)
        radius = rng.uniform(0.05, 0.10)
        kind = str(rng.choice(["cross", "approach"], p=[0.6, 0.4]))
        if kind == "cross":
            p = on_axis + out * (body.radius[k] + radius + rng.uniform(-0.03, 0.05))
            v = rng.normal(size=3)
            v -= (v @ out) * out
            v /= np.linalg.norm(v)
            speed, half = rng.uniform(0.1, 0.5), 0.7
            t1 = 1.0 + 2 * half / speed
            path = [(0.0, p - v * half), (1.0, p - v * half), (t1, p + v * half)]
            duration = min(t1 + 1.0, 12.0)
        else:
            p = on_axis + out * (body.radius[k] + radius + rng.uniform(0.0, 0.04))
            speed, run = rng.uniform(0.1, 0.3), 0.5
            t1 = 1.0 + run / speed
            path = [(0.0, p + out * run), (1.0, p + out * run), (t1, p)]
            duration = t1 + 2.0
        line = np.array(
            [
                a + s * (b - a)
                for (_, a), (_, b) in itertools.pairwise(path)
                for s in np.linspace(0, 1, 60)
            ]
        )
        if line[:, 2].min() - radius < FLOOR:
            continue
        if (body.distances(line)[:2] - radius).min() < FIXED_CLEARANCE:
            continue
        if (body.distances(path[0][1][None]) - radius).min() < START_CLEARANCE:
            continue
        ee, _ = kin.tool_pose()
        goal = ee if rng.uniform() < 0.5 else ee + rng.uniform(-0.15, 0.15, 3)
        goal[2] = max(goal[2], 0.15)
        made += 1
        name = f"stress{args.seed}-{made:03d}-{kind}-c{k}"
        rows = ", ".join(f"[{t:.3f}, {x[0]:.4f}, {x[1]:.4f}, {x[2]:.4f}]" for t, x in path)
        (args.out / f"{name}.toml").write_text(
            f'name = "{name}"\nduration = {duration:.2f}\nq0 = {q0.tolist()}\nseed = {made}\n\n'
            f"[goal]\nposition = [{goal[0]:.4f}, {goal[1]:.4f}, {goal[2]:.4f}]\n\n"
            f'[[obstacle]]\nshape = "sphere"\nradius = {radius:.3f}\npath = [{rows}]\n'
        )
    print(f"{made} scenarios in {args.out}")


if __name__ == "__main__":
    main()
