"""Section ``[robot]``: the arm's model, joints, tool frame, limits and body capsules.

The defaults are the Franka Panda's, loaded once from the packaged robot data
(``skind/model/robots/panda/robot.toml``, see :mod:`skind.model.robots`). Units: rad, rad/s,
rad/s^2, rad/s^3, m; capsule and tool coordinates are in their link's frame.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field, model_validator

from skind.config.base import Model, PositiveFloat, Vec3, Vec7
from skind.model.robots import robot_data


class CapsuleConfig(Model):
    """One capsule of the body model: the segment ``a``-``b`` swept by a sphere of ``radius``.

    Attributes:
        link: URDF link (or frame) the capsule is fixed to.
        a: first segment end (m), link frame.
        b: second segment end (m), link frame.
        radius: sphere radius (m); must contain the link's collision geometry.

    """

    link: str
    a: Vec3
    b: Vec3
    radius: PositiveFloat


def _vec7(values: Any) -> Vec7:
    a, b, c, d, e, f, g = (float(v) for v in values)
    return (a, b, c, d, e, f, g)


def _vec3(values: Any) -> Vec3:
    a, b, c = (float(v) for v in values)
    return (a, b, c)


_PANDA = robot_data("panda")
_PANDA_LIMITS = _PANDA["limits"]

#: Panda joint limits, seed tables 3.2 (position, velocity, acceleration) plus Franka's jerk limits.
PANDA_Q_MIN: Vec7 = _vec7(_PANDA_LIMITS["q_min"])
PANDA_Q_MAX: Vec7 = _vec7(_PANDA_LIMITS["q_max"])
PANDA_DQ_MAX: Vec7 = _vec7(_PANDA_LIMITS["dq_max"])
PANDA_DDQ_MAX: Vec7 = _vec7(_PANDA_LIMITS["ddq_max"])
PANDA_DDDQ_MAX: Vec7 = _vec7(_PANDA_LIMITS["dddq_max"])
#: Franka's default ``q`` "ready" pose (rad).
PANDA_Q_READY: Vec7 = _vec7(_PANDA["q_home"])
#: The Panda's controlled joints, in chain order.
PANDA_JOINTS: tuple[str, ...] = tuple(str(j) for j in _PANDA["joints"])
#: Capsules of the Franka Panda (fitted to pybullet_data's collision meshes; see robot.toml).
PANDA_CAPSULES: tuple[CapsuleConfig, ...] = tuple(
    CapsuleConfig(link=c["link"], a=_vec3(c["a"]), b=_vec3(c["b"]), radius=c["radius"])
    for c in _PANDA["capsules"]
)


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


_PANDA_TOOL = _PANDA["tool"]


class ToolFrame(Model):
    """The end-effector frame: a fixed transform from ``link``."""

    link: str = str(_PANDA_TOOL["link"])
    #: offset (m) in the link frame; Franka's EE is 0.1034 m beyond the flange along its z.
    xyz: Vec3 = _vec3(_PANDA_TOOL["xyz"])
    #: roll, pitch, yaw (rad) of the tool frame in the link frame (Franka: -pi/4 about z).
    rpy: Vec3 = _vec3(_PANDA_TOOL["rpy"])


class BodyConfig(Model):
    """The robot body as capsules (control geometry for avoidance and the self-filter)."""

    capsules: tuple[CapsuleConfig, ...] = PANDA_CAPSULES
    #: skin points within this distance (m) of a capsule's surface count as the robot itself
    #: and are dropped (the capsules already contain the collision meshes; this covers noise).
    self_filter_margin: float = Field(default=0.005, ge=0.0, le=0.05)

    @model_validator(mode="after")
    def _check(self) -> BodyConfig:
        if not self.capsules:
            raise ValueError("capsules: at least one capsule is needed")
        return self


class RobotConfig(Model):
    """The arm: its model, joints, tool frame and limits."""

    name: str = Field(default="panda", pattern=r"^[A-Za-z0-9_\-]+$")
    #: URDF of the kinematic model (pinocchio); ``skind:NAME`` is robot NAME's packaged model
    #: (no meshes), ``pybullet_data:REL`` is REL inside the pybullet_data package, anything
    #: else a file path.
    urdf: str = "skind:panda"
    #: URDF the simulators load (same schemes): pybullet_data's Panda, with meshes. Its frames
    #: must be placed as in ``urdf``.
    sim_urdf: str = "pybullet_data:franka_panda/panda.urdf"
    joints: tuple[str, ...] = PANDA_JOINTS
    tool: ToolFrame = ToolFrame()
    limits: JointLimits = JointLimits()
    q_home: Vec7 = PANDA_Q_READY
    #: the arm's body as capsules: avoidance control points and the skin's self-filter
    body: BodyConfig = BodyConfig()
