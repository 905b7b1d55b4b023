"""Builds the daemon's components from a validated configuration, once, at start.

Everything the 1 kHz cycle touches is allocated here with fixed sizes (the QP, ruckig, the
point cloud, the sensor arrays), so the cycle itself only fills arrays in place.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hal.interface import ArmBackend, RobotSpec
from hal.registry import backend_class
from skind.config import SkindConfig
from skind.control.base import Controller, ControlStatus
from skind.control.factory import make_controller
from skind.control.limiter import Limiter
from skind.control.task import TaskRef
from skind.control.tracking import GoalTracker
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics, resolve_urdf
from skind.perception.layout import ResolvedLayout, resolve_layout
from skind.perception.self_filter import layout_self_filter
from skind.perception.stage import SkinPerception
from skind.runtime.ports import ApiServer, Closable, JointRecorder, Perception
from skind.runtime.simulation import simulate_skin
from skind.types import ObstacleCloud


def robot_spec(cfg: SkindConfig) -> RobotSpec:
    """The HAL's plain description of the configured arm.

    Its URDF is ``robot.sim_urdf``, the one the simulators load (with meshes); the controller's
    kinematics use ``robot.urdf``. Without the package a ``pybullet_data:`` reference names (the
    ``sim`` extra, absent on a robot PC) the reference is passed on unresolved: only the
    simulators load it, and they cannot run without that package either.
    """
    r = cfg.robot
    lim = r.limits
    try:
        sim_urdf = resolve_urdf(r.sim_urdf)
    except ModuleNotFoundError:
        sim_urdf = r.sim_urdf
    return RobotSpec(
        name=r.name,
        urdf=sim_urdf,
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
    """Instantiate (not configure) the configured HAL backend from its ``[hal.<name>]`` options.

    Raises:
        UnknownBackendError: no backend of that name.
        HardwareInitError: its package is missing or it refuses its options.
    """
    cls = backend_class(cfg.hal.backend)
    # a backend that plays skin frames sends each bus's frames where the skin listens for them
    channels = {b.name: b.channel for b in cfg.skin.buses}
    return cls.from_options(robot_spec(cfg), cfg.hal.options, skin_channels=channels)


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
    layout: ResolvedLayout | None = None
    perception: Perception | None = None
    telemetry: ApiServer | None = None
    recorder: JointRecorder | None = None
    extras: list[Closable] = field(default_factory=list)
    _closed: bool = False

    def close(self) -> None:
        """Shut the arm down and close buses, worlds and recorders; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self.arm.shutdown()
        for part in (self.recorder, self.perception, *self.extras):
            close = getattr(part, "close", None)
            if close is not None:
                close()


def build_components(cfg: SkindConfig, recorder: JointRecorder | None = None) -> Components:
    """Build every stage of the loop from ``cfg`` (the arm is created, not yet configured)."""
    r = cfg.robot
    kin = Kinematics(r.urdf, r.joints, r.tool.link, r.tool.xyz, r.tool.rpy)
    lim = r.limits
    limiter = Limiter(lim.dq_max, lim.ddq_max, lim.dddq_max, cfg.loop.period)
    cc = cfg.controller
    links = [f.name for f in kin.model.frames]
    layout = resolve_layout(cfg.skin, links=links)
    cloud = ObstacleCloud(capacity=max(512, layout.n_sensors))
    # room for the whole cloud plus the qp's floor points (one per capsule)
    body = BodyModel(kin, r.body, capacity=cloud.capacity + len(r.body.capsules))
    # the capsule self filter, run inside the localizer's compiled cycle; a sensor ignores the
    # capsules of its own link that contain it (skind.perception.self_filter)
    self_filter = layout_self_filter(body, r.body, layout)
    perception = SkinPerception.from_layout(layout, kin, cloud, self_filter=self_filter)
    perception.localizer.memory_s = cfg.skin.memory_s
    controller = make_controller(
        cc.kind,
        kin,
        lim,
        cc.ik,
        cfg.loop.period,
        qp=cc.qp,
        flacco=cc.flacco,
        body=body,
        box=cc.box,
    )
    arm = simulate_skin(make_arm(cfg), cfg, kin, layout)  # the emulated skin, if configured
    comps = Components(
        arm=arm,
        kin=kin,
        controller=controller,
        ok_status=ControlStatus.OK,
        task=TaskRef(),
        tracker=GoalTracker(cfg.controller.ik, cfg.controller.goal),
        limiter=limiter,
        cloud=cloud,
        body=body,
        layout=layout,
        perception=perception,
        recorder=recorder,
    )
    return comps
