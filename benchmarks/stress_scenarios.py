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

``--family reach`` writes goal-directed scenarios instead, in the style of the shared ones: the
end effector travels 20-45 cm to a reachable goal (checked by IK) past one obstacle near its
straight path: a static sphere (radius 5-10 cm) or an axis-aligned plate or block, 6-15 cm to
the side of that path, or a sphere (5-9 cm) that crosses it at 0.1-0.4 m/s around the time the
end effector gets there. Static obstacles keep 3 cm from every capsule along the joint-space
line from the start to the goal configuration (the way is not blocked); a moving sphere ends
8 cm from the goal configuration. Same floor, column and start bounds as above.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path
from typing import Any

import numpy as np

from skind.config import load_config
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics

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
    ap.add_argument("--family", choices=("body", "reach"), default="body")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    r = load_config().robot
    kin = Kinematics(r.urdf, r.joints, r.tool.link, r.tool.xyz, r.tool.rpy)
    body = BodyModel(kin, r.body)
    lim = (np.asarray(r.limits.q_min), np.asarray(r.limits.q_max))
    args.out.mkdir(parents=True, exist_ok=True)
    made = 0
    while made < args.count:
        if args.family == "body":
            made_one = body_scenario(rng, kin, body, args.seed, made + 1)
        else:
            made_one = reach_scenario(rng, kin, body, lim, args.seed, made + 1)
        if made_one is None:
            continue
        made += 1
        name, text = made_one
        (args.out / f"{name}.toml").write_text(text)
    print(f"{made} scenarios in {args.out}")


def body_scenario(
    rng: np.random.Generator, kin: Kinematics, body: BodyModel, seed: int, n: int
) -> tuple[str, str] | None:
    """One sphere that crosses or approaches a capsule (name, TOML text); None if out of bounds."""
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
    if not _sphere_path_ok(body, path, radius):
        return None
    ee, _ = kin.tool_pose()
    goal = ee if rng.uniform() < 0.5 else ee + rng.uniform(-0.15, 0.15, 3)
    goal[2] = max(goal[2], 0.15)
    name = f"stress{seed}-{n:03d}-{kind}-c{k}"
    return name, _toml(name, duration, q0, n, goal, [_sphere(radius, path)])


def reach_scenario(
    rng: np.random.Generator,
    kin: Kinematics,
    body: BodyModel,
    lim: tuple[Any, Any],
    seed: int,
    n: int,
) -> tuple[str, str] | None:
    """A goal 20-45 cm away past one obstacle near the way (name, TOML text); None if not."""
    q0 = np.array(START_POSES[rng.integers(len(START_POSES))])
    kin.update(q0)
    ee0 = kin.tool_pose()[0].copy()
    d = rng.normal(size=3)
    d *= rng.uniform(0.20, 0.45) / np.linalg.norm(d)
    goal = ee0 + d
    if not (0.15 <= goal[2] <= 0.75 and 0.30 <= np.hypot(goal[0], goal[1]) <= 0.75):
        return None
    qg = _ik(kin, q0, goal, lim)
    if qg is None:
        return None
    mid = ee0 + rng.uniform(0.3, 0.7) * d
    side = rng.normal(size=3)
    side -= (side @ d) / (d @ d) * d
    side /= np.linalg.norm(side)
    kind = ("sphere", "box", "crossing")[n % 3]  # retried until it fits: a third of each
    if kind == "crossing":
        radius, speed = rng.uniform(0.05, 0.09), rng.uniform(0.1, 0.4)
        t_cross = rng.uniform(0.5, 2.5)
        p0, p1 = mid - side * speed * t_cross, mid + side * 0.5
        path = [(0.0, p0), (t_cross + 0.5 / speed, p1)]
        kin.update(q0)  # the IK moved it
        body.update(kin)
        if not _sphere_path_ok(body, path, radius):
            return None
        kin.update(qg)
        body.update(kin)
        if (body.distances(p1[None]) - radius).min() < 0.08:
            return None
        obstacle = _sphere(radius, path)
        duration = max(8.0, path[-1][0] + 2.0)
    else:
        if kind == "sphere":
            radius = rng.uniform(0.05, 0.10)
            c = mid + side * (radius + rng.uniform(0.06, 0.15))
            pts = c + radius * _unit_sphere()
            obstacle = _sphere(radius, [(0.0, c)])
        else:
            axis = int(np.argmax(np.abs(side)))
            half = rng.uniform(0.05, 0.25, 3)
            if rng.uniform() < 0.6:  # a plate facing the way
                half[axis] = rng.uniform(0.01, 0.03)
            c = mid.copy()
            c[axis] += np.sign(side[axis]) * (half[axis] + rng.uniform(0.06, 0.15))
            pts = _box_points(c, half)
            obstacle = (
                f'[[obstacle]]\nshape = "box"\nhalf_extents = [{half[0]:.3f}, {half[1]:.3f}, '
                f"{half[2]:.3f}]\npath = [[0.0, {c[0]:.4f}, {c[1]:.4f}, {c[2]:.4f}]]\n"
            )
        if pts[:, 2].min() < FLOOR:
            return None
        for s in np.linspace(0.0, 1.0, 30):
            kin.update(q0 + s * (qg - q0))
            body.update(kin)
            gaps = _gaps(body, pts)
            if gaps[:2].min() < FIXED_CLEARANCE or gaps.min() < 0.03:
                return None
        duration = 8.0
    name = f"reach{seed}-{n:03d}-{kind}"
    return name, _toml(name, duration, q0, n, goal, [obstacle])


