"""Skin layout: the CAN buses, the skin units and their sensors, and the bus-load check.

A layout is configured as a few ring generators (the seed thesis's §3.2.2 rings in cylindrical
coordinates) plus optional explicit units, and resolved once at start into flat per-sensor
arrays (:class:`ResolvedLayout`) that the localizer, the skin source and the emulator use.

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
import tomllib
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
from pydantic import Field, ValidationError, model_validator

from hal.skin import SkinBusSpec, SkinSource, UnitSpec
from hal.types import FloatArray, IntArray
from skind.config.base import Model
from skind.errors import ConfigError

if TYPE_CHECKING:
    from hal.sim.emulator import EmulatedUnit, SkinEmulator
    from hal.sim.world import SimWorld

Vec3 = tuple[float, float, float]
PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]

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


# --------------------------------------------------------------------------------------------
# configuration models
# --------------------------------------------------------------------------------------------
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
    """A pose on a cylinder around a link (see the module docstring for the frames)."""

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


# -- the default layout ----------------------------------------------------------------------
def _deg(a: float) -> float:
    return math.radians(a)


#: cylinder frame whose z axis is the link's -y axis (link 2: the upper arm's lower half).
_ALONG_MINUS_Y: Vec3 = (math.pi / 2, 0.0, 0.0)
#: cylinder frame whose z axis is the link's +y axis (link 4: the start of the forearm).
_ALONG_PLUS_Y: Vec3 = (-math.pi / 2, 0.0, 0.0)


def _ring(
    link: int,
    bus: str,
    count: int,
    z: float,
    r: float,
    arc_deg: tuple[float, float],
    x0: float = 0.0,
    y0: float = 0.0,
    frame_rpy: Vec3 = (0.0, 0.0, 0.0),
    per_unit: int = 6,
) -> RingSpec:
    a0, a1 = arc_deg
    return RingSpec(
        link=f"panda_link{link}",
        bus=bus,
        count=count,
        z=z,
        r=r,
        theta0=_deg(a0),
        arc=_deg(a1 - a0),
        x0=x0,
        y0=y0,
        frame_rpy=frame_rpy,
        sensors_per_unit=min(per_unit, count) if count > per_unit else count,
    )


#: 107 sensors in 13 rings on links 1..7 (thesis §3.2.2: rings in cylindrical coordinates), plus
#: 55 on explicit units (DEFAULT_UNITS: hand, wrist, elbow, forearm): 162 in all, as in the
#: seed's simulation. Each ring's centre offset (x0, y0) and radius r were fitted so that every
#: sensor sits 4-22 mm outside its link's pybullet collision hull along its beam, and the arcs
#: leave out the directions in which a sensor would see the arm's own body in the ready pose
#: ``q_home``; tests/skin/test_layout.py re-checks both by ray casting. The sensor counts and the
#: explicit mounts follow a coverage analysis, ray cast in pybullet: a 6 cm sphere 5 and 9 cm
#: from each capsule, in all directions, in nine poses, 9,748 placements; 93 % of them are seen
#: by at least one beam. Sensors that saw nothing another did not were moved to mounts chosen
#: greedily on the hulls for the placements nobody saw. 24 units, 61 PROX banks, 3,050 PROX
#: frames/s. Bus ``skin0`` carries links 1-3, the wrist's top, front, front edge and side and the
#: elbow's faces (9 units, 64 sensors, 17.4 % load), ``skin1`` links 4-7, the forearm's elbow end
#: and the hand (15 units, 98 sensors, 25.4 %), both under 70 % even with every unit streaming
#: IMU frames for calibration (41 % and 64 %).
DEFAULT_RINGS: tuple[RingSpec, ...] = (
    _ring(1, "skin0", 6, z=-0.130, r=0.076, arc_deg=(0, 360), y0=-0.010, per_unit=6),
    # 5 sensors: with 8, none saw anything the 10 below did not (three moved to the elbow)
    _ring(
        2,
        "skin0",
        5,
        z=0.170,
        r=0.066,
        arc_deg=(30, 345),
        y0=0.005,
        frame_rpy=_ALONG_MINUS_Y,
        per_unit=5,
    ),
    _ring(
        2,
        "skin0",
        10,
        z=0.120,
        r=0.076,
        arc_deg=(30, 345),
        x0=0.005,
        y0=0.015,
        frame_rpy=_ALONG_MINUS_Y,
        per_unit=10,
    ),
    # 9 and 11 sensors: with 12 and 12, four saw nothing the others did not (moved to link 5)
    _ring(3, "skin0", 9, z=-0.100, r=0.072, arc_deg=(25, 335), x0=0.010, y0=0.005, per_unit=9),
    _ring(3, "skin0", 11, z=-0.060, r=0.060, arc_deg=(100, 320), per_unit=11),
    _ring(
        4,
        "skin1",
        12,
        z=0.090,
        r=0.078,
        arc_deg=(40, 320),
        x0=-0.0675,
        y0=-0.010,
        frame_rpy=_ALONG_PLUS_Y,
    ),
    _ring(
        4,
        "skin1",
        9,
        z=0.115,
        r=0.066,
        arc_deg=(30, 330),
        x0=-0.0775,
        frame_rpy=_ALONG_PLUS_Y,
        per_unit=9,
    ),
    _ring(4, "skin1", 9, z=0.030, r=0.068, arc_deg=(200, 320), y0=0.005, per_unit=9),
    _ring(5, "skin1", 7, z=-0.230, r=0.070, arc_deg=(25, 330), y0=0.010, per_unit=7),
    _ring(5, "skin1", 7, z=-0.170, r=0.076, arc_deg=(25, 330), y0=0.025, per_unit=7),
    _ring(5, "skin1", 10, z=-0.100, r=0.076, arc_deg=(0, 360), y0=0.040, per_unit=10),
    _ring(6, "skin1", 3, z=0.000, r=0.092, arc_deg=(90, 165), x0=0.030, y0=-0.025),
    # below the hand, whose hull reaches down to z = 0.081 m in link 7's frame (9 sensors: with
    # 12, three of them saw nothing the others did not, and moved to the back of the hand)
    _ring(7, "skin1", 9, z=0.066, r=0.056, arc_deg=(160, 375), x0=0.005, y0=-0.005, per_unit=9),
)
_H = math.pi / 2


def _link_unit(uid: int, bus: str, link: str, sensors: tuple[SensorMount, ...]) -> UnitConfig:
    """A unit whose sensor mounts are given in ``link``'s own frame."""
    return UnitConfig(
        id=uid, bus=bus, link=link, mount=PoseMount(xyz=(0.0, 0.0, 0.0)), sensors=sensors
    )


