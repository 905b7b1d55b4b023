"""A pybullet world: the arm, the floor and scripted obstacles, in the robot's base frame.

One world serves three users: the ``pybullet`` arm backend (dynamic, velocity-controlled joints),
the emulated skin (ray casts from sensor poses) and the benchmark's ground truth (closest points
between the robot's collision shapes and the obstacles). With ``kinematic=True`` the joints are
set directly from measured values (the skin emulator of a real or remote robot).

Optionally (:meth:`SimWorld.enable_sensing`) a :class:`SensingWorld` holds what the skin's rays
hit, in primitive shapes cast in closed form: the floor plane, a mirror of every obstacle (kept
in sync by :meth:`SimWorld.add_sphere`, :meth:`~SimWorld.add_box` and
:meth:`~SimWorld.move_obstacle`) and a proxy of the robot made of capsules, moved to the robot's
link poses by :meth:`SimWorld.sense_poses`; the capsules contain the collision meshes, against
which the skin emulator casts again (in this client) only the few rays the capsules stop:
Bullet's casts against the Panda's convex collision meshes are slow next to a closed form, and
the skin casts tens of rays per 1 ms cycle. The physics and the ground truth stay on the real
collision meshes.

Contacts between the floor and robot links that can never reach it (the fixed base, and links
whose frame origin no joint moves while their collision geometry stays clear of the floor) are
disabled: they cannot change the dynamics, and the plane's unbounded AABB would otherwise make
Bullet test them every step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from hal.errors import HardwareInitError
from hal.jit import kernel
from hal.types import FloatArray, IntArray

#: A position (m) and a quaternion (x, y, z, w) as pybullet returns them.
Pose = tuple[Sequence[float], Sequence[float]]
#: One capsule of the robot's sensing proxy: link name, the segment's ends ``a`` and ``b`` in the
#: link's URDF frame (m), radius (m). The shape of the controller's body capsules, as plain types.
ProxyCapsule = tuple[str, Sequence[float], Sequence[float], float]

#: links whose collision geometry stays at least this far (m) above the floor keep no floor pair
_FLOOR_CLEARANCE = 0.05


@dataclass
class Obstacle:
    """A scripted rigid obstacle: pybullet body id, shape and current centre (m, base frame).

    ``sensing_index`` is its row among the sensing world's spheres or boxes (-1: none).
    """

    body: int
    shape: str
    size: tuple[float, ...]
    position: FloatArray
    sensing_index: int = -1


@kernel
def transform_points(poses: FloatArray, row: int, local: FloatArray, out: FloatArray) -> None:
    """``out[i] = R local[i] + p`` for the pose ``poses[row]`` (x y z, quaternion x y z w)."""
    px, py, pz = poses[row, 0], poses[row, 1], poses[row, 2]
    x, y, z, w = poses[row, 3], poses[row, 4], poses[row, 5], poses[row, 6]
    r00 = 1.0 - 2.0 * (y * y + z * z)
    r01 = 2.0 * (x * y - z * w)
    r02 = 2.0 * (x * z + y * w)
    r10 = 2.0 * (x * y + z * w)
    r11 = 1.0 - 2.0 * (x * x + z * z)
    r12 = 2.0 * (y * z - x * w)
    r20 = 2.0 * (x * z - y * w)
    r21 = 2.0 * (y * z + x * w)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    for i in range(local.shape[0]):
        lx, ly, lz = local[i, 0], local[i, 1], local[i, 2]
        out[i, 0] = r00 * lx + r01 * ly + r02 * lz + px
        out[i, 1] = r10 * lx + r11 * ly + r12 * lz + py
        out[i, 2] = r20 * lx + r21 * ly + r22 * lz + pz


@kernel
def _place_capsules(poses: FloatArray, rows: IntArray, local: FloatArray, out: FloatArray) -> None:
    """World segment ends ``out`` (2n, 3) of capsules ``local`` (2n, 3: a's, then b's)."""
    n = rows.shape[0]
    for k in range(n):
        transform_points(poses, rows[k], local[k : k + 1], out[k : k + 1])
        transform_points(poses, rows[k], local[n + k : n + k + 1], out[n + k : n + k + 1])


class Ray(NamedTuple):
    """A ray ``o + t d`` (m; ``t`` runs over [0, 1] along its length) and ``dd = |d|²``."""

    ox: float
    oy: float
    oz: float
    dx: float
    dy: float
    dz: float
    dd: float


class Scene(NamedTuple):
    """What a cast's rays may hit: a :class:`SensingWorld`'s arrays and body ids.

    Attributes:
        floor: body id of the plane z = 0 (none if negative).
        sphere_centre, sphere_radius, sphere_body: the spheres (m) and their body ids.
        box_centre, box_half, box_body: the axis-aligned boxes (m) and their body ids.
        segments: ``(2k, 3)`` the robot proxy's capsule ends, a's then b's (m).
        radius: ``(k,)`` the capsules' radii (m).
        robot: body id of the proxy.

    """

    floor: int
    sphere_centre: FloatArray
    sphere_radius: FloatArray
    sphere_body: IntArray
    box_centre: FloatArray
    box_half: FloatArray
    box_body: IntArray
    segments: FloatArray
    radius: FloatArray
    robot: int


class RayHits(NamedTuple):
    """Per ray: the body hit first (-1: none), the hit's fraction (1.0: none), doubt (0/1)."""

    bodies: IntArray
    fractions: FloatArray
    doubt: IntArray


