"""Builds the daemon's components from a validated configuration, once, at start.

Everything the 1 kHz cycle touches is allocated here with fixed sizes (the QP, ruckig, the
point cloud, the sensor arrays), so the cycle itself only fills arrays in place.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hal.interface import ArmBackend, RobotSpec
from hal.registry import backend_class
from skind.config import SkindConfig
from skind.control.base import Controller, ControlStatus
from skind.control.body import BodyModel
from skind.control.factory import make_controller
from skind.control.task import TaskRef
from skind.kinematics import Kinematics, resolve_urdf
from skind.limiter import Limiter
from skind.tracking import GoalTracker
from skind.types import ObstacleCloud


def robot_spec(cfg: SkindConfig) -> RobotSpec:
    """The HAL's plain description of the configured arm."""
    r = cfg.robot
    lim = r.limits
    return RobotSpec(
        name=r.name,
        urdf=resolve_urdf(r.urdf),
        joints=r.joints,
        q_min=lim.q_min,
        q_max=lim.q_max,
        dq_max=lim.dq_max,
        ddq_max=lim.ddq_max,
        dddq_max=lim.dddq_max,
        q_home=r.q_home,
        period=cfg.loop.period,
    )


def make_arm(cfg: SkindConfig) -> ArmBackend:
    """Instantiate (not configure) the configured HAL backend."""
    spec = robot_spec(cfg)
    name = cfg.hal.backend
    cls = backend_class(name)
    if name == "pybullet":
        pb = cfg.hal.pybullet
        return cls(spec, pacing=pb.pacing, gui=pb.gui, max_force=pb.max_force)  # type: ignore[call-arg]
    if name == "franka":
        fr = cfg.hal.franka
        return cls(  # type: ignore[call-arg]
            spec,
            ip=fr.ip,
            realtime=fr.realtime,
            reconnect_backoff=fr.reconnect_backoff,
            reconnect_backoff_max=fr.reconnect_backoff_max,
            cutoff_frequency=fr.cutoff_frequency,
        )
    if name == "replay":
        return cls(spec, path=cfg.hal.replay.path)  # type: ignore[call-arg]
    return cls(spec)


@dataclass
class Components:
    """Everything one daemon runs; ``close`` releases it all (idempotent)."""

    arm: ArmBackend
    kin: Kinematics
    controller: Controller
    ok_status: ControlStatus
    task: TaskRef
    tracker: GoalTracker
    limiter: Limiter
    cloud: ObstacleCloud
    body: BodyModel
    perception: Any = None
    emulator: Any = None
    telemetry: Any = None
    recorder: Any = None
    extras: list[Any] = field(default_factory=list)
    _closed: bool = False

    def close(self) -> None:
        """Shut the arm down and close buses, worlds and recorders; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self.arm.shutdown()
        for part in (self.recorder, self.emulator, self.perception, *self.extras):
            close = getattr(part, "close", None)
            if close is not None:
                close()


def build_components(cfg: SkindConfig, recorder: Any = None) -> Components:
    """Build every stage of the loop from ``cfg`` (the arm is created, not yet configured)."""
    r = cfg.robot
    kin = Kinematics(r.urdf, r.joints, r.tool.link, r.tool.xyz, r.tool.rpy)
    lim = r.limits
    limiter = Limiter(lim.dq_max, lim.ddq_max, lim.dddq_max, cfg.loop.period)
    cc = cfg.controller
    body = BodyModel(kin, r.body)
    controller = make_controller(
        cc.kind, kin, lim, cc.ik, cfg.loop.period, qp=cc.qp, flacco=cc.flacco, body=body,
        box=cc.box,
    )
    arm = make_arm(cfg)
    comps = Components(
        arm=arm,
        kin=kin,
        controller=controller,
        ok_status=ControlStatus.OK,
        task=TaskRef(),
        tracker=GoalTracker(cfg.controller.ik, cfg.controller.goal),
        limiter=limiter,
        cloud=ObstacleCloud(capacity=512),
        body=body,
        recorder=recorder,
    )
    return comps