def _hand_unit(uid: int, sensors: tuple[SensorMount, ...]) -> UnitConfig:
    return _link_unit(uid, "skin1", "panda_hand", sensors)


#: 29 sensors on the hand (panda_hand frame: x across the palm, y along the finger travel, z
#: towards the fingertips): 3 looking forward (+x), 3 backward (-x, tilted 17° towards the
#: fingertips; the middle one sees the upper arm 0.3 m away in the ready pose, which the self
#: filter drops), 2 backward-sideways (-x, yawed 45° and tilted 40° towards the fingertips), one
#: towards the fingertips tilted back, 2 from the back of the hand towards the fingertips, one
#: out of each end of the hand (+-y), one up and out from the top of the -y end, 4 towards the
#: fingertips (+z) just outside the fingers' travel, 5 forward-down from the front edge (the
#: middle one almost straight down, past the fingers), 4 out of
#: the corners and 2 low at the ends beside the fingers. Without them the hand and the space
#: around the fingertips, where most contacts happen, would be blind; without the 3 backward
#: ones a sphere closing on the back of the hand went unseen from 8 cm to 1 cm.
_BACK_TILT = math.radians(40.0)

DEFAULT_UNITS: tuple[UnitConfig, ...] = (
    _hand_unit(
        100,
        (
            *(SensorMount(xyz=(0.040, y, 0.035), rpy=(0.0, _H, 0.0)) for y in (-0.07, 0.0, 0.07)),
            SensorMount(xyz=(0.0, -0.106, 0.035), rpy=(_H, 0.0, 0.0)),
            # the back of the hand (-x), tilted 17 deg towards the fingertips: straight back
            # and yawed 19 deg out to both sides
            SensorMount(xyz=(-0.0312, 0.0, 0.0444), rpy=(0.0, 1.2793, math.pi)),
            SensorMount(xyz=(-0.0308, 0.0558, 0.0443), rpy=(0.0, 1.2949, 2.8049)),
            SensorMount(xyz=(-0.0308, -0.0558, 0.0443), rpy=(0.0, 1.2949, -2.8049)),
        ),
    ),
    _hand_unit(
        101,
        (
            # backward-sideways, tilted towards the fingertips, so that the wrist and the
            # robot's own base stay out of view; one more towards the fingertips, tilted back
            *(
                SensorMount(
                    xyz=(-0.034, s * 0.07, 0.055), rpy=(0.0, -_H + _BACK_TILT, -s * math.pi / 4)
                )
                for s in (-1.0, 1.0)
            ),
            SensorMount(xyz=(-0.030, 0.0, 0.072), rpy=(0.0, -math.radians(20.0), 0.0)),
            # the back of the hand, tilted 45 deg towards the fingertips and 17 deg out
            SensorMount(xyz=(-0.0248, 0.0374, 0.0648), rpy=(0.0, 0.8069, 2.8501)),
            SensorMount(xyz=(-0.0248, -0.0375, 0.0648), rpy=(0.0, 0.8069, -2.8501)),
            SensorMount(xyz=(0.0, 0.106, 0.035), rpy=(-_H, 0.0, 0.0)),
        ),
    ),
    _hand_unit(
        102,
        (
            *(SensorMount(xyz=(x, y, 0.075)) for x in (-0.02, 0.02) for y in (-0.085, 0.085)),
            # from the top of the hand's -y end, up (towards the wrist) and out
            SensorMount(xyz=(0.0167, -0.0900, -0.0138), rpy=(0.0, 2.5712, -1.3022)),
        ),
    ),
    # forward and towards the fingertips, from the front edge of the hand's base; the middle one
    # tilted only 15 deg forward, past the fingers to the space below their tips
    _hand_unit(
        103,
        (
            *(
                SensorMount(xyz=(0.036, y, 0.066), rpy=(0.0, _H / 2, 0.0))
                for y in (-0.08, -0.04, 0.04, 0.08)
            ),
            SensorMount(xyz=(0.0222, 0.0, 0.0632), rpy=(0.0, math.radians(15.0), 0.0)),
        ),
    ),
    # on top of the wrist (link 6's +y is up in the ready pose): a 2 x 2 fan tilted +-24 deg
    _link_unit(
        104,
        "skin0",
        "panda_link6",
        (
            SensorMount(xyz=(0.030, 0.0706, 0.0318), rpy=(0.0, 1.1479, _H)),
            SensorMount(xyz=(0.030, 0.0667, -0.030), rpy=(0.0, 1.9937, _H)),
            SensorMount(xyz=(0.090, 0.0816, 0.0367), rpy=(0.0, 1.1479, _H)),
            SensorMount(xyz=(0.090, 0.0815, -0.0367), rpy=(0.0, 1.9937, _H)),
        ),
    ),
    # the hand's four corners, looking out diagonally (between the forward, backward and end
    # sensors, where a crossing obstacle meets a yawed hand)
    _hand_unit(
        105,
        (
            *(
                SensorMount(xyz=(sx * 0.028, sy * 0.098, 0.030), rpy=(0.0, _H, math.atan2(sy, sx)))
                for sx, sy in ((1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0))
            ),
            # out of both ends low on the hand, tilted 31 deg towards the fingertips: the
            # space beside the fingers
            SensorMount(xyz=(0.0, 0.0685, 0.0711), rpy=(0.0, 1.0304, _H)),
            SensorMount(xyz=(0.0, -0.0684, 0.0711), rpy=(0.0, 1.0304, -_H)),
        ),
    ),
    # the front of the wrist (link 6's +x, above the hand), straight and tilted +-31 deg, its
    # side and its front-top edge
    _link_unit(
        106,
        "skin0",
        "panda_link6",
        (
            SensorMount(xyz=(0.141, 0.007, 0.0), rpy=(0.0, _H, 0.0)),
            SensorMount(xyz=(0.132, 0.007, 0.029), rpy=(0.0, 1.0304, 0.0)),
            SensorMount(xyz=(0.132, 0.007, -0.029), rpy=(0.0, 2.1112, 0.0)),
            # the wrist's free side face (+z; link 5 covers -z): two straight out, one tilted
            # 35 deg down (-y) and one 27 deg back (-x)
            SensorMount(xyz=(0.050, 0.0, 0.0639), rpy=(0.0, 0.0, 0.0)),
            SensorMount(xyz=(0.0, 0.0, 0.0645), rpy=(0.0, 0.0, 0.0)),
            SensorMount(xyz=(0.050, -0.041, 0.0586), rpy=(0.0, 0.6107, -_H)),
            SensorMount(xyz=(-0.0432, 0.0, 0.0464), rpy=(0.0, 0.4636, math.pi)),
            # the wrist's front-top edge, diagonally up and forward (straight, +-35 deg)
            SensorMount(xyz=(0.1295, 0.0695, 0.0), rpy=(0.0, _H, _H / 2)),
            SensorMount(xyz=(0.1224, 0.0624, 0.0297), rpy=(0.0, 1.1112, _H / 2)),
            SensorMount(xyz=(0.1227, 0.0627, -0.0299), rpy=(0.0, 2.0304, _H / 2)),
        ),
    ),
    # the forearm's elbow end, towards the elbow (link 5's -z) and out to both sides (placed
    # like the elbow's back, below)
    _link_unit(
        109,
        "skin1",
        "panda_link5",
        (
            SensorMount(xyz=(-0.0171, 0.0881, -0.2000), rpy=(0.0, 3.0124, 2.2309)),
            SensorMount(xyz=(-0.0545, -0.0060, -0.1629), rpy=(0.0, 2.6718, -2.2189)),
            SensorMount(xyz=(0.0571, 0.0132, -0.0985), rpy=(0.0, 2.1834, -0.6019)),
        ),
    ),
    # the elbow's faces between the rings: link 3's +y and +z, link 4's +z and -x, and the
    # back of the elbow's knuckle, diagonally out to both sides (placed by a greedy search over
    # mounts on the hulls for the coverage analysis' blind samples)
    _link_unit(
        107,
        "skin0",
        "panda_link3",
        (
            SensorMount(xyz=(0.041, 0.101, -0.040), rpy=(0.0, _H, _H)),
            SensorMount(xyz=(0.041, 0.021, 0.046), rpy=(0.0, 0.0, 0.0)),
            SensorMount(xyz=(0.041, 0.094, 0.033), rpy=(0.0, _H / 2, _H)),
            SensorMount(xyz=(0.0249, 0.0659, 0.0289), rpy=(0.0, 1.1502, 2.7659)),
        ),
    ),
    _link_unit(
        108,
        "skin0",
        "panda_link4",
        (
            SensorMount(xyz=(-0.038, 0.038, 0.103), rpy=(0.0, 0.0, 0.0)),
            SensorMount(xyz=(-0.130, 0.038, 0.024), rpy=(0.0, _H, math.pi)),
            SensorMount(xyz=(-0.087, 0.038, 0.073), rpy=(0.0, _H / 2, math.pi)),
            SensorMount(xyz=(-0.0631, 0.1263, 0.0585), rpy=(0.0, 1.2043, 1.8492)),
            SensorMount(xyz=(-0.0602, -0.0102, 0.0821), rpy=(0.0, 0.8741, -1.3337)),
        ),
    ),
)