@kernel
def _sphere_entry(ray: Ray, cx: float, cy: float, cz: float, rr: float) -> float:
    """Smallest t >= 0 with |o + t d - c| = r (``rr`` = r²), or -1."""
    ux, uy, uz = ray.ox - cx, ray.oy - cy, ray.oz - cz
    b = ux * ray.dx + uy * ray.dy + uz * ray.dz
    c = ux * ux + uy * uy + uz * uz - rr
    h = b * b - ray.dd * c
    if h < 0.0:
        return -1.0
    t = (-b - math.sqrt(h)) / ray.dd
    return t if t >= 0.0 else -1.0


@kernel
def _capsule_entry(ray: Ray, seg: FloatArray, k: int, n: int, r: float) -> float:
    """First entry t >= 0 of the ray o + t d into capsule ``k`` (ends ``seg[k]``, ``seg[n+k]``).

    -1 when it enters none, or starts inside (as for Bullet's convex shapes, no hit then).
    From outside the capsule (convex), the first entry is the earliest entry into one of its
    pieces: the side of the finite cylinder, or either end sphere.
    """
    ox, oy, oz, dx, dy, dz, dd = ray
    ax, ay, az = seg[k, 0], seg[k, 1], seg[k, 2]
    bx, by, bz = seg[n + k, 0], seg[n + k, 1], seg[n + k, 2]
    rr = r * r
    ux, uy, uz = bx - ax, by - ay, bz - az
    uu = ux * ux + uy * uy + uz * uz
    wx, wy, wz = ox - ax, oy - ay, oz - az
    uw = ux * wx + uy * wy + uz * wz
    s = 0.0 if uu <= 0.0 else min(max(uw / uu, 0.0), 1.0)
    ex, ey, ez = wx - s * ux, wy - s * uy, wz - s * uz
    if ex * ex + ey * ey + ez * ez < rr:
        return -1.0  # the origin is inside
    t = -1.0
    ud = ux * dx + uy * dy + uz * dz
    qa = uu * dd - ud * ud
    if qa > 1e-18 * uu * dd:  # the side of the cylinder (not parallel to the axis)
        wd = wx * dx + wy * dy + wz * dz
        ww = wx * wx + wy * wy + wz * wz
        qb = uu * wd - uw * ud
        qc = uu * ww - uw * uw - rr * uu
        h = qb * qb - qa * qc
        if h >= 0.0:
            tc = (-qb - math.sqrt(h)) / qa
            y = uw + tc * ud
            if tc >= 0.0 and 0.0 <= y <= uu:
                t = tc
    ta = _sphere_entry(ray, ax, ay, az, rr)
    if ta >= 0.0 and (t < 0.0 or ta < t):
        t = ta
    tb = _sphere_entry(ray, bx, by, bz, rr)
    if tb >= 0.0 and (t < 0.0 or tb < t):
        t = tb
    return t


