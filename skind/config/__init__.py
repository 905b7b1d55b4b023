"""Configuration: frozen pydantic models loaded from TOML and validated once at start.

The schema lives in this package's modules; this module is its public face.
"""

from skind.config.hal import FrankaConfig, HalConfig, PybulletConfig, ReplayConfig
from skind.config.schema import (
    CONFIG_DIR,
    PANDA_DDDQ_MAX,
    PANDA_DDQ_MAX,
    PANDA_DQ_MAX,
    PANDA_Q_MAX,
    PANDA_Q_MIN,
    PANDA_Q_READY,
    ControllerConfig,
    GoalConfig,
    IkConfig,
    JointLimits,
    LoopConfig,
    RealtimeConfig,
    RobotConfig,
    SkindConfig,
    ToolFrame,
    Workspace,
    ZenohConfig,
    load_config,
    parse_config,
)

__all__ = [
    "CONFIG_DIR",
    "PANDA_DDDQ_MAX",
    "PANDA_DDQ_MAX",
    "PANDA_DQ_MAX",
    "PANDA_Q_MAX",
    "PANDA_Q_MIN",
    "PANDA_Q_READY",
    "ControllerConfig",
    "FrankaConfig",
    "GoalConfig",
    "HalConfig",
    "IkConfig",
    "JointLimits",
    "LoopConfig",
    "PybulletConfig",
    "RealtimeConfig",
    "ReplayConfig",
    "RobotConfig",
    "SkindConfig",
    "ToolFrame",
    "Workspace",
    "ZenohConfig",
    "load_config",
    "parse_config",
]
