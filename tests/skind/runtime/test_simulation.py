"""The simulated skin's wiring: which arm gets an emulated skin, where it casts, what it sends."""

from __future__ import annotations

from typing import Literal

import numpy as np
import pytest

from hal.interface import ArmBackend, HalStatus, JointState
from hal.sim.skin_arm import EmulatedSkinArm
from hal.types import FloatArray
from skind.config import SkindConfig
from skind.config.skin import SkinConfig
from skind.errors import ConfigError
from skind.model.kinematics import Kinematics
from skind.perception.layout import resolve_layout
from skind.perception.source import make_skin_source
from skind.runtime.builder import make_arm, robot_spec
from skind.runtime.simulation import emulator_mode, simulate_skin, skin_emulator

Mode = Literal["auto", "world", "kinematic", "off"]


def _cfg(skin: SkinConfig, mode: Mode, backend: str = "pybullet") -> SkindConfig:
    cfg = SkindConfig()
    hal = cfg.hal.model_copy(update={"skin_emulator": mode, "backend": backend})
    return cfg.model_copy(update={"skin": skin, "hal": hal})


def test_modes() -> None:
    skin = SkinConfig()
    assert emulator_mode(_cfg(skin, "auto")) == "world"
    assert emulator_mode(_cfg(skin, "auto", backend="franka")) == "off"
    assert emulator_mode(_cfg(skin, "kinematic", backend="franka")) == "kinematic"


def test_off_leaves_the_arm_alone(kin: Kinematics, skin_cfg: SkinConfig) -> None:
    cfg = _cfg(skin_cfg, "off")
    arm = make_arm(cfg)
    assert simulate_skin(arm, cfg, kin, resolve_layout(cfg.skin)) is arm
    assert skin_emulator(arm) is None
    arm.shutdown()


def test_world_mode_casts_in_the_backends_world_and_sends_after_advance(
    kin: Kinematics, skin_cfg: SkinConfig
) -> None:
    cfg = _cfg(skin_cfg, "world")
    layout = resolve_layout(cfg.skin)
    arm = simulate_skin(make_arm(cfg), cfg, kin, layout)
    assert isinstance(arm, EmulatedSkinArm) and skin_emulator(arm) is None
    source = make_skin_source(layout)
    source.open()  # a virtual bus delivers only to buses open when a frame is sent
    try:
        arm.configure()
        emu = skin_emulator(arm)
        assert emu is not None and arm.world is not None and arm.kinematic_world is None
        assert emu.world is arm.world and arm.world.sensing is not None
        st = JointState.zeros(arm.n_dof)
        arm.activate()
        frames = 0
        for _ in range(30):
            assert arm.read(st) is HalStatus.OK
            assert arm.write(np.zeros(arm.n_dof)) is HalStatus.OK
            frames += source.poll(st.t)
            arm.advance()
        assert frames > 0 and source.counters().accepted == frames
    finally:
        arm.shutdown()
        source.close()


class WorldlessArm(ArmBackend):
    """A backend without a simulated world (as real hardware)."""

    name = "worldless"

    def _on_configure(self) -> None:
        pass

    def _on_shutdown(self) -> None:
        pass

    def read(self, state: JointState) -> HalStatus:
        return HalStatus.OK

    def write(self, dq: FloatArray) -> HalStatus:
        return HalStatus.OK


def test_world_mode_without_a_world_names_the_key(kin: Kinematics, skin_cfg: SkinConfig) -> None:
    cfg = _cfg(skin_cfg, "world")
    arm = simulate_skin(WorldlessArm(robot_spec(cfg)), cfg, kin, resolve_layout(cfg.skin))
    with pytest.raises(ConfigError, match=r"hal\.skin_emulator.*'world' needs a backend") as info:
        arm.configure()
    assert "'worldless' has none (use 'kinematic')" in str(info.value)
    arm.shutdown()
