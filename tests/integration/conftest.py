"""Fixtures for whole-daemon tests: free loopback ports and configurations that use them."""

from __future__ import annotations

import socket
import subprocess
from pathlib import Path
from typing import Any

import pytest

from skind.config import SkindConfig, load_config
from skind.perception.stage import SkinPerception
from skind.runtime.daemon import Daemon


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def config_with(overrides: dict[str, Any], base: SkindConfig | None = None) -> SkindConfig:
    """The embedded default with nested ``overrides`` applied."""
    data = (base or load_config()).model_dump()

    def merge(dst: dict[str, Any], src: dict[str, Any]) -> None:
        for k, v in src.items():
            if isinstance(v, dict) and isinstance(dst.get(k), dict):
                merge(dst[k], v)
            else:
                dst[k] = v

    merge(data, overrides)
    return SkindConfig.model_validate(data)


def skin_perception(d: Daemon) -> SkinPerception:
    """The daemon's perception stage (the skin's, in every daemon these tests build)."""
    perception = d.c.perception
    assert isinstance(perception, SkinPerception)
    return perception


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def write_toml(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def wait_for_port(
    port: int, timeout: float = 60.0, proc: subprocess.Popen[Any] | None = None
) -> None:
    """Block until something accepts TCP connections on 127.0.0.1:``port``."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode} before listening")
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")
