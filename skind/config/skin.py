"""The skin's configuration schema: buses, sensors, rates, rings and explicit units.

The ``[skin]`` table of a configuration file. A layout is configured as a few ring generators
(the seed thesis's §3.2.2 rings in cylindrical coordinates) plus optional explicit units;
:func:`skind.perception.layout.resolve_layout` expands it into per-sensor arrays (the frames
and conventions are described there). The defaults are the Panda's skin, read once from the
package data file ``skind/model/robots/panda/skin.toml`` (the same keys as this table).
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from typing import Any

from pydantic import Field, model_validator

from skind.config.base import Model, PositiveFloat, Vec3

__all__ = [
    "BITS_PER_FRAME",
    "BITS_PER_FRAME_NOMINAL",
    "DEFAULT_BUSES",
    "DEFAULT_RINGS",
    "DEFAULT_UNITS",
    "MAX_BUS_LOAD",
    "MAX_SENSORS_PER_UNIT",
    "MAX_UNIT_ID",
    "CylindricalMount",
    "PoseMount",
    "RingSpec",
    "SensorMount",
    "SensorParams",
    "SkinBus",
    "SkinConfig",
    "SkinEmulatorConfig",
    "SkinRates",
    "UnitConfig",
    "default_skin_data",
]

#: Bits one skin frame occupies on the wire, used for the bus load. The spec gives about 111 bits
#: for an 8-byte classic frame (108 frame bits + 3 of inter-frame space) and about 130 with bit
#: stuffing. skind uses the 130-bit figure: the skin's idle traffic is mostly ``0xFFFF`` (free)
#: and ``0xFFFE`` (fault/padding) distance codes, i.e. long runs of ones that make the stuffing
#: worst case the *typical* case, and a load check must not pass a layout that only fits when the
#: payload happens to stuff well.
BITS_PER_FRAME = 130
#: Bits of the same frame without stuffing (reported, not used for the check).
BITS_PER_FRAME_NOMINAL = 111
#: The highest bus load a layout may have (spec: "a bus should stay under 70 % load").
MAX_BUS_LOAD = 0.70
#: Most sensors on one unit (16 PROX banks of 3 would allow 48).
MAX_SENSORS_PER_UNIT = 48
#: Largest unit id (7 bits).
MAX_UNIT_ID = 127

_NAME = r"^[A-Za-z0-9_\-]+$"


class SkinBus(Model):
    """One CAN bus carrying skin units.

    Attributes:
        name: name used by units and in messages (unique).
        interface: python-can interface (``virtual`` in simulation, ``socketcan`` on a robot).
        channel: python-can channel (``can0``; any string for ``virtual``).
        bitrate: nominal bit rate (bit/s); the spec's buses run at 1 Mbit/s.

    """

    name: str = Field(pattern=_NAME)
    interface: str = "virtual"
    channel: str = Field(min_length=1)
    bitrate: int = Field(default=1_000_000, gt=0)


class SensorParams(Model):
    """A proximity sensor (1-D time of flight, VL53L1X-like).

    Attributes:
        axis: beam direction in the sensor frame (unit vector; the spec's +z).
        min_range: closest distance the sensor measures (m); closer readings are unknown.
        max_range: farthest distance (m); no target within it reads as free space.
        resolution: quantisation step of the reported distance (m); the wire carries mm.
        noise_sigma: standard deviation of the emulator's Gaussian range noise (m).

    """

    axis: Vec3 = (0.0, 0.0, 1.0)
    min_range: float = Field(default=0.02, ge=0.0)
    max_range: PositiveFloat = 2.0
    resolution: PositiveFloat = 0.001
    noise_sigma: float = Field(default=0.002, ge=0.0)

    @model_validator(mode="after")
    def _check(self) -> SensorParams:
        norm = math.sqrt(sum(a * a for a in self.axis))
        if abs(norm - 1.0) > 1e-6:
            raise ValueError(f"axis {self.axis} must be a unit vector (norm {norm:.6f})")
        if not self.min_range < self.max_range:
            raise ValueError(
                f"min_range {self.min_range} m must be below max_range {self.max_range} m"
            )
        if self.max_range > 0xFFFD / 1000.0:
            raise ValueError(f"max_range {self.max_range} m exceeds the wire's 65.533 m")
        if self.resolution < 0.001:
            raise ValueError(f"resolution {self.resolution} m is finer than the wire's 1 mm")
        return self


class SkinRates(Model):
    """Sending rates of every unit (Hz), nominal values from the spec."""

    prox_rate_hz: float = Field(default=50.0, gt=0.0, le=1000.0)
    imu_rate_hz: float = Field(default=100.0, gt=0.0, le=1000.0)
    #: units stream ACCEL/GYRO frames only while calibrating (spec "Bus load").
    imu_streaming: bool = False
    status_rate_hz: float = Field(default=10.0, gt=0.0, le=1000.0)


class CylindricalMount(Model):
    """A pose on a cylinder around a link (frames: :mod:`skind.perception.layout`)."""

    r: float = Field(gt=0.0)
    theta: float
    z: float
    x0: float = 0.0
    y0: float = 0.0
    #: orientation of the cylinder frame in the link frame (rad, URDF roll-pitch-yaw).
    frame_rpy: Vec3 = (0.0, 0.0, 0.0)


class PoseMount(Model):
    """A full pose in the parent frame: position (m) and URDF roll-pitch-yaw (rad)."""

    xyz: Vec3
    rpy: Vec3 = (0.0, 0.0, 0.0)


class RingSpec(Model):
    """A ring generator: ``count`` sensors evenly spread over an arc of a cylinder on a link.

    The ring's sensors are split in order into units of ``sensors_per_unit`` (the last one may
    be smaller), with consecutive unit ids from ``first_unit_id`` (or the lowest free ids on the
    bus when it is not given).
    """

    link: str = Field(min_length=1)
    bus: str = Field(pattern=_NAME)
    count: int = Field(ge=1, le=1000)
    r: PositiveFloat
    z: float
    theta0: float = 0.0
    #: angular span (rad) the ``count`` sensors share; 2π for a full ring.
    arc: float = Field(default=2.0 * math.pi, gt=0.0, le=2.0 * math.pi + 1e-9)
    x0: float = 0.0
    y0: float = 0.0
    frame_rpy: Vec3 = (0.0, 0.0, 0.0)
    sensors_per_unit: int | None = Field(default=None, ge=1, le=MAX_SENSORS_PER_UNIT)
    first_unit_id: int | None = Field(default=None, ge=0, le=MAX_UNIT_ID)
    #: sensor parameters of this ring (default: the layout's ``sensor``).
    sensor: SensorParams | None = None
    #: PROX rate of this ring's units (Hz; default: the layout's ``rates.prox_rate_hz``).
    prox_rate_hz: float | None = Field(default=None, gt=0.0, le=1000.0)

    @model_validator(mode="after")
    def _check(self) -> RingSpec:
        if self.sensors_per_unit is None and self.count > MAX_SENSORS_PER_UNIT:
            raise ValueError(
                f"count {self.count} exceeds {MAX_SENSORS_PER_UNIT} sensors per unit: "
                f"set sensors_per_unit"
            )
        return self


class SensorMount(Model):
    """A sensor on an explicit unit: its pose in the unit frame (m, rad)."""

    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)


class UnitConfig(Model):
    """An explicit skin unit: its mount on a link and its sensors' poses on the unit."""

    id: int = Field(ge=0, le=MAX_UNIT_ID)
    bus: str = Field(pattern=_NAME)
    link: str = Field(min_length=1)
    mount: CylindricalMount | PoseMount
    sensors: tuple[SensorMount, ...] = Field(
        default=(SensorMount(),), min_length=1, max_length=MAX_SENSORS_PER_UNIT
    )
    sensor: SensorParams | None = None
    prox_rate_hz: float | None = Field(default=None, gt=0.0, le=1000.0)