DEFAULT_BUSES: tuple[SkinBus, ...] = (
    SkinBus(name="skin0", channel="skin0"),
    SkinBus(name="skin1", channel="skin1"),
)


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


# --------------------------------------------------------------------------------------------
# resolved layout
# --------------------------------------------------------------------------------------------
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


def layout_json(resolved: ResolvedLayout) -> dict[str, Any]:
    """Build the ``skind layout --json`` document.

    ``{"buses": [{"interface", "channel", "load", "units": [{"id", "link", "sensors"}]}]}`` with
    ``load`` the computed fraction of the bus's capacity (0..1, :data:`BITS_PER_FRAME` bits per
    frame) and ``sensors`` the number of proximity sensors of the unit.
    """
    return {
        "buses": [
            {
                "interface": b.interface,
                "channel": b.channel,
                "load": round(b.load, 4),
                "units": [
                    {
                        "id": resolved.units[u].unit_id,
                        "link": resolved.units[u].link,
                        "sensors": resolved.units[u].n_sensors,
                    }
                    for u in b.units
                ],
            }
            for b in resolved.buses
        ]
    }


def load_skin_config(path: Path | str) -> SkinConfig:
    """Read the ``[skin]`` table of a TOML configuration file (defaults if it has none).

    Raises:
        ConfigError: the file cannot be read or parsed, or the table is invalid (naming the
            dotted key under ``skin``).

    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(p, "<file>", f"cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(p, "<toml>", f"not valid TOML: {exc}") from None
    return parse_skin_config(data.get("skin", {}), p)


def parse_skin_config(data: dict[str, Any], path: Path | str | None = None) -> SkinConfig:
    """Validate a ``[skin]`` mapping; raise ConfigError naming the file and ``skin.<key>``."""
    try:
        return SkinConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = "skin"
        for part in err["loc"]:
            key += f"[{part}]" if isinstance(part, int) else f".{part}"
        msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
        raise ConfigError(path, key, msg) from None


# --------------------------------------------------------------------------------------------
# plain specs for the HAL (skin source, emulator)
# --------------------------------------------------------------------------------------------
def unit_specs(resolved: ResolvedLayout, bus: int) -> tuple[UnitSpec, ...]:
    """Return the driver's ``UnitSpec`` of every unit on bus index ``bus``."""
    return tuple(
        UnitSpec(
            resolved.units[u].unit_id, resolved.units[u].n_sensors, resolved.units[u].first_index
        )
        for u in resolved.buses[bus].units
    )


