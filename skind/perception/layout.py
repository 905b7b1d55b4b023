"""Skin layout resolution: rings and units to per-sensor arrays, and the bus-load check.

A layout (:class:`skind.config.skin.SkinConfig`: ring generators, the seed thesis's §3.2.2
rings in cylindrical coordinates, plus optional explicit units) is resolved once at start into
flat per-sensor arrays (:class:`ResolvedLayout`) that the localizer, the skin source and the
emulator use.

Frames and conventions:

* Every mount is expressed in the frame of its **link** (the URDF link frame, which is also
  pinocchio's body frame and pybullet's ``worldLinkFrame``), metres and radians.
* A **ring** lives in a cylinder frame C with the link frame's origin and orientation
  ``frame_rpy`` (URDF roll-pitch-yaw, default identity, i.e. the cylinder's axis is the link's
  z axis as in the thesis). Sensor k of a ring sits at the cylindrical coordinates (thesis
  Eq. 3.1, θ measured from C's x axis towards its y axis)::

      θ_k = theta0 + (k + 1/2) * arc / count
      p_k = (x0 + r cos θ_k, y0 + r sin θ_k, z)          in C

* The **mount orientation** of a cylindrical pose: the sensor's z axis points radially outward
  ``(cos θ, sin θ, 0)``, its x axis along the cylinder's axis ``(0, 0, 1)`` and its y axis
  completes the right-handed frame (``y = z × x``, tangential).
* A sensor's **beam** is its local ``axis`` (default +z, "each looking along its own z axis" in
  the wire spec; defect #3 of algorithms.md: never the Gazebo +x).
* Each **unit** (one board, one IMU) has its own frame: for ring units the cylindrical pose at the
  middle of the unit's arc; for explicit units the configured mount. IMU readings are expressed
  in this frame.

Global sensor indices run unit by unit in layout order (ring units first, then explicit units),
and a unit's sensor ``slot`` s is carried in PROX bank ``s // 3``, position ``s % 3``.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hal.types import FloatArray, IntArray
from skind.config.base import Vec3
from skind.config.skin import (
    BITS_PER_FRAME,
    MAX_UNIT_ID,
    CylindricalMount,
    PoseMount,
    SensorParams,
    SkinConfig,
    SkinRates,
)
from skind.errors import ConfigError

__all__ = [
    "ResolvedBus",
    "ResolvedLayout",
    "ResolvedUnit",
    "bus_frames_per_s",
    "cylindrical_matrix",
    "pose_matrix",
    "resolve_layout",
    "rpy_to_matrix",
]


@dataclass(frozen=True)
class ResolvedUnit:
    """One unit after resolution.

    Attributes:
        index: position in :attr:`ResolvedLayout.units`.
        unit_id: id on its bus (0..127).
        bus: index of its bus in :attr:`ResolvedLayout.buses`.
        link: link the unit is mounted on.
        mount: (4, 4) transform link <- unit frame (the IMU's frame).
        first_index: global index of the unit's sensor 0.
        n_sensors: number of proximity sensors.
        prox_rate_hz: PROX rate per bank (Hz).

    """

    index: int
    unit_id: int
    bus: int
    link: str
    mount: FloatArray
    first_index: int
    n_sensors: int
    prox_rate_hz: float

    @property
    def n_banks(self) -> int:
        """PROX banks the unit sends (3 sensors each)."""
        return (self.n_sensors + 2) // 3

    @property
    def sensors(self) -> range:
        """Global indices of the unit's sensors."""
        return range(self.first_index, self.first_index + self.n_sensors)


@dataclass(frozen=True)
class ResolvedBus:
    """One bus after resolution, with its computed load.

    Attributes:
        index: position in :attr:`ResolvedLayout.buses`.
        name, interface, channel, bitrate: as configured.
        units: indices into :attr:`ResolvedLayout.units` of the units on this bus.
        frames_per_s: nominal frame rate of the configured traffic (PROX + STATUS, plus IMU
            when streaming is on).
        load: ``frames_per_s * BITS_PER_FRAME / bitrate`` (fraction, 0..1+).
        load_imu: the load if every unit of the bus streamed IMU frames (calibration).

    """

    index: int
    name: str
    interface: str
    channel: str
    bitrate: int
    units: tuple[int, ...]
    frames_per_s: float
    load: float
    load_imu: float


@dataclass(frozen=True)
class ResolvedLayout:
    """Flat per-sensor arrays and per-unit / per-bus lists (read-only after resolution).

    Attributes:
        n_sensors: number of sensors (length of every per-sensor array).
        sensor_link: (n,) link name of each sensor.
        sensor_mount: (n, 4, 4) transform link <- sensor frame.
        sensor_axis: (n, 3) beam direction in the sensor frame (unit vectors).
        sensor_unit: (n,) index of the sensor's unit in ``units``.
        sensor_slot: (n,) slot of the sensor on its unit (bank = slot // 3).
        sensor_bus: (n,) index of the sensor's bus in ``buses``.
        min_range, max_range, resolution, noise_sigma: (n,) sensor parameters (m).
        units: the units in layout order.
        buses: the buses in configuration order.
        links: distinct link names, in first-use order.
        stale_after: reading validity (s).
        floor_z: floor removal height (m) or None.
        rates: the configured rates.

    """

    n_sensors: int
    sensor_link: tuple[str, ...]
    sensor_mount: FloatArray
    sensor_axis: FloatArray
    sensor_unit: IntArray
    sensor_slot: IntArray
    sensor_bus: IntArray
    min_range: FloatArray
    max_range: FloatArray
    resolution: FloatArray
    noise_sigma: FloatArray
    units: tuple[ResolvedUnit, ...]
    buses: tuple[ResolvedBus, ...]
    links: tuple[str, ...]
    stale_after: float
    floor_z: float | None
    rates: SkinRates

    def unit_by_id(self, bus: str | int, unit_id: int) -> ResolvedUnit:
        """Return the unit with ``unit_id`` on ``bus`` (name or index); KeyError if none."""
        b = bus if isinstance(bus, int) else self.bus_index(bus)
        for u in self.units:
            if u.bus == b and u.unit_id == unit_id:
                return u
        raise KeyError(f"no unit {unit_id} on bus {bus!r}")

    def bus_index(self, name: str) -> int:
        """Index of the bus called ``name``; KeyError listing the names if none."""
        for b in self.buses:
            if b.name == name:
                return b.index
        raise KeyError(f"no bus {name!r}; buses: {[b.name for b in self.buses]}")


def rpy_to_matrix(rpy: Sequence[float]) -> FloatArray:
    """URDF roll-pitch-yaw (rad) to a rotation matrix: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr = math.cos(rpy[0]), math.sin(rpy[0])
    cp, sp = math.cos(rpy[1]), math.sin(rpy[1])
    cy, sy = math.cos(rpy[2]), math.sin(rpy[2])
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def pose_matrix(xyz: Sequence[float], rpy: Sequence[float]) -> FloatArray:
    """Homogeneous (4, 4) transform of a position (m) and URDF roll-pitch-yaw (rad)."""
    T = np.eye(4)
    T[:3, :3] = rpy_to_matrix(rpy)
    T[:3, 3] = xyz
    return T


def cylindrical_matrix(
    r: float,
    theta: float,
    z: float,
    x0: float = 0.0,
    y0: float = 0.0,
    frame_rpy: Sequence[float] = (0.0, 0.0, 0.0),
) -> FloatArray:
    """Transform link <- mount of a cylindrical pose (see the module docstring).

    Position ``(x0 + r cos θ, y0 + r sin θ, z)`` in the cylinder frame C (rotated by
    ``frame_rpy`` from the link frame); z axis radially outward, x axis along C's z axis.
    """
    c, s = math.cos(theta), math.sin(theta)
    T = np.eye(4)
    x_axis = np.array([0.0, 0.0, 1.0])
    z_axis = np.array([c, s, 0.0])
    y_axis = np.cross(z_axis, x_axis)
    T[:3, 0] = x_axis
    T[:3, 1] = y_axis
    T[:3, 2] = z_axis
    T[:3, 3] = (x0 + r * c, y0 + r * s, z)
    C = np.eye(4)
    C[:3, :3] = rpy_to_matrix(frame_rpy)
    return C @ T


def _mount_matrix(m: CylindricalMount | PoseMount) -> FloatArray:
    if isinstance(m, CylindricalMount):
        return cylindrical_matrix(m.r, m.theta, m.z, m.x0, m.y0, m.frame_rpy)
    return pose_matrix(m.xyz, m.rpy)


def bus_frames_per_s(
    unit_sensors: Sequence[int], prox_rates: Sequence[float], rates: SkinRates, imu: bool
) -> float:
    """Nominal frames per second of a bus's units.

    Each unit sends ``ceil(n/3)`` PROX banks at its PROX rate, STATUS at ``status_rate_hz``, and
    ACCEL + GYRO at ``imu_rate_hz`` when ``imu``.
    """
    total = 0.0
    for n, prox in zip(unit_sensors, prox_rates, strict=True):
        total += ((n + 2) // 3) * prox + rates.status_rate_hz
        if imu:
            total += 2.0 * rates.imu_rate_hz
    return total


def resolve_layout(
    cfg: SkinConfig,
    path: Path | str | None = None,
    links: Collection[str] | None = None,
    key_prefix: str = "skin",
) -> ResolvedLayout:
    """Expand rings and units into flat arrays and check unit ids and bus loads.

    Args:
        cfg: the validated skin configuration.
        path: the configuration file, for error messages.
        links: if given, the link names the robot model has; a mount on another link is refused.
        key_prefix: dotted prefix of ``cfg`` in the configuration file (for error keys).

    Returns:
        The resolved layout.

    Raises:
        ConfigError: a unit id is used twice on a bus, a ring would need more ids than a bus has,
            a link is unknown, or a bus's load exceeds ``cfg.max_bus_load`` (the message names
            the bus and the load).

    """
    pre = f"{key_prefix}." if key_prefix else ""
    bus_idx = {b.name: i for i, b in enumerate(cfg.buses)}
    used: dict[int, set[int]] = {i: set() for i in range(len(cfg.buses))}

    # pass 1: reserve explicit ids (explicit units and rings that give first_unit_id)
    for i, u in enumerate(cfg.units):
        b = bus_idx[u.bus]
        if u.id in used[b]:
            raise ConfigError(
                path, f"{pre}units[{i}].id", f"unit id {u.id} is used twice on bus {u.bus!r}"
            )
        used[b].add(u.id)
    ring_units: list[list[tuple[int, int]]] = []  # per ring: (first sensor k, n) per unit
    for i, ring in enumerate(cfg.rings):
        per = ring.sensors_per_unit or ring.count
        chunks = [(k, min(per, ring.count - k)) for k in range(0, ring.count, per)]
        ring_units.append(chunks)
        if ring.first_unit_id is not None:
            b = bus_idx[ring.bus]
            ids = range(ring.first_unit_id, ring.first_unit_id + len(chunks))
            if ids.stop - 1 > MAX_UNIT_ID:
                raise ConfigError(
                    path,
                    f"{pre}rings[{i}].first_unit_id",
                    f"{len(chunks)} units from id {ring.first_unit_id} exceed id {MAX_UNIT_ID}",
                )
            clash = sorted(set(ids) & used[b])
            if clash:
                raise ConfigError(
                    path,
                    f"{pre}rings[{i}].first_unit_id",
                    f"unit ids {clash} are used twice on bus {ring.bus!r}",
                )
            used[b].update(ids)

    # pass 2: build units and sensors
    links_seen: list[str] = []
    s_link: list[str] = []
    s_mount: list[FloatArray] = []
    s_axis: list[Vec3] = []
    s_unit: list[int] = []
    s_slot: list[int] = []
    s_bus: list[int] = []
    s_par: list[tuple[float, float, float, float]] = []
    units: list[ResolvedUnit] = []

    def check_link(link: str, key: str) -> None:
        if links is not None and link not in links:
            raise ConfigError(path, key, f"link {link!r} is not in the robot model")
        if link not in links_seen:
            links_seen.append(link)

    def add_unit(
        unit_id: int,
        b: int,
        link: str,
        mount: FloatArray,
        sensors: list[FloatArray],
        par: SensorParams,
        prox_rate: float,
    ) -> None:
        first = len(s_link)
        index = len(units)
        for slot, T in enumerate(sensors):
            s_link.append(link)
            s_mount.append(T)
            s_axis.append(par.axis)
            s_unit.append(index)
            s_slot.append(slot)
            s_bus.append(b)
            s_par.append((par.min_range, par.max_range, par.resolution, par.noise_sigma))
        units.append(ResolvedUnit(index, unit_id, b, link, mount, first, len(sensors), prox_rate))

    for i, ring in enumerate(cfg.rings):
        key = f"{pre}rings[{i}]"
        check_link(ring.link, f"{key}.link")
        b = bus_idx[ring.bus]
        par = ring.sensor or cfg.sensor
        prox = ring.prox_rate_hz or cfg.rates.prox_rate_hz
        step = ring.arc / ring.count
        for j, (k0, n) in enumerate(ring_units[i]):
            if ring.first_unit_id is not None:
                uid = ring.first_unit_id + j
            else:
                free = [x for x in range(MAX_UNIT_ID + 1) if x not in used[b]]
                if not free:
                    raise ConfigError(path, key, f"bus {ring.bus!r} has no free unit id left")
                uid = free[0]
                used[b].add(uid)
            thetas = [ring.theta0 + (k + 0.5) * step for k in range(k0, k0 + n)]
            mid = ring.theta0 + (k0 + n / 2.0) * step
            mount = cylindrical_matrix(ring.r, mid, ring.z, ring.x0, ring.y0, ring.frame_rpy)
            sensors = [
                cylindrical_matrix(ring.r, th, ring.z, ring.x0, ring.y0, ring.frame_rpy)
                for th in thetas
            ]
            add_unit(uid, b, ring.link, mount, sensors, par, prox)

    for i, u in enumerate(cfg.units):
        check_link(u.link, f"{pre}units[{i}].link")
        mount = _mount_matrix(u.mount)
        sensors = [mount @ pose_matrix(s.xyz, s.rpy) for s in u.sensors]
        add_unit(
            u.id,
            bus_idx[u.bus],
            u.link,
            mount,
            sensors,
            u.sensor or cfg.sensor,
            u.prox_rate_hz or cfg.rates.prox_rate_hz,
        )

    buses: list[ResolvedBus] = []
    for b, spec in enumerate(cfg.buses):
        members = tuple(u.index for u in units if u.bus == b)
        n_s = [units[m].n_sensors for m in members]
        rates = [units[m].prox_rate_hz for m in members]
        fps = bus_frames_per_s(n_s, rates, cfg.rates, cfg.rates.imu_streaming)
        fps_imu = bus_frames_per_s(n_s, rates, cfg.rates, True)
        load = fps * BITS_PER_FRAME / spec.bitrate
        load_imu = fps_imu * BITS_PER_FRAME / spec.bitrate
        if load > cfg.max_bus_load:
            raise ConfigError(
                path,
                f"{pre}buses[{b}]",
                f"bus {spec.name!r} load {100 * load:.1f} % exceeds "
                f"{100 * cfg.max_bus_load:.0f} % ({fps:.0f} frames/s x {BITS_PER_FRAME} bit at "
                f"{spec.bitrate} bit/s, {len(members)} units): spread the units over more buses "
                f"or lower the rates",
            )
        buses.append(
            ResolvedBus(
                b,
                spec.name,
                spec.interface,
                spec.channel,
                spec.bitrate,
                members,
                fps,
                load,
                load_imu,
            )
        )

    n = len(s_link)
    par_arr = np.array(s_par, dtype=float).reshape(n, 4)
    layout = ResolvedLayout(
        n_sensors=n,
        sensor_link=tuple(s_link),
        sensor_mount=np.array(s_mount, dtype=float).reshape(n, 4, 4),
        sensor_axis=np.array(s_axis, dtype=float).reshape(n, 3),
        sensor_unit=np.array(s_unit, dtype=np.int64),
        sensor_slot=np.array(s_slot, dtype=np.int64),
        sensor_bus=np.array(s_bus, dtype=np.int64),
        min_range=par_arr[:, 0].copy(),
        max_range=par_arr[:, 1].copy(),
        resolution=par_arr[:, 2].copy(),
        noise_sigma=par_arr[:, 3].copy(),
        units=tuple(units),
        buses=tuple(buses),
        links=tuple(links_seen),
        stale_after=cfg.stale_after,
        floor_z=cfg.floor_z,
        rates=cfg.rates,
    )
    for arr in (
        layout.sensor_mount,
        layout.sensor_axis,
        layout.sensor_unit,
        layout.sensor_slot,
        layout.sensor_bus,
        layout.min_range,
        layout.max_range,
        layout.resolution,
        layout.noise_sigma,
    ):
        arr.setflags(write=False)
    return layout