class SkinEmulatorConfig(Model):
    """Fault knobs of the emulated skin (simulation only)."""

    #: probability that a frame is lost on the wire (its counter still advances).
    drop_rate: float = Field(default=0.0, ge=0.0, le=1.0)
    #: probability that a frame arrives with a flipped bit (the receiver's CRC drops it).
    corrupt_rate: float = Field(default=0.0, ge=0.0, le=1.0)
    #: full field-of-view angle of the emulated time-of-flight sensors (deg; VL53L1X-like 25);
    #: a reading is the nearest target in the cone. 0 gives pencil beams.
    fov_deg: float = Field(default=25.0, ge=0.0, lt=90.0)
    #: rays sampling the cone around each beam (besides the beam itself).
    fov_rays: int = Field(default=4, ge=0, le=32)


# -- the default layout (package data) ------------------------------------------------------
#: the package resource holding the Panda's default skin (the keys of a ``[skin]`` table)
DEFAULT_SKIN_RESOURCE = ("skind.model", "robots/panda/skin.toml")


def default_skin_data() -> dict[str, Any]:
    """The default skin's TOML document (``buses``, ``rings``, ``units``), parsed anew."""
    package, name = DEFAULT_SKIN_RESOURCE
    text = resources.files(package).joinpath(name).read_text(encoding="utf-8")
    return tomllib.loads(text)


