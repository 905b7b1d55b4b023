"""Configuration: frozen pydantic models loaded from TOML and validated once at start.

Units are SI throughout (metres, radians, seconds); positions are in the robot's base frame.
An invalid file raises :class:`~skind.errors.ConfigError` naming the file, the dotted key and
what was expected.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, model_validator

from skind.config.base import Model, PositiveFloat, Vec3, Vec7, format_loc
from skind.config.control import BodyConfig, FlaccoConfig, JointBoxConfig, QpConfig
from skind.config.skin import SkinConfig
from skind.errors import ConfigError

#: Panda joint limits, seed tables 3.2 (position, velocity, acceleration) plus Franka's jerk limits.
PANDA_Q_MIN: Vec7 = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
PANDA_Q_MAX: Vec7 = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
PANDA_DQ_MAX: Vec7 = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
PANDA_DDQ_MAX: Vec7 = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)
PANDA_DDDQ_MAX: Vec7 = (7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0)
#: Franka's default ``q`` "ready" pose (rad).
PANDA_Q_READY: Vec7 = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)

CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"


class JointLimits(Model):
    """Per-joint limits (rad, rad/s, rad/s^2, rad/s^3), joints 1..7."""

    q_min: Vec7 = PANDA_Q_MIN
    q_max: Vec7 = PANDA_Q_MAX
    dq_max: Vec7 = PANDA_DQ_MAX
    ddq_max: Vec7 = PANDA_DDQ_MAX
    dddq_max: Vec7 = PANDA_DDDQ_MAX

    @model_validator(mode="after")
    def _check(self) -> JointLimits:
        for i, (lo, hi) in enumerate(zip(self.q_min, self.q_max, strict=True)):
            if not lo < hi:
                raise ValueError(f"joint {i + 1}: q_min {lo} must be below q_max {hi}")
        for name in ("dq_max", "ddq_max", "dddq_max"):
            for i, v in enumerate(getattr(self, name)):
                if not v > 0.0:
                    raise ValueError(f"{name}[{i}] = {v}: limits must be positive")
        return self


class ToolFrame(Model):
    """The end-effector frame: a fixed transform from ``link``."""

    link: str = "panda_link8"
    #: offset (m) in the link frame; Franka's EE is 0.1034 m beyond the flange along its z.
    xyz: Vec3 = (0.0, 0.0, 0.1034)
    #: roll, pitch, yaw (rad) of the tool frame in the link frame (Franka: -pi/4 about z).
    rpy: Vec3 = (0.0, 0.0, -math.pi / 4)


class RobotConfig(Model):
    """The arm: its model, joints, tool frame and limits."""

    name: str = Field(default="panda", pattern=r"^[A-Za-z0-9_\-]+$")
    #: URDF path; ``pybullet_data:REL`` means REL inside the pybullet_data package.
    urdf: str = "pybullet_data:franka_panda/panda.urdf"
    joints: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
    tool: ToolFrame = ToolFrame()
    limits: JointLimits = JointLimits()
    q_home: Vec7 = PANDA_Q_READY
    #: the arm's body as capsules: avoidance control points and the skin's self-filter
    body: BodyConfig = BodyConfig()


class Workspace(Model):
    """Where goals may lie: an axis-aligned box and a reach shell around the shoulder (m)."""

    box_min: Vec3 = (-0.9, -0.9, 0.02)
    box_max: Vec3 = (0.9, 0.9, 1.2)
    #: centre of the reach shell (the Panda's shoulder, joint 2's axis height).
    shoulder: Vec3 = (0.0, 0.0, 0.333)
    min_reach: float = Field(default=0.20, ge=0.0)
    max_reach: float = Field(default=0.85, gt=0.0)

    def contains(self, p: Vec3 | list[float]) -> str | None:
        """Return None if ``p`` lies in the workspace, else the reason it does not."""
        for i, axis in enumerate("xyz"):
            if not self.box_min[i] <= p[i] <= self.box_max[i]:
                return (
                    f"{axis} = {p[i]:.3f} m is outside the workspace box "
                    f"[{self.box_min[i]}, {self.box_max[i]}]"
                )
        r = math.dist(p, self.shoulder)
        if not self.min_reach <= r <= self.max_reach:
            return (
                f"distance {r:.3f} m from the shoulder is outside the reach shell "
                f"[{self.min_reach}, {self.max_reach}]"
            )
        return None


class PybulletConfig(Model):
    """The pybullet simulation backend."""

    #: ``realtime`` paces the loop by the host clock; ``lockstep`` runs as fast as possible in
    #: simulated time (tests, benchmarks).
    pacing: Literal["realtime", "lockstep"] = "realtime"
    gui: bool = False
    #: joint velocity servo gain of pybullet's motors (N·m per rad/s).
    max_force: Vec7 = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)


class FrankaConfig(Model):
    """The real Franka backend through pylibfranka."""

    ip: str = "172.16.0.2"
    #: ``enforce`` on a real robot; ``ignore`` only for simulators and tests.
    realtime: Literal["enforce", "ignore"] = "enforce"
    #: seconds to wait before trying to reconnect after the link was lost (doubles up to max).
    reconnect_backoff: PositiveFloat = 0.5
    reconnect_backoff_max: PositiveFloat = 8.0
    #: libfranka's low-pass cutoff (Hz); 1000 or more disables the filter.
    cutoff_frequency: PositiveFloat = 1000.0


class ReplayConfig(Model):
    """The replay backend: plays a recorded session back in lockstep."""

    path: str = ""


class HalConfig(Model):
    """Which arm backend to run and its settings."""

    backend: str = "pybullet"
    #: who produces skin frames in this configuration: ``world`` = the emulated skin ray-casts
    #: in the pybullet backend's own world; ``kinematic`` = it ray-casts in a kinematic-only
    #: world that follows the measured joints (a real or remote arm without real skin);
    #: ``off`` = real skin units on the configured buses; ``auto`` = ``world`` for pybullet,
    #: else ``off``.
    skin_emulator: Literal["auto", "world", "kinematic", "off"] = "auto"
    pybullet: PybulletConfig = PybulletConfig()
    franka: FrankaConfig = FrankaConfig()
    replay: ReplayConfig = ReplayConfig()


class RealtimeConfig(Model):
    """Optional real-time scheduling of the loop thread (skipped with a warning if refused)."""

    sched_fifo: bool = False
    priority: int = Field(default=80, ge=1, le=99)
    cpu: int | None = Field(default=None, ge=0)
    mlockall: bool = False
    #: freeze the GC after configure and keep it off in the loop thread.
    gc_freeze: bool = True
    #: Python's thread switch interval (s); short so other threads cannot hold the GIL long.
    switch_interval: PositiveFloat = 1e-4


class LoopConfig(Model):
    """The fixed-rate control loop."""

    rate_hz: float = Field(default=1000.0, gt=0.0, le=10000.0)
    #: the hybrid timer sleeps until this long before the deadline, then spins (s).
    spin_s: float = Field(default=0.0003, ge=0.0, le=0.01)
    rt: RealtimeConfig = RealtimeConfig()

    @property
    def period(self) -> float:
        """Loop period (s)."""
        return 1.0 / self.rate_hz


class IkConfig(Model):
    """Damped pseudoinverse IK with null-space joint-limit avoidance (controller ``none``)."""

    #: Cartesian position gain (1/s): commanded EE velocity = gain * error, capped.
    position_gain: PositiveFloat = 3.0
    orientation_gain: PositiveFloat = 3.0
    #: damping: lambda = lambda0 * (1 - w/w0)^2 when manipulability w < w0.
    damping_lambda0: float = Field(default=0.05, ge=0.0)
    damping_w0: PositiveFloat = 0.02
    #: null-space joint-centering gain k (qdot0 = -k grad H), k > 0 moves away from limits.
    null_gain: float = Field(default=1.0, ge=0.0)
    #: default and maximum end-effector speed (m/s); a goal's max_speed is capped by the latter.
    default_speed: PositiveFloat = 0.25
    max_speed: PositiveFloat = 0.5
    max_angular_speed: PositiveFloat = 1.0


class GoalConfig(Model):
    """When a goal counts as reached."""

    tolerance: PositiveFloat = 0.005
    orientation_tolerance: PositiveFloat = 0.02
    #: joint speed (rad/s) under which the arm counts as settled.
    settle_speed: PositiveFloat = 0.02


class ControllerConfig(Model):
    """Which controller computes the joint-velocity command."""

    kind: Literal["none", "qp", "flacco"] = "qp"
    ik: IkConfig = IkConfig()
    goal: GoalConfig = GoalConfig()
    qp: QpConfig = QpConfig()
    flacco: FlaccoConfig = FlaccoConfig()
    box: JointBoxConfig = JointBoxConfig()


class ZenohConfig(Model):
    """The Zenoh session and the API's key prefix and rates."""

    prefix: str = Field(default="skind", pattern=r"^[A-Za-z0-9_\-/]+$")
    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    #: optional Zenoh JSON5 file; applied first, then the keys above.
    config_file: str | None = None
    state_rate_hz: float = Field(default=100.0, gt=0.0, le=1000.0)
    diagnostics_rate_hz: float = Field(default=1.0, gt=0.0, le=10.0)


