"""Controller benchmark: wall time of each controller's ``compute()`` on the same cycles.

    python benchmarks/controllers.py [--cycles N] [--seed S]

A recorded sequence of cycles is replayed to every controller in turn (in order, so warm starts
see what they would see in the loop): the arm follows goals with the ``qp`` controller while a
sphere (radius 0.08 m) sweeps past it. Each cycle's cloud has 162 points: up to 100 on the
sphere's surface facing the arm (with the sphere's velocity as their estimate) and the rest on a
wall behind the robot (x = -0.6 m, static). ``kin.update(q)`` is done before the timer starts,
as the loop does; the timed call is ``compute()`` alone, which includes the controller's own
body-model update, distances, IK and (for ``qp``) the QP solve when one is needed.
"""

from __future__ import annotations

import argparse
import gc
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hal.types import FloatArray
from skind.config import IkConfig, RobotConfig
from skind.control.base import Controller
from skind.control.factory import make_controller
from skind.control.qp import QpController
from skind.control.task import TaskRef
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics
from skind.types import ObstacleCloud

PERIOD = 0.001
N_POINTS = 162
GOALS = ((0.45, 0.25, 0.40), (0.40, -0.25, 0.30), (0.55, 0.0, 0.55), (0.30, 0.0, 0.49))


@dataclass
class Cycle:
    q: FloatArray
    xdot: FloatArray
    points: FloatArray
    velocities: FloatArray


def sphere_cloud(
    rng: np.random.Generator, center: FloatArray, velocity: FloatArray, toward: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Up to 100 points on the sphere's half facing ``toward`` plus wall points: 162 in all."""
    dirs = rng.normal(size=(200, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    facing = dirs[dirs @ (toward - center) > 0.0][:100]
    sphere = center + 0.08 * facing
    wall = np.c_[
        np.full(N_POINTS - len(sphere), -0.6),
        rng.uniform(-0.6, 0.6, N_POINTS - len(sphere)),
        rng.uniform(0.05, 1.0, N_POINTS - len(sphere)),
    ]
    pts = np.vstack([sphere, wall])
    vel = np.zeros_like(pts)
    vel[: len(sphere)] = velocity
    return pts, vel


def record(robot: RobotConfig, cycles: int, seed: int) -> list[Cycle]:
    """Run ``qp`` in closed loop (q += qdot T) and keep every cycle's inputs."""
    rng = np.random.default_rng(seed)
    kin = Kinematics(robot.urdf, robot.joints, robot.tool.link, robot.tool.xyz, robot.tool.rpy)
    ctrl = make_controller("qp", kin, robot.limits, IkConfig(), PERIOD)
    q = np.array(robot.q_home)
    cloud = ObstacleCloud(N_POINTS)
    task = TaskRef(np.zeros(6), False)
    out = np.zeros(7)
    seq = []
    for k in range(cycles):
        goal = np.array(GOALS[(k // 1500) % len(GOALS)])
        phase = (k % 3000) / 3000.0
        center = np.array([0.45, -0.6 + 1.2 * phase, 0.35 + 0.1 * np.sin(2 * np.pi * phase)])
        velocity = np.array([0.0, 1.2 / (3000 * PERIOD), 0.0])
        kin.update(q)
        p = kin.tool_pose()[0]
        pts, vel = sphere_cloud(rng, center, velocity, p)
        cloud.set_points(pts, vel)
        v = 3.0 * (goal - p)
        s = float(np.linalg.norm(v))
        task.xdot[:3] = v if s <= 0.25 else v * (0.25 / s)
        seq.append(Cycle(q.copy(), task.xdot.copy(), pts, vel))
        ctrl.compute(kin, q, np.zeros(7), task, cloud, out)
        q = q + PERIOD * out
    return seq


def replay(kind: str, robot: RobotConfig, seq: list[Cycle]) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Per-cycle compute() time (us) and, per cycle, whether the QP was solved."""
    kin = Kinematics(robot.urdf, robot.joints, robot.tool.link, robot.tool.xyz, robot.tool.rpy)
    body = BodyModel(kin)
    ctrl: Controller = make_controller(kind, kin, robot.limits, IkConfig(), PERIOD, body=body)
    cloud = ObstacleCloud(N_POINTS)
    task = TaskRef(np.zeros(6), False)
    out, dq = np.zeros(7), np.zeros(7)
    times = np.zeros(len(seq))
    solved = np.zeros(len(seq), dtype=bool)
    gc.collect()
    gc.disable()
    try:
        for i, c in enumerate(seq):
            kin.update(c.q)
            cloud.set_points(c.points, c.velocities)
            task.xdot[:] = c.xdot
            before = ctrl.solves if isinstance(ctrl, QpController) else 0
            t0 = time.perf_counter_ns()
            ctrl.compute(kin, c.q, dq, task, cloud, out)
            times[i] = (time.perf_counter_ns() - t0) / 1000.0
            if isinstance(ctrl, QpController):
                solved[i] = ctrl.solves > before
    finally:
        gc.enable()
    return times, solved


def reference_op_us() -> float:
    """p50 of one tiny numpy ufunc call (us): a yardstick for how loaded the machine is."""
    x = np.zeros(7)
    ts = []
    for _ in range(20000):
        t0 = time.perf_counter_ns()
        np.add(x, x, out=x)
        ts.append(time.perf_counter_ns() - t0)
    return float(np.percentile(ts, 50)) / 1000.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=6000)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    robot = RobotConfig()
    seq = record(robot, args.cycles, args.seed)
    print(
        f"{args.cycles} cycles, {N_POINTS} points, "
        f"{len(BodyModel(Kinematics(robot.urdf, robot.joints)).links)} capsules; "
        f"numpy ufunc call p50 {reference_op_us():.2f} us"
    )
    print(f"{'controller':<12}{'p50 us':>9}{'p99 us':>9}{'max us':>9}   notes")
    for kind in ("none", "qp", "flacco"):
        times, solved = replay(kind, robot, seq)
        p50, p99 = np.percentile(times, [50, 99])
        note = ""
        if solved.any():
            s50, s99 = np.percentile(times[solved], [50, 99])
            n50 = np.percentile(times[~solved], 50) if (~solved).any() else float("nan")
            note = (
                f"QP solved in {solved.mean():.0%} of cycles: those p50 {s50:.1f} / "
                f"p99 {s99:.1f} us, the others p50 {n50:.1f} us (build + solve ~"
                f"{s50 - n50:.0f} us)"
            )
        print(f"{kind:<12}{p50:>9.1f}{p99:>9.1f}{times.max():>9.1f}   {note}")


if __name__ == "__main__":
    main()