def _load_defaults() -> tuple[tuple[SkinBus, ...], tuple[RingSpec, ...], tuple[UnitConfig, ...]]:
    data = default_skin_data()
    return (
        tuple(SkinBus.model_validate(b) for b in data["buses"]),
        tuple(RingSpec.model_validate(r) for r in data["rings"]),
        tuple(UnitConfig.model_validate(u) for u in data["units"]),
    )


#: The Panda's default skin, validated once at import: 107 sensors in 13 rings on links 1..7
#: and 55 on explicit units (hand, wrist, elbow, forearm), 162 in all, on two buses.
DEFAULT_BUSES, DEFAULT_RINGS, DEFAULT_UNITS = _load_defaults()


class SkinConfig(Model):
    """The skin: buses, rings and units, sensor parameters, rates and localization filters."""

    buses: tuple[SkinBus, ...] = DEFAULT_BUSES
    sensor: SensorParams = SensorParams()
    rates: SkinRates = SkinRates()
    rings: tuple[RingSpec, ...] = DEFAULT_RINGS
    units: tuple[UnitConfig, ...] = DEFAULT_UNITS
    #: a reading is unknown this long after the receive time of its frame (s; 3 PROX periods).
    stale_after: PositiveFloat = 0.060
    #: obstacle memory (s): a sensor's last point stays in the cloud this long after its
    #: reading, even when the sensor has turned away from the target (0 disables it).
    memory_s: float = Field(default=0.5, ge=0.0, le=5.0)
    #: drop points below this height (m, base frame); None keeps them (algorithms.md: 0.04 m).
    floor_z: float | None = 0.04
    #: refuse a layout whose bus load exceeds this fraction.
    max_bus_load: float = Field(default=MAX_BUS_LOAD, gt=0.0, le=1.0)
    #: seed of the emulated skin's range noise and fault knobs (simulation only).
    seed: int = 0
    emulator: SkinEmulatorConfig = SkinEmulatorConfig()

    @model_validator(mode="after")
    def _check(self) -> SkinConfig:
        names = [b.name for b in self.buses]
        if not names:
            raise ValueError("buses: at least one bus is needed")
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"buses: names {sorted(dup)} are used twice")
        chans = [(b.interface, b.channel) for b in self.buses]
        dupc = {c for c in chans if chans.count(c) > 1}
        if dupc:
            raise ValueError(f"buses: channels {sorted(dupc)} are used twice")
        for i, ring in enumerate(self.rings):
            if ring.bus not in names:
                raise ValueError(f"rings[{i}].bus {ring.bus!r} is not one of the buses {names}")
        for i, unit in enumerate(self.units):
            if unit.bus not in names:
                raise ValueError(f"units[{i}].bus {unit.bus!r} is not one of the buses {names}")
        if not self.rings and not self.units:
            raise ValueError("the layout has no sensors: give rings or units")
        return self
