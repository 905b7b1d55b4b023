"""The root of the schema: :class:`SkindConfig`, one field per section."""

from __future__ import annotations

from pydantic import model_validator

from skind.config.base import Model
from skind.config.controller import ControllerConfig
from skind.config.hal import HalConfig
from skind.config.loop import LoopConfig
from skind.config.robot import RobotConfig
from skind.config.skin import SkinConfig
from skind.config.workspace import Workspace
from skind.config.zenoh import ZenohConfig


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