def _ik(
    kin: Kinematics, q0: Any, goal: Any, lim: tuple[Any, Any], margin: float = 0.1
) -> Any | None:
    """Damped least-squares position IK from ``q0``; None unless within 2 mm and the limits."""
    q = q0.copy()
    for _ in range(200):
        kin.update(q)
        e = goal - kin.tool_pose()[0]
        if np.linalg.norm(e) < 2e-3:
            inside = np.all(q > lim[0] + margin) and np.all(q < lim[1] - margin)
            return q if inside else None
        J = kin.tool_jacobian()[:3]
        q = q + J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(3), np.clip(e, -0.05, 0.05))
        q = np.clip(q, lim[0], lim[1])
    return None


def _gaps(body: BodyModel, pts: Any) -> Any:
    """Each capsule's least distance (m) to ``pts``, in chunks of the body's capacity."""
    chunks = [pts[i : i + body.capacity] for i in range(0, len(pts), body.capacity)]
    return np.min([body.distances(c).min(axis=1) for c in chunks], axis=0)


def _unit_sphere(n: int = 200) -> Any:
    """``n`` points spread over the unit sphere (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    rho = np.sqrt(1 - z * z)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def _box_points(c: Any, half: Any, step: float = 0.02) -> Any:
    """Points on the surface of an axis-aligned box, about ``step`` (m) apart."""
    axes = [np.linspace(-h, h, max(2, int(np.ceil(2 * h / step)) + 1)) for h in half]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    on = np.any(np.isclose(np.abs(g), half), axis=1)
    return c + g[on]


def _sphere_path_ok(
    body: BodyModel,
    path: list[tuple[float, Any]],
    radius: float,
) -> bool:
    """Floor, column and start bounds of a sphere's path (``body`` at the start pose)."""
    line = np.array(
        [
            a + s * (b - a)
            for (_, a), (_, b) in itertools.pairwise(path)
            for s in np.linspace(0, 1, 60)
        ]
    )
    if line[:, 2].min() - radius < FLOOR:
        return False
    if (body.distances(line)[:2] - radius).min() < FIXED_CLEARANCE:
        return False
    return bool((body.distances(path[0][1][None]) - radius).min() >= START_CLEARANCE)


def _sphere(radius: float, path: list[tuple[float, Any]]) -> str:
    rows = ", ".join(f"[{t:.3f}, {x[0]:.4f}, {x[1]:.4f}, {x[2]:.4f}]" for t, x in path)
    return f'[[obstacle]]\nshape = "sphere"\nradius = {radius:.3f}\npath = [{rows}]\n'


def _toml(name: str, duration: float, q0: Any, seed: int, goal: Any, obstacles: list[str]) -> str:
    return (
        f'name = "{name}"\nduration = {duration:.2f}\nq0 = {q0.tolist()}\nseed = {seed}\n\n'
        f"[goal]\nposition = [{goal[0]:.4f}, {goal[1]:.4f}, {goal[2]:.4f}]\n\n"
        + "\n".join(obstacles)
    )


if __name__ == "__main__":
    main()
