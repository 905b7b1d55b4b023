"""The backend registry: built-ins and entry-point plugins, each with its own options model."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from importlib.metadata import EntryPoint

import numpy as np
import pytest
from pydantic import Field

import hal.registry as registry
from hal.backends.options import PybulletOptions
from hal.errors import HardwareInitError, UnknownBackendError
from hal.interface import ArmBackend, HalStatus, JointState, RobotSpec
from hal.options import BackendOptions
from hal.types import FloatArray
from skind.config import parse_config
from skind.errors import ConfigError
from skind.runtime.builder import make_arm, robot_spec
from tests.support import ROOT


class ToyOptions(BackendOptions):
    """A plugin's ``[hal.toy]`` table."""

    port: int = Field(default=1, ge=1)
    label: str = "toy"


class ToyArm(ArmBackend):
    """A plugin backend: holds still, reports its options."""

    name = "toy"
    options = ToyOptions

    def __init__(self, robot: RobotSpec, port: int = 1, label: str = "toy") -> None:
        super().__init__(robot)
        self.port = port
        self.label = label

    def _on_configure(self) -> None:
        pass

    def _on_shutdown(self) -> None:
        pass

    def read(self, state: JointState) -> HalStatus:
        state.q[:] = self.robot.q_home
        return HalStatus.OK

    def write(self, dq: FloatArray) -> HalStatus:
        return HalStatus.OK


@pytest.fixture
def toy_plugin(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """``toy`` registered through the ``skind.hal`` entry-point group."""
    ep = EntryPoint(name="toy", value=f"{__name__}:ToyArm", group=registry.GROUP)

    def entry_points(group: str) -> list[EntryPoint]:
        return [ep] if group == registry.GROUP else []

    monkeypatch.setattr(registry, "entry_points", entry_points)
    yield


def test_a_plugin_is_found_with_its_options(toy_plugin: None) -> None:
    assert "toy" in registry.known_backends()
    assert registry.is_registered("toy")
    assert registry.backend_class("toy") is ToyArm
    assert registry.backend_options("toy") is ToyOptions


def test_a_plugin_table_is_validated_by_its_model_and_builds_the_backend(toy_plugin: None) -> None:
    cfg = parse_config({"hal": {"backend": "toy", "toy": {"port": 5}}})
    assert cfg.hal.options == ToyOptions(port=5)
    arm = make_arm(cfg)
    assert isinstance(arm, ToyArm) and (arm.port, arm.label) == (5, "toy")
    # defaults without a table, and a dump validates back to the same configuration
    assert parse_config({"hal": {"backend": "toy"}}).hal.options == ToyOptions()
    dumped = cfg.model_dump(mode="json")
    assert dumped["hal"]["toy"] == {"port": 5, "label": "toy"}
    assert parse_config(dumped) == cfg


def test_a_plugin_table_error_names_the_file_and_dotted_key(toy_plugin: None) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config({"hal": {"backend": "toy", "toy": {"port": 0}}}, "a.toml")
    assert (info.value.path, info.value.key) == ("a.toml", "hal.toy.port")
    assert (
        str(info.value)
        == "a.toml: hal.toy.port: Input should be greater than or equal to 1 (got 0)"
    )
    with pytest.raises(ConfigError, match=r"^a.toml: hal.toy.colour: unknown key$"):
        parse_config({"hal": {"backend": "toy", "toy": {"colour": "red"}}}, "a.toml")


def test_an_unregistered_backend_table_is_an_unknown_key() -> None:
    with pytest.raises(ConfigError, match=r"^hal.toy: unknown key$"):
        parse_config({"hal": {"backend": "toy", "toy": {"port": 5}}})
    cfg = parse_config({"hal": {"backend": "toy"}})
    with pytest.raises(UnknownBackendError, match="known backends: franka, pybullet, replay"):
        make_arm(cfg)


def test_each_built_in_backend_declares_the_registered_options_model() -> None:
    for name in registry.BACKENDS:
        assert registry.backend_class(name).options is registry.backend_options(name), name


def test_a_backend_refuses_another_backends_options() -> None:
    spec = robot_spec(parse_config({}))
    with pytest.raises(
        HardwareInitError, match="toy: options must be ToyOptions, got PybulletOptions"
    ):
        ToyArm.from_options(spec, PybulletOptions())
    arm = ToyArm.from_options(spec, ToyOptions(label="b"))
    st = JointState.zeros(7)
    assert arm.read(st) is HalStatus.OK and arm.label == "b"
    np.testing.assert_array_equal(st.q, spec.q_home)


def test_validating_a_config_imports_neither_pybullet_nor_pylibfranka() -> None:
    code = (
        "import sys\n"
        "from skind.config import load_config\n"
        "from hal.registry import backend_options\n"
        "for f in ('config/sim.toml', 'config/franka-sim.toml'):\n"
        "    load_config(f).hal.options\n"
        "for n in ('pybullet', 'franka', 'replay'):\n"
        "    backend_options(n)\n"
        "print(sorted({'pybullet', 'pylibfranka'} & set(sys.modules)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]"


def test_a_plugin_that_cannot_be_imported_is_a_config_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    ep = EntryPoint(name="broken", value="no_such_module_here:Arm", group=registry.GROUP)
    monkeypatch.setattr(registry, "entry_points", lambda group: [ep])
    with pytest.raises(ConfigError) as info:
        parse_config({"hal": {"backend": "broken"}}, "b.toml")
    assert info.value.key == "hal.backend"
    assert info.value.problem == (
        "HAL backend 'broken' needs a package that is not installed: "
        "No module named 'no_such_module_here' (got 'broken')"
    )