def source_buses(resolved: ResolvedLayout) -> list[SkinBusSpec]:
    """Return the :class:`hal.skin.SkinSource` bus specs of a layout, in bus order."""
    return [
        SkinBusSpec(b.name, b.interface, b.channel, b.bitrate, unit_specs(resolved, b.index))
        for b in resolved.buses
    ]


def make_skin_source(
    resolved: ResolvedLayout, stale_after: float | None = None, **kwargs: Any
) -> SkinSource:
    """Build a (not yet opened) :class:`hal.skin.SkinSource`; kwargs are passed on.

    ``stale_after`` (s) defaults to the layout's.
    """
    stale = resolved.stale_after if stale_after is None else stale_after
    return SkinSource(source_buses(resolved), resolved.n_sensors, stale, **kwargs)


def emulated_units(resolved: ResolvedLayout, link_index: Mapping[str, int]) -> list[EmulatedUnit]:
    """Build the emulator's units of a layout (imports pybullet; simulation only).

    Args:
        resolved: the layout.
        link_index: pybullet link index per link name (``SimWorld.link_index``).

    Raises:
        ConfigError: a layout link is not in the simulated robot.

    """
    from hal.sim.emulator import EmulatedUnit

    out: list[EmulatedUnit] = []
    for u in resolved.units:
        if u.link not in link_index:
            raise ConfigError(None, "skin", f"link {u.link!r} is not in the simulated robot")
        s = slice(u.first_index, u.first_index + u.n_sensors)
        out.append(
            EmulatedUnit(
                unit_id=u.unit_id,
                bus=u.bus,
                link_index=link_index[u.link],
                mount=u.mount,
                sensor_mounts=resolved.sensor_mount[s],
                sensor_axis=resolved.sensor_axis[s],
                min_range=resolved.min_range[s],
                max_range=resolved.max_range[s],
                resolution=resolved.resolution[s],
                noise_sigma=resolved.noise_sigma[s],
                first_index=u.first_index,
                prox_rate_hz=u.prox_rate_hz,
            )
        )
    return out


def make_emulator(resolved: ResolvedLayout, world: SimWorld, skin: SkinConfig) -> SkinEmulator:
    """Build the emulated skin of a layout in ``world`` (simulation only; imports pybullet).

    Opens one sending ``virtual`` bus per layout bus (timestamps preserved, owned by the
    emulator) with the configuration's seed, rates and fault knobs. Open the skin source first:
    a virtual bus delivers only to buses that exist when a frame is sent.

    Raises:
        ConfigError: a layout link is not in the simulated robot.

    """
    from hal.sim.emulator import SkinEmulator, open_emulator_buses

    units = emulated_units(resolved, world.link_index)
    buses = open_emulator_buses([b.channel for b in resolved.buses])
    return SkinEmulator(
        world,
        units,
        buses,
        imu_rate_hz=skin.rates.imu_rate_hz,
        imu_streaming=skin.rates.imu_streaming,
        status_rate_hz=skin.rates.status_rate_hz,
        seed=skin.seed,
        drop_rate=skin.emulator.drop_rate,
        corrupt_rate=skin.emulator.corrupt_rate,
        owns_buses=True,
        fov=math.radians(skin.emulator.fov_deg),
        fov_rays=skin.emulator.fov_rays,
    )
