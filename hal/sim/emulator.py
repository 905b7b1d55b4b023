"""The emulated skin: a firmware stand-in that ray-casts in a simulated world and speaks CAN.

Each cycle, :meth:`SkinEmulator.tick` (called after the world's joints are current) sends what
real skin units would have sent by then:

* **PROX**: every unit measures all its sensors at its PROX rate (50 Hz nominal) and sends one
  frame per bank of 3. Units start at staggered phases (unit k of N at ``k/N`` of its period) so
  that, as on a real bus, their frames spread over the loop's cycles instead of bursting. Only
  the sensors of the units due this tick are ray-cast, in one batch.
* A sensor's reading: the first hit along its beam up to ``max_range`` (any body, the robot's
  own included, as a real sensor would), plus seeded Gaussian noise, quantised to its
  resolution and clamped to ``[min_range, max_range]``, sent in mm; ``0xFFFF`` when nothing is
  within range, ``0xFFFE`` for a stuck (faulted) sensor and for unused slots.
* **ACCEL/GYRO** at the IMU rate while ``imu_streaming``: the specific force and angular rate in
  the unit frame, ``a = Rᵀ(p̈ − g)`` with ``g = (0, 0, −9.81)`` (a unit at rest reads +9.81 m/s²
  "up"; gravity, tangential and centripetal terms all come out of p̈) and ``ω = Rᵀ ω_world``,
  from central finite differences of the unit frame's last three poses, sampled one IMU period
  apart (so they do not depend on the world's joint velocities being set). A sample sent at t
  describes the unit at t − 1/imu_rate (10 ms).
* **STATUS** at 10 Hz: state ok, sensor count, firmware version, fault flags (bit 0: a stuck
  sensor).

Frames carry the protocol's counters (one per identifier and bank) and CRC. Their
``timestamp`` is the ``t`` given to :meth:`tick`; a python-can ``virtual`` bus keeps it only
if it was opened with ``preserve_timestamps=True`` (see :func:`open_emulator_buses`), which is
what makes recorded frames and recorded joint states share one clock.

Pybullet's link frames: ``getLinkState`` index 4/5 (``worldLinkFramePosition/Orientation``) are
the URDF link frames, the ones pinocchio places; index 0/1 are the inertial (centre of mass)
frames and differ wherever the URDF has an inertial origin, which the Panda's links all do.

Where the rays go (``rays``): by default (``auto``, when the world has one) into the world's
:class:`~hal.sim.world.SensingWorld`: the floor, the obstacles and the robot as the capsules of
its body model, all in closed form; the few rays that meet a capsule first are cast again at
the robot's real collision meshes, so that readings (the arm's own included) are those of the
meshes. With ``meshes`` every ray goes to the world's pybullet client, at the real meshes
(Bullet's iterative convex cast against a mesh is far slower than a closed form). Either way
a unit's rays are precomputed once in its link's frame and hits name the same body ids.

The hot path (one tick per control cycle) does no per-sensor work in Python. With the sensing
world, one forward-kinematics query (``getLinkStates`` with ``computeForwardKinematics``, which
also brings pybullet's link transforms up to date after ``stepSimulation``) gives the link
poses, moves the robot's proxy, and places the due units' rays (URDF link frames); the rays are
cast and reduced to distance codes (the nearest hit in the cone, noise, quantisation) by numba
kernels. With the meshes, rays are stored in each link's *inertial* frame, the frame pybullet
attaches to a link (``rayTestBatch``'s ``parentObjectUniqueId``/``parentLinkIndex``), one
``rayTestBatch`` per link among the due units after one forward-kinematics pass. Rays and
obstacles are then those of the world's current joint positions. The schedules are small heaps
of plain floats, and only the due units are touched. The cost left is mostly python-can's
virtual ``send`` (per frame and receiver, much of it the deep copy python-can makes per
receiver, see :class:`_Frame`).

Fault knobs for tests, mutable at run time: ``drop_rate`` (a frame never reaches the bus; its
counter still advanced, so the receiver counts it lost), ``corrupt_rate`` (one bit flipped after
the CRC), ``stuck_sensors`` (global sensor indices sending ``0xFFFE``), ``silent_units`` (unit
indices sending nothing), ``quiet_buses`` (bus indices on which nothing is sent).

This module imports drivers, pybullet and numba, never skind: all inputs are plain arrays.
"""

from __future__ import annotations

import heapq
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from drivers.skin_can.codec import DIST_FAULT, DIST_FREE, FrameType, UnitState
from drivers.skin_can.crc import CRC8_TABLE, id_prefix_register
from hal.jit import kernel
from hal.sim.world import SensingWorld, SimWorld, transform_points
from hal.types import FloatArray

__all__ = ["EmulatedUnit", "EmulatorStats", "SkinEmulator", "open_emulator_buses"]


GRAVITY = np.array([0.0, 0.0, -9.81])
_PROX = struct.Struct("<HHHB")
_IMU = struct.Struct("<hhhB")
_STATUS = struct.Struct("<BBHHB")
_I16 = 0x7FFF


