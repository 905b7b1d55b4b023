"""Configuration: frozen pydantic models loaded from TOML and validated once at start.

Units are SI throughout (metres, radians, seconds); positions are in the robot's base frame.
One module per section (:mod:`~skind.config.robot`, :mod:`~skind.config.loop`,
:mod:`~skind.config.controller`, :mod:`~skind.config.workspace`, :mod:`~skind.config.zenoh`,
:mod:`~skind.config.hal`), the root :mod:`~skind.config.root` and
:mod:`~skind.config.loading`; this module is the public face.
"""

from skind.config.base import Model, PositiveFloat, Vec3, Vec7, format_loc
from skind.config.controller import (
    ControllerConfig,
    FlaccoConfig,
    GoalConfig,
    IkConfig,
    JointBoxConfig,
    QpConfig,
)
from skind.config.hal import FrankaConfig, HalConfig, PybulletConfig, ReplayConfig
from skind.config.loading import CONFIG_DIR, load_config, parse_config
from skind.config.loop import LoopConfig, RealtimeConfig
from skind.config.robot import (
    PANDA_CAPSULES,
    PANDA_DDDQ_MAX,
    PANDA_DDQ_MAX,
    PANDA_DQ_MAX,
    PANDA_JOINTS,
    PANDA_Q_MAX,
    PANDA_Q_MIN,
    PANDA_Q_READY,
    BodyConfig,
    CapsuleConfig,
    JointLimits,
    RobotConfig,
    ToolFrame,
)
from skind.config.root import SkindConfig
from skind.config.workspace import Workspace
from skind.config.zenoh import ZenohConfig

__all__ = [
    "CONFIG_DIR",
    "PANDA_CAPSULES",
    "PANDA_DDDQ_MAX",
    "PANDA_DDQ_MAX",
    "PANDA_DQ_MAX",
    "PANDA_JOINTS",
    "PANDA_Q_MAX",
    "PANDA_Q_MIN",
    "PANDA_Q_READY",
    "BodyConfig",
    "CapsuleConfig",
    "ControllerConfig",
    "FlaccoConfig",
    "FrankaConfig",
    "GoalConfig",
    "HalConfig",
    "IkConfig",
    "JointBoxConfig",
    "JointLimits",
    "LoopConfig",
    "Model",
    "PositiveFloat",
    "PybulletConfig",
    "QpConfig",
    "RealtimeConfig",
    "ReplayConfig",
    "RobotConfig",
    "SkindConfig",
    "ToolFrame",
    "Vec3",
    "Vec7",
    "Workspace",
    "ZenohConfig",
    "format_loc",
    "load_config",
    "parse_config",
]