@kernel
def _slab(o: float, d: float, e: float, t0: float, t1: float) -> tuple[float, float]:
    """Narrow the ray's interval [t0, t1] to the slab |o + t d| <= e (empty: t0 > t1)."""
    if d == 0.0:
        return (t0, t1) if -e <= o <= e else (1.0, 0.0)
    ta = (-e - o) / d
    tb = (e - o) / d
    if ta > tb:
        ta, tb = tb, ta
    return max(t0, ta), min(t1, tb)


@kernel
def _box_entry(ray: Ray, c: FloatArray, h: FloatArray, k: int) -> float:
    """First entry t >= 0 of the ray into axis-aligned box ``k`` (centre, half extents), or -1.

    The entry is the latest of the three slabs' entries, if before the earliest exit; a ray
    starting inside (entry below 0) reports none.
    """
    t0, t1 = _slab(ray.ox - c[k, 0], ray.dx, h[k, 0], -math.inf, math.inf)
    t0, t1 = _slab(ray.oy - c[k, 1], ray.dy, h[k, 1], t0, t1)
    t0, t1 = _slab(ray.oz - c[k, 2], ray.dz, h[k, 2], t0, t1)
    if t0 > t1 or t0 < 0.0:
        return -1.0
    return t0


@kernel
def _cast(starts: FloatArray, ends: FloatArray, scene: Scene, hits: RayHits) -> None:
    """Each ray's nearest hit ``starts[i] -> ends[i]``: body id and fraction, or (-1, 1.0).

    The floor (the plane z = 0, both sides), the spheres and boxes and the robot proxy's
    capsules of ``scene``. ``hits.doubt[i]`` is 1 where the nearest hit is a capsule (the robot
    may stop the ray there or later, or not at all), else 0.
    """
    floor = scene.floor
    robot = scene.robot
    s_centre = scene.sphere_centre
    s_radius = scene.sphere_radius
    s_body = scene.sphere_body
    b_body = scene.box_body
    radius = scene.radius
    n = radius.shape[0]
    for i in range(starts.shape[0]):
        ox, oy, oz = starts[i, 0], starts[i, 1], starts[i, 2]
        dx, dy, dz = ends[i, 0] - ox, ends[i, 1] - oy, ends[i, 2] - oz
        dd = dx * dx + dy * dy + dz * dz
        ray = Ray(ox, oy, oz, dx, dy, dz, dd)
        best = 2.0
        hit = -1
        if floor >= 0 and dz != 0.0 and oz * (oz + dz) <= 0.0:
            best = -oz / dz
            hit = floor
        for k in range(s_radius.shape[0]):
            rk = s_radius[k]
            t = _sphere_entry(ray, s_centre[k, 0], s_centre[k, 1], s_centre[k, 2], rk * rk)
            if 0.0 <= t < best:
                best = t
                hit = s_body[k]
        for k in range(scene.box_half.shape[0]):
            t = _box_entry(ray, scene.box_centre, scene.box_half, k)
            if 0.0 <= t < best:
                best = t
                hit = b_body[k]
        for k in range(n):
            t = _capsule_entry(ray, scene.segments, k, n, radius[k])
            if 0.0 <= t < best:
                best = t
                hit = robot
        hits.doubt[i] = 1 if hit == robot and best <= 1.0 else 0
        if hit >= 0 and best <= 1.0:
            hits.bodies[i] = hit
            hits.fractions[i] = best
        else:
            hits.bodies[i] = -1
            hits.fractions[i] = 1.0


@kernel
def _ray_scene(
    starts: FloatArray,
    ends: FloatArray,
    floor: int,
    s_centre: FloatArray,
    s_radius: FloatArray,
    s_body: IntArray,
    b_centre: FloatArray,
    b_half: FloatArray,
    b_body: IntArray,
    seg: FloatArray,
    radius: FloatArray,
    robot: int,
    bodies: IntArray,
    fractions: FloatArray,
    doubt: IntArray,
) -> None:
    """:func:`_cast` on plain arrays (from Python: numba types tuple arguments slowly)."""
    scene = Scene(floor, s_centre, s_radius, s_body, b_centre, b_half, b_body, seg, radius, robot)
    _cast(starts, ends, scene, RayHits(bodies, fractions, doubt))