@dataclass(frozen=True)
class EmulatedUnit:
    """One emulated skin unit, in plain types.

    Attributes:
        unit_id: id on its bus (0..127).
        bus: index into the emulator's bus list.
        link_index: pybullet link index of the link it is mounted on (-1: the base).
        mount: (4, 4) transform link <- unit frame (the IMU's frame).
        sensor_mounts: (n, 4, 4) transforms link <- sensor frame.
        sensor_axis: (n, 3) beam direction in each sensor frame (unit vectors).
        min_range, max_range, resolution, noise_sigma: (n,) sensor parameters (m).
        first_index: global index of sensor 0 (the index the fault knobs use).
        prox_rate_hz: PROX rate per bank (Hz).

    """

    unit_id: int
    bus: int
    link_index: int
    mount: FloatArray
    sensor_mounts: FloatArray
    sensor_axis: FloatArray
    min_range: FloatArray
    max_range: FloatArray
    resolution: FloatArray
    noise_sigma: FloatArray
    first_index: int
    prox_rate_hz: float = 50.0

    @property
    def n_sensors(self) -> int:
        """Number of proximity sensors."""
        return int(self.sensor_mounts.shape[0])


@dataclass
class EmulatorStats:
    """What the emulator did (to compare with a receiver's counters in tests).

    Attributes:
        sent: frames handed to a bus, by type name.
        dropped: frames the drop knob swallowed (their counters advanced).
        corrupted: frames sent with a flipped bit.
        send_errors: exceptions from ``bus.send`` (the frame counts as dropped).
        rays: rays cast.
        recast: rays of the sensing world cast again at the robot's meshes.

    """

    sent: dict[str, int] = field(
        default_factory=lambda: {"PROX": 0, "ACCEL": 0, "GYRO": 0, "STATUS": 0}
    )
    dropped: int = 0
    corrupted: int = 0
    send_errors: int = 0
    rays: int = 0
    recast: int = 0

    @property
    def frames(self) -> int:
        """Frames that reached a bus (sent, corrupted ones included)."""
        return sum(self.sent.values())