class SkindConfig(Model):
    """The whole daemon configuration."""

    robot: RobotConfig = RobotConfig()
    hal: HalConfig = HalConfig()
    loop: LoopConfig = LoopConfig()
    controller: ControllerConfig = ControllerConfig()
    workspace: Workspace = Workspace()
    zenoh: ZenohConfig = ZenohConfig()
    skin: SkinConfig = SkinConfig()

    @model_validator(mode="after")
    def _check(self) -> SkindConfig:
        if len(self.robot.joints) != 7:
            raise ValueError(f"robot.joints: expected 7 joint names, got {len(self.robot.joints)}")
        return self


def parse_config(data: dict[str, Any], path: Path | str | None = None) -> SkindConfig:
    """Validate a configuration mapping; raise ConfigError naming the file and key."""
    try:
        return SkindConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = format_loc(tuple(err["loc"]))
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "missing" and err["loc"] and isinstance(err["loc"][-1], int):
            key = format_loc(tuple(err["loc"][:-1]))
            msg = f"too few values: item [{err['loc'][-1]}] is missing"
        elif err["type"] == "too_long":
            msg = f"too many values: {msg}"
        elif "input" in err and err["type"] != "missing":
            msg = f"{msg} (got {err['input']!r})"
        more = f" (and {len(exc.errors()) - 1} more problems)" if len(exc.errors()) > 1 else ""
        raise ConfigError(path, key, msg + more) from None


def load_config(path: Path | str | None = None) -> SkindConfig:
    """Load and validate a TOML configuration file; None gives the embedded default.

    The embedded default is ``config/sim.toml`` in a source checkout; an installed wheel has no
    ``config/`` folder and uses the model defaults, which that file spells out (a test keeps the
    two equal).
    """
    if path is None:
        path = CONFIG_DIR / "sim.toml"
        if not path.is_file():
            return SkindConfig()
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(path, "<file>", f"cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "<toml>", f"not valid TOML: {exc}") from None
    return parse_config(data, path)
