"""The CLI prints every error skind or its HAL raises on purpose as one line, exit status 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from hal.errors import HalError, HardwareInitError, UnknownBackendError
from skind.cli import main
from skind.errors import ConfigError, SkindError


def test_hal_errors_share_the_skind_root() -> None:
    assert issubclass(HalError, SkindError)
    assert issubclass(HardwareInitError, SkindError)
    assert issubclass(UnknownBackendError, SkindError) and issubclass(UnknownBackendError, KeyError)
    assert issubclass(ConfigError, SkindError)


def test_a_hal_error_is_one_line_with_status_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "nope.toml"
    cfg.write_text('[hal]\nbackend = "nope"\n', encoding="utf-8")
    assert main(["check-config", str(cfg), "--build"]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"skind check-config: error: {cfg}: hal.backend: unknown HAL backend 'nope'; "
        "known backends: franka, pybullet, replay\n"
    )


def test_a_config_error_keeps_its_format(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[hal.pybullet]\npacing = "sometimes"\n', encoding="utf-8")
    assert main(["check-config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"skind check-config: error: {cfg}: hal.pybullet.pacing: "
        "Input should be 'realtime' or 'lockstep' (got 'sometimes')\n"
    )