class SensingWorld:
    """What the emulated skin's rays hit, in closed form: primitive shapes only.

    The floor plane (z = 0), a mirror of every obstacle (spheres and axis-aligned boxes) and a
    proxy of the robot made of capsules, each ray cast analytically (numba, :meth:`ray_test`).
    Hits name the bodies of the :class:`SimWorld` they stand for (its floor, its obstacles,
    ``robot`` for the proxy), so a reading means the same in either world. Bullet casts a ray
    at a convex mesh or a capsule iteratively (a convex cast for every shape whose AABB the ray
    crosses, and rays leaving the arm's surface cross several); a closed form is orders of
    magnitude cheaper, and the tens of rays of a 1 ms cycle need no round trip through
    pybullet. As with Bullet's convex shapes, a ray that
    starts inside a sphere, box or capsule does not hit it (Bullet itself is not consistent
    there: a ray from inside its sphere reports a hit at 0 about half the time); the plane is
    hit from both sides. Closed forms are exact where Bullet's casts stop up to about a
    millimetre short of a surface.

    The capsules contain the robot's collision meshes, so a ray can only meet the robot if
    the proxy may stop it: :meth:`ray_test` marks those rays (``doubt``) for whoever knows the
    meshes (the skin emulator casts them again at the real robot).

    Args:
        floor: body id of the floor (None: no floor).
        robot: body id that proxy hits report.
        rows: per capsule, the row of its link in the pose arrays given to :meth:`place_robot`
            (the world's: link index + 1).
        a, b: (n, 3) capsule segment ends in their links' URDF frames (m).
        radius: (n,) capsule radii (m).
    """

    def __init__(
        self,
        floor: int | None,
        robot: int,
        rows: Sequence[int] = (),
        a: FloatArray | None = None,
        b: FloatArray | None = None,
        radius: Sequence[float] = (),
    ) -> None:
        self.floor = -1 if floor is None else int(floor)
        self.robot = int(robot)
        n = len(radius)
        self.rows = np.asarray(rows, dtype=np.int64).reshape(n)
        self._local = np.zeros((2 * n, 3))
        if n:
            assert a is not None and b is not None
            self._local[:n] = a
            self._local[n:] = b
        #: (n,) capsule radii (m)
        self.radius = np.asarray(radius, dtype=float).reshape(n)
        #: (2n, 3) the capsules' segment ends in the world (a's, then b's), after place_robot
        self.segments = np.zeros((2 * n, 3))
        #: spheres: centres (m), radii (m), body ids
        self.sphere_centre = np.zeros((0, 3))
        self.sphere_radius = np.zeros(0)
        self.sphere_body = np.zeros(0, dtype=np.int64)
        #: axis-aligned boxes: centres (m), half extents (m), body ids
        self.box_centre = np.zeros((0, 3))
        self.box_half = np.zeros((0, 3))
        self.box_body = np.zeros(0, dtype=np.int64)

    @property
    def n_capsules(self) -> int:
        """Capsules in the robot proxy."""
        return int(self.radius.shape[0])

    def place_robot(self, poses: FloatArray) -> None:
        """Move the proxy to link poses ``poses`` (k, 7: x y z, quaternion x y z w)."""
        _place_capsules(poses, self.rows, self._local, self.segments)

    def add_sphere(self, body: int, radius: float, position: Sequence[float] | FloatArray) -> int:
        """Mirror sphere ``body`` of ``radius`` (m) at ``position`` (m); returns its index."""
        self.sphere_centre = np.vstack([self.sphere_centre, np.asarray(position, float)])
        self.sphere_radius = np.append(self.sphere_radius, float(radius))
        self.sphere_body = np.append(self.sphere_body, np.int64(body))
        return len(self.sphere_radius) - 1

    def add_box(
        self, body: int, half_extents: Sequence[float], position: Sequence[float] | FloatArray
    ) -> int:
        """Mirror axis-aligned box ``body`` (half extents, centre; m); returns its index."""
        self.box_centre = np.vstack([self.box_centre, np.asarray(position, float)])
        self.box_half = np.vstack([self.box_half, np.asarray(half_extents, float)])
        self.box_body = np.append(self.box_body, np.int64(body))
        return len(self.box_body) - 1

    def ray_test(
        self,
        starts: FloatArray,
        ends: FloatArray,
        bodies: IntArray,
        fractions: FloatArray,
        doubt: IntArray | None = None,
    ) -> None:
        """Cast rays ``starts[i] -> ends[i]`` (m) at everything.

        Fills ``bodies`` (n,) with the body id each ray hits first (-1: none) and
        ``fractions`` (n,) with the hit's fraction of the ray (1.0: none), and ``doubt`` (n,),
        if given, with 1 where the proxy is hit first: the rays that the collision meshes
        within the capsules may stop (or not); 0 elsewhere.
        """
        n = len(starts)
        flags = np.zeros(n, dtype=np.int64) if doubt is None else doubt
        _ray_scene(
            starts,
            ends,
            self.floor,
            self.sphere_centre,
            self.sphere_radius,
            self.sphere_body,
            self.box_centre,
            self.box_half,
            self.box_body,
            self.segments,
            self.radius,
            self.robot,
            bodies,
            fractions,
            flags,
        )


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
        proxy: capsules of a sensing world to create now (see :meth:`enable_sensing`).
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
        proxy: Sequence[ProxyCapsule] | None = None,
    ) -> None:
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self.client < 0:
            raise HardwareInitError("pybullet: cannot connect to a physics server")
        self._closed = False
        self.urdf = urdf
        self.time_step = time_step
        self.kinematic = kinematic
        #: the sensing world of the skin's rays (None until :meth:`enable_sensing`)
        self.sensing: SensingWorld | None = None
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
        #: pybullet link index -> index of its parent link (-1: the base)
        self._parent: dict[int, int] = {}
        #: movable (revolute or prismatic) joint ids and their types and limits
        self._movable: list[tuple[int, int, float, float]] = []
        for j in range(pb.getNumJoints(self.robot, physicsClientId=c)):
            info = pb.getJointInfo(self.robot, j, physicsClientId=c)
            names[info[1].decode()] = j
            self.link_index[info[12].decode()] = j
            self._parent[j] = int(info[16])
            if info[2] in (pb.JOINT_REVOLUTE, pb.JOINT_PRISMATIC):
                self._movable.append((j, int(info[2]), float(info[8]), float(info[9])))
        missing = [n for n in joints if n not in names]
        if missing:
            self.close()
            raise HardwareInitError(f"pybullet: joints {missing} not in {urdf}")
        self.joint_ids = [names[n] for n in joints]
        self.n = len(self.joint_ids)
        self.obstacles: list[Obstacle] = []
        # the base's URDF frame (pybullet reports the base's inertial frame; the base is fixed)
        pos, orn = pb.getBasePositionAndOrientation(self.robot, physicsClientId=c)
        dyn = pb.getDynamicsInfo(self.robot, -1, physicsClientId=c)
        ipos, iorn = pb.invertTransform(dyn[3], dyn[4], physicsClientId=c)
        self._base_frame: Pose = pb.multiplyTransforms(pos, orn, ipos, iorn, physicsClientId=c)
        #: robot links whose contacts with the floor are disabled (-1: the base)
        self.floor_pairs_off: list[int] = self._disable_floor_pairs() if floor else []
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
        # the base's pose row and the link queries of sense_poses (by highest link index)
        self._base_row = tuple(self._base_frame[0]) + tuple(self._base_frame[1])
        self._proxy_top = -1
        self._queries: dict[int, list[int]] = {}
        if proxy is not None:
            self.enable_sensing(proxy)

    # -- robot -----------------------------------------------------------------------------
    def set_joints(
        self, q: Sequence[float] | FloatArray, dq: Sequence[float] | FloatArray | None = None
    ) -> None:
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

    def link_frame(self, link: int) -> Pose:
        """World pose of a link's URDF frame (-1: the base), running forward kinematics first.

        pybullet's ``getLinkState`` 4/5 and this base pose are the URDF link frames pinocchio
        places; ``getBasePositionAndOrientation`` is the base's inertial frame (5 cm higher on
        the Panda).
        """
        if link < 0:
            return self._base_frame
        st = pb.getLinkState(
            self.robot, link, computeForwardKinematics=1, physicsClientId=self.client
        )
        return st[4], st[5]

    # -- bounds on motion --------------------------------------------------------------------
    def _link_origins_and_extents(self) -> tuple[dict[int, FloatArray], dict[int, float]]:
        """Each link frame's world origin now and the reach of its collision geometry from it.

        The reach (m) is the farthest corner of the link's AABB: an upper bound that holds in
        every configuration, the geometry being fixed in the link frame.
        """
        c = self.client
        origins: dict[int, FloatArray] = {}
        extent: dict[int, float] = {}
        for link in (-1, *self._parent):
            origins[link] = np.array(self.link_frame(link)[0], dtype=float)
            lo, hi = pb.getAABB(self.robot, link, physicsClientId=c)
            corners = np.array(
                [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
            )
            extent[link] = float(np.max(np.linalg.norm(corners - origins[link], axis=1)))
        return origins, extent

    def _disable_floor_pairs(self) -> list[int]:
        """Disable the floor's contacts with links that cannot reach it; returns those links.

        The base is fixed. Another link qualifies when no joint moves its frame origin (checked
        on a few joint configurations) and its collision geometry, within ``extent`` of that
        origin in every configuration, stays ``_FLOOR_CLEARANCE`` above the floor.
        """
        c = self.client
        saved = [pb.getJointState(self.robot, j, physicsClientId=c)[:2] for j, *_ in self._movable]
        origins, extent = self._link_origins_and_extents()
        fixed = set(self._parent)
        rng = np.random.default_rng(0)
        for _ in range(3):
            for j, _kind, lo, hi in self._movable:
                a, b = (lo, hi) if hi > lo else (-math.pi, math.pi)
                pb.resetJointState(self.robot, j, float(rng.uniform(a, b)), physicsClientId=c)
            for link in list(fixed):
                if np.linalg.norm(np.array(self.link_frame(link)[0]) - origins[link]) > 1e-6:
                    fixed.discard(link)
        for (j, *_), (q, dq) in zip(self._movable, saved, strict=True):
            pb.resetJointState(self.robot, j, q, dq, physicsClientId=c)
        off = [-1, *sorted(k for k in fixed if origins[k][2] - extent[k] > _FLOOR_CLEARANCE)]
        assert self.floor_body is not None
        for link in off:
            pb.setCollisionFilterPair(self.robot, self.floor_body, link, -1, 0, physicsClientId=c)
        return off

    def motion_bound(self) -> tuple[list[int], FloatArray]:
        """Movable joints and how far each can move the robot's collision geometry.

        Returns the ids of every revolute or prismatic joint and per joint a factor ``r_j``
        (m/rad for a revolute joint, 1 for a prismatic one) such that between any two
        configurations ``q`` and ``q'`` no point of the collision geometry moves more than
        ``sum_j r_j |q'_j - q_j|`` (m). Proof: along the straight joint-space segment from q to q'
        a point's speed is at most ``sum_j r_j |dq_j/ds|`` when ``r_j`` bounds, in every
        configuration, the distance from joint j's axis of every point it moves. That distance
        is at most the distance to the joint's origin (its child link's frame origin, on the
        axis), which the triangle inequality bounds by the frame offsets down the chain (fixed
        in each parent, plus the travel of prismatic joints) plus the link's extent.
        """
        origins, extent = self._link_origins_and_extents()
        travel = {
            j: (hi - lo if hi > lo else 0.0)
            for j, kind, lo, hi in self._movable
            if kind == pb.JOINT_PRISMATIC
        }

        def reach(link: int) -> float:
            best = extent[link]
            for child, parent in self._parent.items():
                if parent == link:
                    hop = float(np.linalg.norm(origins[child] - origins[link])) + travel.get(
                        child, 0.0
                    )
                    best = max(best, hop + reach(child))
            return best

        ids = [j for j, *_ in self._movable]
        r = np.array(
            [1.0 if kind == pb.JOINT_PRISMATIC else reach(j) for j, kind, *_ in self._movable]
        )
        return ids, r

    def joint_positions(self, joint_ids: Sequence[int]) -> list[float]:
        """Positions (rad or m) of the given joints."""
        states = pb.getJointStates(self.robot, joint_ids, physicsClientId=self.client)
        return [s[0] for s in states]

    # -- the sensing world -------------------------------------------------------------------
    def enable_sensing(self, capsules: Sequence[ProxyCapsule]) -> SensingWorld:
        """Create the sensing world: the floor, the obstacles so far, and the robot's proxy.

        Args:
            capsules: the robot proxy; links are URDF link names of this robot (the base
                link included).

        Raises:
            ValueError: a capsule's link is not in the robot, or a sensing world exists.
        """
        if self.sensing is not None:
            raise ValueError("this world already has a sensing world")
        unknown = [cap[0] for cap in capsules if cap[0] not in self.link_index]
        if unknown:
            raise ValueError(
                f"sensing proxy: links {unknown} are not in the robot "
                f"(links: {sorted(self.link_index)})"
            )
        links = [self.link_index[cap[0]] for cap in capsules]
        n = len(capsules)
        sw = SensingWorld(
            floor=self.floor_body,
            robot=self.robot,
            rows=[link + 1 for link in links],
            a=np.array([cap[1] for cap in capsules], dtype=float).reshape(n, 3),
            b=np.array([cap[2] for cap in capsules], dtype=float).reshape(n, 3),
            radius=[float(cap[3]) for cap in capsules],
        )
        for obs in self.obstacles:
            self._mirror(sw, obs)
        self.sensing = sw
        self._proxy_top = max(links, default=-1)
        self.sense_poses()  # place the proxy now
        return sw

    def _mirror(self, sw: SensingWorld, obs: Obstacle) -> None:
        if obs.shape == "sphere":
            obs.sensing_index = sw.add_sphere(obs.body, obs.size[0], obs.position)
        else:
            obs.sensing_index = sw.add_box(obs.body, obs.size, obs.position)

    def sense_poses(self, upto: int = -1) -> FloatArray:
        """Link poses now, with the sensing world's robot proxy moved to them.

        One forward-kinematics query (``getLinkStates`` with ``computeForwardKinematics``, so it
        is current after ``stepSimulation`` too) for the links ``0..L`` that the proxy or
        ``upto`` (a link index) need. Returns an array whose row ``l + 1`` is the URDF-frame pose
        of link ``l`` (row 0: the base): x y z, quaternion x y z w. The proxy is moved when
        there is a sensing world.
        """
        top = max(upto, self._proxy_top)
        query = self._queries.get(top)
        if query is None:
            query = self._queries[top] = list(range(top + 1))
        rows = [self._base_row]
        if query:
            states = pb.getLinkStates(
                self.robot, query, computeForwardKinematics=1, physicsClientId=self.client
            )
            rows += [st[4] + st[5] for st in states]
        poses = np.array(rows)
        if self.sensing is not None:
            self.sensing.place_robot(poses)
        return poses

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
        if self.sensing is not None:
            self._mirror(self.sensing, obs)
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
        if self.sensing is not None:
            self._mirror(self.sensing, obs)
        self.obstacles.append(obs)
        return obs

    def move_obstacle(self, obs: Obstacle, position: Sequence[float]) -> None:
        """Teleport an obstacle's centre to ``position`` (m), and its sensing mirror."""
        obs.position[:] = position
        pos = list(position)
        pb.resetBasePositionAndOrientation(obs.body, pos, (0, 0, 0, 1), physicsClientId=self.client)
        sw = self.sensing
        if sw is not None and obs.sensing_index >= 0:
            rows = sw.sphere_centre if obs.shape == "sphere" else sw.box_centre
            rows[obs.sensing_index] = obs.position

    # -- queries -----------------------------------------------------------------------------
    def ray_cast(
        self, origins: FloatArray, ends: FloatArray, out_fraction: FloatArray
    ) -> NDArray[np.int64]:
        """Cast rays ``origins[i] -> ends[i]`` (m) at the real collision shapes; fill fractions.

        A fraction of 1.0 means no hit.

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

    def floor_clearance(self, max_distance: float = 1.0) -> float:
        """Smallest distance (m) between the floor and the robot's links that can reach it.

        The links of :attr:`floor_pairs_off` (the base standing on the floor, links that never
        come near it) are left out. Negative or zero means contact; ``max_distance`` when
        nothing is closer; ``inf`` without a floor.
        """
        if self.floor_body is None:
            return math.inf
        best = max_distance
        off = self.floor_pairs_off
        pts = pb.getClosestPoints(
            self.robot, self.floor_body, max_distance, physicsClientId=self.client
        )
        for p in pts:
            if p[8] < best and p[3] not in off:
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
