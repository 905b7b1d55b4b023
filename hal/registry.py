"""Backend registry: a name maps to ``"module:Class"`` and is imported only when asked for.

So a robot PC never imports pybullet, and a simulation never imports pylibfranka. Third-party
backends register through the ``skind.hal`` entry-point group.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any

from hal.errors import HardwareInitError, UnknownBackendError
from hal.interface import ArmBackend

BACKENDS: dict[str, str] = {
    "pybullet": "hal.backends.pybullet_arm:PybulletArm",
    "franka": "hal.backends.franka:FrankaArm",
    "replay": "hal.backends.replay:ReplayArm",
}


def known_backends() -> list[str]:
    """Names of built-in and entry-point backends, sorted."""
    names = set(BACKENDS)
    names.update(ep.name for ep in entry_points(group="skind.hal"))
    return sorted(names)


def backend_class(name: str) -> type[ArmBackend]:
    """Import and return the backend class registered as ``name``.

    Raises:
        UnknownBackendError: no such backend (the message lists the known ones).
        HardwareInitError: the backend's module cannot be imported (e.g. missing package).
    """
    target = BACKENDS.get(name)
    if target is None:
        for ep in entry_points(group="skind.hal"):
            if ep.name == name:
                target = ep.value
                break
    if target is None:
        raise UnknownBackendError(name, known_backends())
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise HardwareInitError(
            f"HAL backend {name!r} needs a package that is not installed: {exc}"
        ) from exc
    cls: Any = getattr(module, attr)
    if not (isinstance(cls, type) and issubclass(cls, ArmBackend)):
        raise HardwareInitError(f"HAL backend {name!r}: {target} is not an ArmBackend")
    return cls
