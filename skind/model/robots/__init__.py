"""Robot descriptions shipped with the package: ``robots/NAME/`` holds ``robot.toml``.

``robot.toml`` is the robot's data (joint names, limits, ready pose, tool frame, body capsules);
``NAME.urdf`` its kinematic model without meshes, which :func:`urdf_path` resolves for the
``skind:NAME`` URDF scheme. Read through :mod:`importlib.resources`, so they are found in a
source checkout and in an installed wheel alike (the wheel is installed unzipped).
"""

from __future__ import annotations

import tomllib
from functools import cache
from importlib.resources import files
from pathlib import Path
from typing import Any


def robots() -> tuple[str, ...]:
    """Names of the packaged robots (the folders that hold a ``robot.toml``)."""
    root = files(__name__)
    return tuple(sorted(p.name for p in root.iterdir() if (p / "robot.toml").is_file()))


def robot_file(name: str, filename: str) -> Path:
    """Path of ``filename`` in packaged robot ``name``; FileNotFoundError names the robots."""
    res = files(__name__) / name / filename
    if not res.is_file():
        raise FileNotFoundError(
            f"no {filename} for robot {name!r} in skind's package data "
            f"(packaged robots: {', '.join(robots()) or 'none'})"
        )
    return Path(str(res))


@cache
def robot_data(name: str) -> dict[str, Any]:
    """The parsed ``robot.toml`` of packaged robot ``name`` (read once per process)."""
    return tomllib.loads(robot_file(name, "robot.toml").read_text(encoding="utf-8"))


def urdf_path(name: str) -> Path:
    """The packaged kinematic URDF of robot ``name`` (``robots/NAME/NAME.urdf``)."""
    return robot_file(name, f"{name}.urdf")
