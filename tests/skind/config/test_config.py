"""Configuration: defaults, the embedded default file, and errors that name file and key."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from skind.config import (
    CONFIG_DIR,
    PANDA_DDDQ_MAX,
    SkindConfig,
    load_config,
)
from skind.errors import ConfigError


def test_embedded_default_is_sim_on_loopback() -> None:
    cfg = load_config()
    assert cfg.hal.backend == "pybullet"
    assert cfg.loop.rate_hz == 1000.0
    assert cfg.zenoh.listen == ("tcp/127.0.0.1:7447",)
    assert cfg.zenoh.multicast_scouting is False
    assert cfg.robot.limits.dddq_max == PANDA_DDDQ_MAX
    assert cfg.robot.limits.dddq_max == (7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0)
    assert cfg.robot.limits.ddq_max == (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)


def test_every_shipped_config_validates() -> None:
    files = sorted(CONFIG_DIR.glob("*.toml"))
    assert files
    for f in files:
        assert isinstance(load_config(f), SkindConfig)


@pytest.mark.parametrize(
    ("text", "key", "problem"),
    [
        ("[loop]\nrate_hz = -5\n", "loop.rate_hz", "greater than 0"),
        ("[loop]\nrate = 1000\n", "loop.rate", "unknown key"),
        ('[hal.pybullet]\npacing = "fast"\n', "hal.pybullet.pacing", "'realtime' or 'lockstep'"),
        ("[robot.limits]\ndq_max = [1, 2, 3]\n", "robot.limits.dq_max", "too few values"),
        (
            "[robot.limits]\nq_min = [0,0,0,0,0,0,0]\nq_max = [0,1,1,1,1,1,1]\n",
            "robot.limits",
            "q_min 0.0 must be below q_max 0.0",
        ),
        ('[zenoh]\nlisten = "tcp/127.0.0.1:7447"\n', "zenoh.listen", "tuple"),
    ],
)
def test_invalid_file_names_file_key_and_expectation(
    tmp_path: Path, text: str, key: str, problem: str
) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(f)
    err = info.value
    assert err.path == str(f)
    assert err.key == key
    assert problem in err.problem
    assert str(f) in str(err) and key in str(err)


def test_not_toml_and_missing_file(tmp_path: Path) -> None:
    f = tmp_path / "broken.toml"
    f.write_text("[loop\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(f)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_config_is_frozen() -> None:
    cfg = load_config()
    with pytest.raises(Exception, match="frozen"):
        cfg.loop.rate_hz = 5.0


def _skind(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "skind", *args], capture_output=True, text=True, timeout=120
    )


def test_check_config_cli(tmp_path: Path) -> None:
    ok = _skind("check-config", str(CONFIG_DIR / "sim.toml"))
    assert ok.returncode == 0, ok.stderr
    assert '"rate_hz": 1000.0' in ok.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller]\nkind = 'magic'\n")
    res = _skind("check-config", str(bad))
    assert res.returncode == 2
    assert str(bad) in res.stderr and "controller.kind" in res.stderr


def test_check_config_build_compiles_into_a_given_cache(tmp_path: Path) -> None:
    """``--build`` constructs every stage, which compiles the kernels into NUMBA_CACHE_DIR
    (what the container image does at build time)."""
    cache = tmp_path / "numba"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    res = subprocess.run(
        [sys.executable, "-m", "skind", "check-config", str(CONFIG_DIR / "sim.toml"), "--build"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert res.returncode == 0, res.stderr
    assert any(cache.rglob("*.nbi")), "no numba index files in the cache"


def test_sim_toml_spells_out_the_model_defaults() -> None:
    """An installed wheel (no config/ folder) falls back to SkindConfig(): the same thing."""
    assert load_config(CONFIG_DIR / "sim.toml") == SkindConfig()


def test_public_face_keeps_every_name_and_sections_have_their_modules() -> None:
    import skind.config as config

    before_split = {
        "CONFIG_DIR", "PANDA_DDDQ_MAX", "PANDA_DDQ_MAX", "PANDA_DQ_MAX", "PANDA_Q_MAX",
        "PANDA_Q_MIN", "PANDA_Q_READY", "ControllerConfig", "FrankaConfig", "GoalConfig",
        "HalConfig", "IkConfig", "JointLimits", "LoopConfig", "PybulletConfig", "RealtimeConfig",
        "ReplayConfig", "RobotConfig", "SkindConfig", "ToolFrame", "Workspace", "ZenohConfig",
        "load_config", "parse_config",
        # formerly skind.config.control
        "PANDA_CAPSULES", "BodyConfig", "CapsuleConfig", "FlaccoConfig", "JointBoxConfig",
        "QpConfig",
    }  # fmt: skip
    assert before_split <= set(config.__all__)
    assert all(hasattr(config, name) for name in config.__all__)
    home = {
        "RobotConfig": "robot", "BodyConfig": "robot", "LoopConfig": "loop",
        "QpConfig": "controller", "Workspace": "workspace", "ZenohConfig": "zenoh",
        "SkindConfig": "root", "load_config": "loading", "Model": "base",
    }  # fmt: skip
    for name, module in home.items():
        assert getattr(config, name).__module__ == f"skind.config.{module}", name