class _Frame(can.Message):
    """A reusable outgoing frame whose deep copy is cheap.

    python-can's virtual bus deep-copies every sent message once per listener, and
    ``Message.__deepcopy__`` re-runs the validating constructor. This subclass returns an
    equivalent plain :class:`can.Message` built slot by slot, without the validation.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any] | None) -> can.Message:
        m: can.Message = can.Message.__new__(can.Message)
        m.timestamp = self.timestamp
        m.arbitration_id = self.arbitration_id
        m.is_extended_id = False
        m.is_remote_frame = False
        m.is_error_frame = False
        m.channel = self.channel
        m.dlc = 8
        m.data = bytearray(self.data)
        m.is_fd = False
        m.is_rx = self.is_rx
        m.bitrate_switch = False
        m.error_state_indicator = False
        return m


def _frame(arbitration_id: int) -> _Frame:
    return _Frame(arbitration_id=arbitration_id, is_extended_id=False, dlc=8, data=bytearray(8))


def open_emulator_buses(
    channels: Sequence[str], interface: str = "virtual", **kwargs: Any
) -> list[can.BusABC]:
    """Open one sending bus per channel; ``virtual`` buses keep the emulator's timestamps.

    Args:
        channels: python-can channels, one per skin bus, in the emulator's bus order.
        interface: python-can interface.
        **kwargs: passed to ``can.Bus``.

    Returns:
        The open buses (the caller shuts them down, or passes ``owns_buses=True``).

    """
    extra = dict(kwargs)
    if interface == "virtual":
        extra.setdefault("preserve_timestamps", True)
    out: list[can.BusABC] = []
    try:
        for ch in channels:
            out.append(can.Bus(channel=ch, interface=interface, **extra))
    except Exception:
        for b in out:
            b.shutdown()
        raise
    return out


def _rotation_vector(R: FloatArray) -> FloatArray:
    """Axis-angle vector (rad) of a rotation matrix (the SO(3) log)."""
    c = (np.trace(R) - 1.0) / 2.0
    angle = math.acos(max(-1.0, min(1.0, float(c))))
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = math.sin(angle)
    if s < 1e-9:
        return 0.5 * v  # small angle: log(R) ~ (R - Rᵀ)/2
    return (angle / (2.0 * s)) * v


class SkinEmulator:
    """Emulated skin units in a :class:`SimWorld`, sending on open python-can buses.

    Args:
        world: the pybullet world (its joints must be current whenever :meth:`tick` runs).
        units: the units; global sensor indices are ``first_index + slot``.
        buses: one open bus per bus index used by ``units``.
        imu_rate_hz: ACCEL and GYRO rate while streaming (Hz).
        imu_streaming: start with IMU streaming on (mutable attribute).
        status_rate_hz: STATUS rate (Hz).
        seed: seed of the noise and of the fault knobs (two independent streams).
        drop_rate: probability that a frame is lost (mutable attribute).
        corrupt_rate: probability that a frame gets one flipped bit (mutable attribute).
        firmware_version: STATUS bytes 2-3.
        owns_buses: :meth:`close` shuts the buses down.
        fov: full cone angle (rad) of every sensor's field of view (0: pencil beams).
        fov_rays: rays sampling each cone besides the beam.
        rays: ``sensing`` (the world's sensing world), ``meshes`` (the robot's collision meshes
            in the world's pybullet client) or ``auto`` (the sensing world if there is one).

    Raises:
        ValueError: a bad cone, ``rays`` value, unit or bus index.

    """

    def __init__(
        self,
        world: SimWorld,
        units: Sequence[EmulatedUnit],
        buses: Sequence[can.BusABC],
        imu_rate_hz: float = 100.0,
        imu_streaming: bool = False,
        status_rate_hz: float = 10.0,
        seed: int = 0,
        drop_rate: float = 0.0,
        corrupt_rate: float = 0.0,
        firmware_version: int = 0x0100,
        owns_buses: bool = False,
        fov: float = 0.0,
        fov_rays: int = 0,
        rays: str = "auto",
    ) -> None:
        if fov < 0.0 or fov >= math.pi or fov_rays < 0:
            raise ValueError(f"field of view {fov} rad with {fov_rays} rays is not a cone")
        if rays not in ("auto", "sensing", "meshes"):
            raise ValueError(f"rays must be 'auto', 'sensing' or 'meshes', got {rays!r}")
        sensing = getattr(world, "sensing", None)
        if rays == "sensing" and sensing is None:
            raise ValueError("rays='sensing' needs a world with a sensing world (enable_sensing)")
        self.world = world
        #: where the rays are cast: ``sensing`` (the world's sensing world: primitive shapes,
        #: the robot as its capsule proxy, closed forms) or ``meshes`` (the world's pybullet
        #: client: the robot's real collision meshes, much slower per ray)
        self.rays = "sensing" if rays == "sensing" or (rays == "auto" and sensing) else "meshes"
        #: full cone angle (rad) of every sensor's field of view, sampled by ``fov_rays`` rays
        #: on a cone at 0.7 x the half angle around the beam (0 rays: a pencil beam). Like a
        #: real time-of-flight sensor, a reading is the range of the nearest target in the
        #: cone; off-axis rays that hit the robot itself or the floor are ignored (a layout
        #: keeps its own body out of the sensors' view, and an off-axis floor hit would put the
        #: on-axis point above the floor filter; the on-axis ray still reports such hits).
        self.fov = float(fov)
        self.fov_rays = int(fov_rays) if fov > 0.0 else 0
        self.units = tuple(units)
        self.buses = list(buses)
        self.owns_buses = owns_buses
        self.imu_streaming = imu_streaming
        self.drop_rate = float(drop_rate)
        self.corrupt_rate = float(corrupt_rate)
        self.stuck_sensors: set[int] = set()
        self.silent_units: set[int] = set()
        self.quiet_buses: set[int] = set()
        self.stats = EmulatorStats()
        self.firmware_version = int(firmware_version)
        self._noise_rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
        self._fault_rng = np.random.default_rng(np.random.SeedSequence([seed, 2]))
        self._closed = False
        nu = len(self.units)
        for u in self.units:
            if not 0 <= u.bus < len(self.buses):
                raise ValueError(f"unit {u.unit_id}: bus index {u.bus} has no open bus")
            if not 1 <= u.n_sensors <= 48:
                raise ValueError(f"unit {u.unit_id}: {u.n_sensors} sensors, expected 1..48")

        # per-sensor geometry, concatenated unit by unit (row = local order, not global index)
        links: list[int] = []
        for u in self.units:
            if u.link_index not in links:
                links.append(u.link_index)
        self._links = links
        self._link_slot = np.array([links.index(u.link_index) for u in self.units], np.int64)
        mounts = (
            np.concatenate([u.sensor_mounts for u in self.units]) if nu else np.zeros((0, 4, 4))
        )
        axes = np.concatenate([u.sensor_axis for u in self.units]) if nu else np.zeros((0, 3))
        self._p_local = mounts[:, :3, 3].copy()
        self._a_local = np.einsum("nij,nj->ni", mounts[:, :3, :3], axes)
        self._row_link = (
            np.concatenate(
                [np.full(u.n_sensors, self._link_slot[k]) for k, u in enumerate(self.units)]
            )
            if nu
            else np.zeros(0, np.int64)
        )
        self._unit_mount = np.array([u.mount for u in self.units]).reshape(nu, 4, 4)
        # per unit, for the hot path: sensor origins and beams in the link frame, ranges and
        # noise as plain lists
        self._u_p = [np.ascontiguousarray(u.sensor_mounts[:, :3, 3]) for u in self.units]
        self._u_a = [
            np.einsum("nij,nj->ni", u.sensor_mounts[:, :3, :3], u.sensor_axis) for u in self.units
        ]
        # a link to run pybullet's forward kinematics through (any link updates all of them)
        self._fk_link = max(max((u.link_index for u in self.units), default=0), 0)
        # what a hit on the robot itself and on the floor are (the sensing world reports the
        # same body ids as the world it mirrors)
        self._sensing: SensingWorld | None = world.sensing if self.rays == "sensing" else None
        self._robot = world.robot
        self._floor = -2 if world.floor_body is None else world.floor_body
        # the links the rays need from sense_poses (row link + 1 of its poses)
        self._upto = max((u.link_index for u in self.units), default=-1)
        self._u_bus = [u.bus for u in self.units]
        self._u_link = [u.link_index for u in self.units]
        self._u_n = [u.n_sensors for u in self.units]
        # per unit, each sensor's rays (origin -> origin + max_range * direction): for the
        # sensing world, starts and ends in the URDF link frame (placed in the world each
        # tick); for the meshes, in the inertial frame of its link, as plain lists for
        # rayTestBatch(parentLinkIndex=link)
        self._u_start: list[FloatArray] = []
        self._u_stop: list[FloatArray] = []
        self._u_from: list[list[list[float]]] = []
        self._u_to: list[list[list[float]]] = []
        inertial: dict[int, tuple[FloatArray, FloatArray]] = {}
        m = 1 + self.fov_rays  # rays per sensor: the beam, then the cone's
        for k, u in enumerate(self.units):
            a = self._u_a[k] / np.linalg.norm(self._u_a[k], axis=1, keepdims=True)
            dirs = _cone_directions(a, 0.7 * self.fov / 2.0, self.fov_rays)  # (n, m, 3)
            p = np.repeat(self._u_p[k], m, axis=0)
            rng = np.repeat(np.asarray(u.max_range, float), m)[:, None]
            stop = p + rng * dirs.reshape(-1, 3)
            if self.rays == "sensing":
                self._u_start.append(np.ascontiguousarray(p))
                self._u_stop.append(np.ascontiguousarray(stop))
                continue
            if u.link_index not in inertial:
                inertial[u.link_index] = self._inertial_frame(u.link_index)
            p_i, R_i = inertial[u.link_index]
            self._u_from.append(((p - p_i) @ R_i).tolist())  # R_iᵀ (x - p_i), row by row
            self._u_to.append(((stop - p_i) @ R_i).tolist())
        self._rays_per_sensor = m
        n_all = m * sum(self._u_n)
        self._ray_s = np.zeros((n_all, 3))
        self._ray_e = np.zeros((n_all, 3))
        self._hit_body = np.full(n_all, -1, dtype=np.int64)
        self._doubt = np.zeros(n_all, dtype=np.int64)
        self._hit_frac = np.ones(n_all)
        self._codes = np.zeros(max(n_all // m, 1), dtype=np.int64)
        # every sensor's (max_range, min_range, resolution, noise_sigma) in unit order, and each
        # unit's first row
        self._par = (
            np.column_stack(
                [
                    np.concatenate([u.max_range for u in self.units]),
                    np.concatenate([u.min_range for u in self.units]),
                    np.concatenate([u.resolution for u in self.units]),
                    np.concatenate([u.noise_sigma for u in self.units]),
                ]
            ).astype(float)
            if nu
            else np.zeros((0, 4))
        )
        self._u_off = [int(x) for x in np.cumsum([0, *self._u_n[:-1]])] if nu else []
        self._warm_up()

        # schedules (s): per stream a heap of (next due time, unit); phases set at the first
        # tick. A unit's period is the same for every one of its due times.
        self._prox_period = [1.0 / u.prox_rate_hz for u in self.units]
        self._imu_period = 1.0 / imu_rate_hz
        self._status_period = 1.0 / status_rate_hz
        self._q_prox: list[tuple[float, int]] = []
        self._q_imu: list[tuple[float, int]] = []
        self._q_status: list[tuple[float, int]] = []
        self._started = False

        # frames and counters per stream
        pid = int(FrameType.PROX) << 7
        self._prox_frames = [
            [_frame(pid | u.unit_id) for _ in range((u.n_sensors + 2) // 3)] for u in self.units
        ]
        self._prox_ctr = [[0] * ((u.n_sensors + 2) // 3) for u in self.units]
        self._accel_frames = [_frame((int(FrameType.ACCEL) << 7) | u.unit_id) for u in self.units]
        self._gyro_frames = [_frame((int(FrameType.GYRO) << 7) | u.unit_id) for u in self.units]
        self._status_frames = [_frame((int(FrameType.STATUS) << 7) | u.unit_id) for u in self.units]
        self._imu_ctr = [[0, 0] for _ in self.units]
        self._status_ctr = [0] * nu
        self._prefix = {
            int(f.arbitration_id): id_prefix_register(int(f.arbitration_id))
            for fl in (self._accel_frames, self._gyro_frames, self._status_frames)
            for f in fl
        }
        for fl in self._prox_frames:
            for f in fl:
                self._prefix[int(f.arbitration_id)] = id_prefix_register(int(f.arbitration_id))

        # scratch
        self._link_R = np.zeros((len(links), 3, 3))
        self._link_p = np.zeros((len(links), 3))
        # IMU history per unit: the last three samples (t, unit origin, unit rotation), world
        self._hist_n = np.zeros(nu, dtype=np.int64)
        self._hist_live = False  # some unit has IMU history (cleared when streaming stops)
        self._hist_t = np.zeros((nu, 3))
        self._hist_p = np.zeros((nu, 3, 3))
        self._hist_R = np.zeros((nu, 3, 3, 3))
        self._last_t = -math.inf

    # -- helpers -----------------------------------------------------------------------------
    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) the hot path's kernels now, not in a cycle."""
        bodies, frac, flags = np.zeros(1, dtype=np.int64), np.ones(1), np.zeros(1, dtype=np.int64)
        empty = np.zeros(0, dtype=np.int64)
        _readings(bodies, frac, 1, 0, 0, empty, empty, np.zeros(0), np.zeros((1, 4)), bodies)
        if self._sensing is not None:
            pts = np.zeros((1, 3))
            poses = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
            transform_points(poses, 0, pts, pts)
            self._sensing.ray_test(pts, pts + 1.0, bodies, frac, flags)

    def unit_index(self, bus: int, unit_id: int) -> int:
        """Index in :attr:`units` of ``unit_id`` on bus index ``bus``; KeyError if none."""
        for k, u in enumerate(self.units):
            if u.bus == bus and u.unit_id == unit_id:
                return k
        raise KeyError(f"no emulated unit {unit_id} on bus {bus}")

    def _update_links(self) -> None:
        """Fetch the world poses of every link that carries a unit (off the hot path)."""
        cache: dict[int, tuple[FloatArray, FloatArray]] = {}
        for s, lid in enumerate(self._links):
            pos, R = self._link_pose(lid, cache)
            self._link_p[s] = pos
            self._link_R[s] = R

    def sensor_poses(self) -> tuple[FloatArray, FloatArray]:
        """World origins (n, 3) and beam directions (n, 3) of every sensor, in unit order.

        For tests and tools (off the hot path); rows follow :attr:`units`, not global indices.
        """
        self._update_links()
        R = self._link_R[self._row_link]
        origins = np.einsum("nij,nj->ni", R, self._p_local) + self._link_p[self._row_link]
        beams = np.einsum("nij,nj->ni", R, self._a_local)
        return origins, beams

    def unit_poses(self) -> tuple[FloatArray, FloatArray]:
        """World positions (k, 3) and rotations (k, 3, 3) of every unit frame."""
        self._update_links()
        R = self._link_R[self._link_slot]
        Ru = np.einsum("nij,njk->nik", R, self._unit_mount[:, :3, :3])
        pu = np.einsum("nij,nj->ni", R, self._unit_mount[:, :3, 3]) + self._link_p[self._link_slot]
        return pu, Ru

    # -- the cycle ---------------------------------------------------------------------------
    def tick(self, t: float) -> None:
        """Send every frame due at time ``t`` (s; sim or loop time, increasing).

        Call once per control cycle after the world's joints were set for this cycle.
        """
        if self._closed or not self.units:
            return
        if not self._started:
            self._start(t)
        if t <= self._last_t:
            return
        self._last_t = t
        tt = t + 1e-9
        if self._hist_live and not self.imu_streaming:
            self._hist_n[:] = 0
            self._hist_live = False
        q = self._q_prox
        if q[0][0] <= tt:
            self._prox(t, self._due(q, self._prox_period, t, tt))
        if self.imu_streaming:
            q = self._q_imu
            if q[0][0] <= tt:
                self._imu(t, self._due(q, self._imu_period, t, tt))
        q = self._q_status
        if q[0][0] <= tt:
            self._status(t, self._due(q, self._status_period, t, tt))

    def power_on(self, t: float) -> None:
        """(Re)start every unit's schedule at ``t`` (s): each unit reports within one period.

        Counters keep running (a receiver sees the restart as a stale stream, not a gap).
        """
        self._start(t)
        self._hist_n[:] = 0
        self._hist_live = False
        self._last_t = -math.inf

    def _start(self, t: float) -> None:
        nu = len(self.units)
        d = max(nu, 1)
        self._q_prox = [(t + (k / d) * self._prox_period[k], k) for k in range(nu)]
        self._q_imu = [(t + (k / d) * self._imu_period, k) for k in range(nu)]
        self._q_status = [(t + (k / d) * self._status_period, k) for k in range(nu)]
        for q in (self._q_prox, self._q_imu, self._q_status):
            heapq.heapify(q)
        self._started = True

    @staticmethod
    def _due(
        q: list[tuple[float, int]], period: list[float] | float, t: float, tt: float
    ) -> list[int]:
        """Pop the units due by ``tt`` (s) off schedule ``q``, reschedule them; sorted indices.

        The next due time is one period (s; per unit, or one for all) on; a unit that fell
        more than a period behind (time jumped) resynchronises to ``t`` + one period instead
        of bursting its backlog, as firmware on a free-running timer would.
        """
        due: list[tuple[float, int]] = []
        while q and q[0][0] <= tt:
            due.append(heapq.heappop(q))
        for when, k in due:
            per = period[k] if isinstance(period, list) else period
            nxt = when + per
            heapq.heappush(q, (t + per if nxt <= t else nxt, k))
        return sorted(k for _, k in due)

    def _inertial_frame(self, link_index: int) -> tuple[FloatArray, FloatArray]:
        """Pose of a link's inertial frame in its URDF link frame: position (3,), rotation."""
        w = self.world
        if link_index < 0:
            info = pb.getDynamicsInfo(w.robot, -1, physicsClientId=w.client)
            pos, orn = info[3], info[4]
        else:
            st = pb.getLinkState(w.robot, link_index, physicsClientId=w.client)
            pos, orn = st[2], st[3]
        R = np.array(pb.getMatrixFromQuaternion(orn, physicsClientId=w.client)).reshape(3, 3)
        return np.array(pos, dtype=float), R

    def _link_pose(
        self, link_index: int, cache: dict[int, tuple[FloatArray, FloatArray]]
    ) -> tuple[FloatArray, FloatArray]:
        """World position (3,) and rotation (3, 3) of a pybullet link frame (URDF frame)."""
        got = cache.get(link_index)
        if got is not None:
            return got
        pos, orn = self.world.link_frame(link_index)  # URDF frame, not the inertial one
        R = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        out = (np.array(pos), R)
        cache[link_index] = out
        return out

    def _prox(self, t: float, due: list[int]) -> None:
        """Measure and send every sensor of the due units (ray-cast where they are now)."""
        silent, quiet, bus_of = self.silent_units, self.quiet_buses, self._u_bus
        active = [k for k in due if k not in silent and bus_of[k] not in quiet]
        if not active:
            return
        n_rays = (
            self._cast_sensing(active) if self._sensing is not None else self._cast_meshes(active)
        )
        self.stats.rays += n_rays
        n_of = self._u_n
        noise = self._noise_rng.standard_normal(n_rays // self._rays_per_sensor)
        codes = self._codes
        _readings(
            self._hit_body,
            self._hit_frac,
            self._rays_per_sensor,
            self._robot,
            self._floor,
            np.array([self._u_off[k] for k in active], dtype=np.int64),
            np.array([n_of[k] for k in active], dtype=np.int64),
            noise,
            self._par,
            codes,
        )
        out = codes[: len(noise)].tolist()
        stuck = self.stuck_sensors
        i = 0
        for k in active:  # noise in unit order, as the units are due
            n = n_of[k]
            unit_codes = out[i : i + n]
            if stuck:
                first = self.units[k].first_index
                for s in range(n):
                    if (first + s) in stuck:
                        unit_codes[s] = DIST_FAULT
            self._send_unit_prox(t, k, unit_codes)
            i += n

    def _cast_sensing(self, active: list[int]) -> int:
        """Ray-cast the active units in the sensing world; returns the number of rays.

        One forward-kinematics query gives the link poses (bringing pybullet's own link
        transforms up to date too) and moves the robot's proxy; the units' rays, stored in
        their links' URDF frames, are placed in the world and cast in closed form
        (:meth:`SensingWorld.ray_test`). The proxy's capsules contain the robot's collision
        meshes, so a ray that meets none of them meets no mesh; those that meet one first
        (``doubt``, a few in a hundred) are cast again at the real meshes in the world's
        pybullet client, whose answer is then the ``meshes`` one. A ray that starts inside a
        capsule ignores it, as Bullet does, and so the meshes within: near a joint a sensor
        may sit inside its neighbour's capsule, and its rays are not cast again for that (in
        the bench scenarios none of them would have met the robot). Hits land in
        ``_hit_body``/``_hit_frac``, in unit order.
        """
        sw = self._sensing
        assert sw is not None
        poses = self.world.sense_poses(self._upto)
        bs, be = self._ray_s, self._ray_e
        n = 0
        for k in active:
            link = self._u_link[k]
            start = self._u_start[k]
            j = n + len(start)
            transform_points(poses, link + 1, start, bs[n:j])
            transform_points(poses, link + 1, self._u_stop[k], be[n:j])
            n = j
        bodies, frac, doubt = self._hit_body, self._hit_frac, self._doubt
        sw.ray_test(bs[:n], be[:n], bodies, frac, doubt)
        again = np.flatnonzero(doubt[:n])
        if len(again):
            hits = pb.rayTestBatch(
                bs[again].tolist(), be[again].tolist(), physicsClientId=self.world.client
            )
            bodies[again] = [h[0] for h in hits]
            frac[again] = [h[2] if h[0] >= 0 else 1.0 for h in hits]
            self.stats.recast += len(again)
        return n

    def _cast_meshes(self, active: list[int]) -> int:
        """Ray-cast the active units at the robot's real meshes; returns the number of rays.

        pybullet places the rays itself, in each link's inertial frame, one ``rayTestBatch``
        per link among the units. Hits land in ``_hit_body``/``_hit_frac``, in unit order.
        """
        w = self.world
        link_of = self._u_link
        m = self._rays_per_sensor
        # After stepSimulation, pybullet's link transforms and collision shapes lag the joint
        # positions by one step until a forward-kinematics pass; one pass updates every link
        # (resetJointState, the kinematic world, makes one itself; a second one is wasted).
        pb.getLinkState(
            w.robot, self._fk_link, computeForwardKinematics=1, physicsClientId=w.client
        )
        at: dict[int, int] = {}  # each unit's first ray in unit order
        n = 0
        by_link: dict[int, list[int]] = {}
        for k in active:
            at[k] = n
            n += m * self._u_n[k]
            by_link.setdefault(link_of[k], []).append(k)
        for link, ks in by_link.items():
            if len(ks) == 1:
                froms, tos = self._u_from[ks[0]], self._u_to[ks[0]]
            else:
                froms, tos = [], []
                for k in ks:
                    froms += self._u_from[k]
                    tos += self._u_to[k]
            hits = pb.rayTestBatch(
                froms,
                tos,
                parentObjectUniqueId=w.robot,
                parentLinkIndex=link,
                physicsClientId=w.client,
            )
            i = 0
            for k in ks:
                r = m * self._u_n[k]
                j = at[k]
                self._hit_body[j : j + r] = [h[0] for h in hits[i : i + r]]
                self._hit_frac[j : j + r] = [h[2] for h in hits[i : i + r]]
                i += r
        return n

    def _unit_active(self, k: int) -> bool:
        return k not in self.silent_units and self._u_bus[k] not in self.quiet_buses

    def _send_unit_prox(self, t: float, k: int, codes: list[int]) -> None:
        """Send a unit's codes, one PROX frame per bank of 3 (unused slots ``0xFFFE``)."""
        bus = self._u_bus[k]
        ctrs = self._prox_ctr[k]
        pad = -len(codes) % 3
        if pad:
            codes += [DIST_FAULT] * pad
        pack = _PROX.pack_into
        for bank, f in enumerate(self._prox_frames[k]):
            i = 3 * bank
            ctr = ctrs[bank]
            ctrs[bank] = (ctr + 1) & 0xF
            pack(f.data, 0, codes[i], codes[i + 1], codes[i + 2], (bank << 4) | ctr)
            self._send(bus, f, t, "PROX")

    def _imu(self, t: float, due: list[int]) -> None:
        """ACCEL + GYRO of the due units, from each unit's last three poses (one IMU period apart).

        pybullet returns link poses rounded to single precision (about 1e-8 m), so a second
        difference over one 1 ms tick would carry about 0.04 m/s^2 of noise; over the IMU period
        (10 ms) it is below the 1e-3 m/s^2 LSB. The estimate is central, so a sample sent at t
        describes the unit at t - 1/imu_rate (a 10 ms lag, like an IMU's output filter).
        """
        cache: dict[int, tuple[FloatArray, FloatArray]] = {}
        for k in due:
            if not self._unit_active(k):
                self._hist_n[k] = 0
                continue
            u = self.units[k]
            pos, R_link = self._link_pose(u.link_index, cache)
            M = self._unit_mount[k]
            n = int(self._hist_n[k])
            if n and t - self._hist_t[k, n - 1] > 1.5 * self._imu_period:
                n = 0  # a gap (silent, time jump): the history no longer describes the motion
            if n == 3:
                self._hist_t[k, :2] = self._hist_t[k, 1:]
                self._hist_p[k, :2] = self._hist_p[k, 1:]
                self._hist_R[k, :2] = self._hist_R[k, 1:]
                n = 2
            self._hist_t[k, n] = t
            self._hist_p[k, n] = R_link @ M[:3, 3] + pos
            self._hist_R[k, n] = R_link @ M[:3, :3]
            self._hist_n[k] = n + 1
            self._hist_live = True
            if n + 1 < 3:
                continue  # not enough history yet
            t0, t1, t2 = self._hist_t[k]
            p0, p1, p2 = self._hist_p[k]
            R0, R1, R2 = self._hist_R[k]
            h1, h2 = t1 - t0, t2 - t1
            acc = 2.0 * ((p2 - p1) / h2 - (p1 - p0) / h1) / (h1 + h2)
            omega = _rotation_vector(R2 @ R0.T) / (t2 - t0)
            f_unit = R1.T @ (acc - GRAVITY)
            w_unit = R1.T @ omega
            c = self._imu_ctr[k]
            fa = self._accel_frames[k]
            _IMU.pack_into(fa.data, 0, *_int16(f_unit, 1e-3), c[0])
            c[0] = (c[0] + 1) & 0xF
            self._send(u.bus, fa, t, "ACCEL")
            fg = self._gyro_frames[k]
            _IMU.pack_into(fg.data, 0, *_int16(w_unit, 1e-3), c[1])
            c[1] = (c[1] + 1) & 0xF
            self._send(u.bus, fg, t, "GYRO")

    def _status(self, t: float, due: list[int]) -> None:
        for k in due:
            if not self._unit_active(k):
                continue
            u = self.units[k]
            stuck = (
                any((u.first_index + s) in self.stuck_sensors for s in range(u.n_sensors))
                if self.stuck_sensors
                else False
            )
            f = self._status_frames[k]
            ctr = self._status_ctr[k]
            self._status_ctr[k] = (ctr + 1) & 0xF
            _STATUS.pack_into(
                f.data,
                0,
                int(UnitState.OK),
                u.n_sensors,
                self.firmware_version,
                1 if stuck else 0,
                ctr,
            )
            self._send(u.bus, f, t, "STATUS")

    def _send(self, bus: int, f: _Frame, t: float, kind: str) -> None:
        """Seal (CRC), apply the fault knobs and send one frame stamped ``t``."""
        data = f.data
        tab = CRC8_TABLE
        r = self._prefix[f.arbitration_id]
        r = tab[r ^ data[0]]  # unrolled: the loop costs as much again
        r = tab[r ^ data[1]]
        r = tab[r ^ data[2]]
        r = tab[r ^ data[3]]
        r = tab[r ^ data[4]]
        r = tab[r ^ data[5]]
        r = tab[r ^ data[6]]
        data[7] = r ^ 0xFF
        if self.drop_rate > 0.0 and self._fault_rng.random() < self.drop_rate:
            self.stats.dropped += 1
            return
        if self.corrupt_rate > 0.0 and self._fault_rng.random() < self.corrupt_rate:
            bit = int(self._fault_rng.integers(64))
            data[bit >> 3] ^= 1 << (bit & 7)
            self.stats.corrupted += 1
        f.timestamp = t
        try:
            self.buses[bus].send(f)
        except Exception:  # a full or closed bus must not stop the loop
            self.stats.send_errors += 1
            return
        self.stats.sent[kind] += 1

    def close(self) -> None:
        """Stop sending; shut the buses down if owned. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if self.owns_buses:
            for b in self.buses:
                try:
                    b.shutdown()
                except Exception:  # closing must not raise
                    pass


def _int16(v: FloatArray, lsb: float) -> tuple[int, int, int]:
    q = np.clip(np.rint(v / lsb), -0x8000, _I16).astype(np.int64)
    return int(q[0]), int(q[1]), int(q[2])


def _cone_directions(axes: FloatArray, half_angle: float, n: int) -> FloatArray:
    """(k, 1 + n, 3) unit directions: each axis, then ``n`` rays ``half_angle`` (rad) off it."""
    k = len(axes)
    out = np.empty((k, 1 + n, 3))
    out[:, 0] = axes
    if n == 0:
        return out
    for i, a in enumerate(axes):
        # any unit vector orthogonal to a, then the second of the pair
        helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = np.cross(a, helper)
        u /= np.linalg.norm(u)
        v = np.cross(a, u)
        for j in range(n):
            phi = 2.0 * math.pi * j / n
            d = math.cos(half_angle) * a + math.sin(half_angle) * (
                math.cos(phi) * u + math.sin(phi) * v
            )
            out[i, 1 + j] = d / np.linalg.norm(d)
    return out


@kernel
def _readings(
    bodies: NDArray[np.int64],
    fractions: FloatArray,
    m: int,
    robot: int,
    floor: int,
    offsets: NDArray[np.int64],
    counts: NDArray[np.int64],
    noise: FloatArray,
    par: FloatArray,
    out: NDArray[np.int64],
) -> None:
    """Distance codes of the active units' sensors from their rays' hits, in unit order.

    Sensor ``s`` owns rays ``m s .. m s + m - 1``: its beam, then its cone. Its hit is the
    beam's, or a nearer cone ray's that hit neither the robot nor the floor; no hit reads
    ``DIST_FREE``, a hit ``fraction * max_range + sigma * noise[s]`` (m) quantised to the
    resolution (round half to even), clamped to ``[min_range, max_range]``, in mm. Unit ``u``'s
    sensors take rows ``offsets[u]..`` of ``par`` (max_range, min_range, resolution, sigma).
    """
    s = 0
    for u in range(offsets.shape[0]):
        for q in range(counts[u]):
            p = offsets[u] + q
            j0 = m * s
            hb = bodies[j0]
            hf = fractions[j0]
            for j in range(j0 + 1, j0 + m):
                b = bodies[j]
                if b >= 0 and b != robot and b != floor and (hb < 0 or fractions[j] < hf):
                    hb = b
                    hf = fractions[j]
            if hb < 0:
                out[s] = DIST_FREE
            else:
                mx, mn, res = par[p, 0], par[p, 1], par[p, 2]
                d = hf * mx + par[p, 3] * noise[s]
                d = np.rint(d / res) * res
                d = mn if d < mn else (mx if d > mx else d)
                out[s] = np.int64(np.rint(d * 1000.0))
            s += 1
