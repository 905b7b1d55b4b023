"""A pybullet world: the arm, the floor and scripted obstacles, in the robot's base frame.

One world serves three users: the ``pybullet`` arm backend (dynamic, velocity-controlled joints),
the emulated skin (ray casts from sensor poses) and the benchmark's ground truth (closest points
between the robot's collision shapes and the obstacles). With ``kinematic=True`` the joints are
set directly from measured values (the skin emulator of a real or remote robot).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from hal.errors import HardwareInitError

FloatArray = NDArray[np.float64]


@dataclass
class Obstacle:
    """A scripted rigid obstacle: pybullet body id, shape and current centre (m, base frame)."""

    body: int
    shape: str
    size: tuple[float, ...]
    position: FloatArray


class SimWorld:
    """Owns one pybullet client (DIRECT unless ``gui``); close() is idempotent.

    Args:
        urdf: absolute URDF path of the arm.
        joints: controlled joint names in order.
        q0: initial joint positions (rad).
        time_step: physics step (s).
        gui: open pybullet's GUI (needs a display).
        kinematic: joints follow set_joints() instead of motors.
        floor: add a plane at z = 0.
    """

    def __init__(
        self,
        urdf: str,
        joints: Sequence[str],
        q0: Sequence[float],
        time_step: float = 0.001,
        gui: bool = False,
        kinematic: bool = False,
        floor: bool = True,
    ) -> None:
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self.client < 0:
            raise HardwareInitError("pybullet: cannot connect to a physics server")
        self._closed = False
        self.time_step = time_step
        self.kinematic = kinematic
        c = self.client
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setTimeStep(time_step, physicsClientId=c)
        self.floor_body: int | None = None
        if floor:
            shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
            self.floor_body = pb.createMultiBody(0, shape, physicsClientId=c)
        try:
            self.robot = pb.loadURDF(
                urdf,
                useFixedBase=True,
                physicsClientId=c,
            )
        except pb.error as exc:
            self.close()
            raise HardwareInitError(f"pybullet: cannot load URDF {urdf}: {exc}") from exc
        names: dict[str, int] = {}
        base_name = pb.getBodyInfo(self.robot, physicsClientId=c)[0].decode()
        #: link name -> pybullet link index (-1 is the base link)
        self.link_index: dict[str, int] = {base_name: -1}
        for j in range(pb.getNumJoints(self.robot, physicsClientId=c)):
            info = pb.getJointInfo(self.robot, j, physicsClientId=c)
            names[info[1].decode()] = j
            self.link_index[info[12].decode()] = j
        missing = [n for n in joints if n not in names]
        if missing:
            self.close()
            raise HardwareInitError(f"pybullet: joints {missing} not in {urdf}")
        self.joint_ids = [names[n] for n in joints]
        self.n = len(self.joint_ids)
        self.obstacles: list[Obstacle] = []
        self.set_joints(q0)
        if not kinematic:
            # release the default position motors so velocity control is the only actuator
            pb.setJointMotorControlArray(
                self.robot,
                self.joint_ids,
                pb.VELOCITY_CONTROL,
                targetVelocities=[0.0] * self.n,
                forces=[0.0] * self.n,
                physicsClientId=c,
            )
        self.t = 0.0

    # -- robot -----------------------------------------------------------------------------
    def set_joints(self, q: Sequence[float], dq: Sequence[float] | None = None) -> None:
        """Teleport the joints to ``q`` (rad) with velocities ``dq`` (rad/s, default 0)."""
        for i, jid in enumerate(self.joint_ids):
            v = 0.0 if dq is None else float(dq[i])
            pb.resetJointState(self.robot, jid, float(q[i]), v, physicsClientId=self.client)

    def joint_states(self, q: FloatArray, dq: FloatArray, tau: FloatArray) -> None:
        """Fill ``q`` (rad), ``dq`` (rad/s) and ``tau`` (N·m, applied motor torque) in place."""
        states = pb.getJointStates(self.robot, self.joint_ids, physicsClientId=self.client)
        for i, s in enumerate(states):
            q[i] = s[0]
            dq[i] = s[1]
            tau[i] = s[3]

    def command_velocity(
        self, dq: Sequence[float] | FloatArray, max_force: Sequence[float]
    ) -> None:
        """Velocity motors on every controlled joint, torque-limited by ``max_force`` (N·m)."""
        pb.setJointMotorControlArray(
            self.robot,
            self.joint_ids,
            pb.VELOCITY_CONTROL,
            targetVelocities=list(dq),
            forces=list(max_force),
            physicsClientId=self.client,
        )

    def step(self) -> None:
        """Advance the physics by one time step."""
        pb.stepSimulation(physicsClientId=self.client)
        self.t += self.time_step

    # -- obstacles ---------------------------------------------------------------------------
    def add_sphere(self, radius: float, position: Sequence[float]) -> Obstacle:
        """Add a kinematic sphere of ``radius`` (m) centred at ``position`` (m)."""
        c = self.client
        col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=c)
        vis = pb.createVisualShape(
            pb.GEOM_SPHERE, radius=radius, rgbaColor=[1, 0.3, 0.2, 1], physicsClientId=c
        )
        body = pb.createMultiBody(0, col, vis, basePosition=list(position), physicsClientId=c)
        obs = Obstacle(body, "sphere", (radius,), np.asarray(position, dtype=float))
        self.obstacles.append(obs)
        return obs

    def add_box(self, half_extents: Sequence[float], position: Sequence[float]) -> Obstacle:
        """Add a kinematic axis-aligned box of ``half_extents`` (m) centred at ``position``."""
        c = self.client
        col = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=list(half_extents), physicsClientId=c
        )
        vis = pb.createVisualShape(
            pb.GEOM_BOX,
            halfExtents=list(half_extents),
            rgbaColor=[0.3, 0.5, 1, 1],
            physicsClientId=c,
        )
        body = pb.createMultiBody(0, col, vis, basePosition=list(position), physicsClientId=c)
        obs = Obstacle(body, "box", tuple(half_extents), np.asarray(position, dtype=float))
        self.obstacles.append(obs)
        return obs

    def move_obstacle(self, obs: Obstacle, position: Sequence[float]) -> None:
        """Teleport an obstacle's centre to ``position`` (m)."""
        obs.position[:] = position
        pb.resetBasePositionAndOrientation(
            obs.body, list(position), [0, 0, 0, 1], physicsClientId=self.client
        )

    # -- queries -----------------------------------------------------------------------------
    def ray_cast(
        self, origins: FloatArray, ends: FloatArray, out_fraction: FloatArray
    ) -> NDArray[np.int64]:
        """Cast rays ``origins[i] -> ends[i]`` (m); fill hit fractions (1.0 = no hit).

        Returns:
            The body id hit by each ray (-1 for none).
        """
        n = len(origins)
        bodies = np.full(n, -1, dtype=np.int64)
        if n == 0:
            return bodies
        hits = pb.rayTestBatch(origins.tolist(), ends.tolist(), physicsClientId=self.client)
        for i, h in enumerate(hits):
            bodies[i] = h[0]
            out_fraction[i] = h[2] if h[0] >= 0 else 1.0
        return bodies

    def min_clearance(self, max_distance: float = 1.0) -> float:
        """Smallest distance (m) between the robot's collision shapes and any obstacle.

        Negative or zero means contact; ``max_distance`` when nothing is closer than that.
        """
        best = max_distance
        for obs in self.obstacles:
            pts = pb.getClosestPoints(
                self.robot, obs.body, max_distance, physicsClientId=self.client
            )
            for p in pts:
                if p[8] < best:
                    best = p[8]
        return float(best)

    def close(self) -> None:
        """Disconnect from pybullet; safe to call twice."""
        if not self._closed:
            self._closed = True
            try:
                pb.disconnect(physicsClientId=self.client)
            except pb.error:
                pass
