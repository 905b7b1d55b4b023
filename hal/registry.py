"""Backend registry: a name maps to ``"module:Class"`` and is imported only when asked for.

So a robot PC never imports pybullet, and a simulation never imports pylibfranka. Third-party
backends register through the ``skind.hal`` entry-point group. A backend's options model
(:attr:`hal.interface.ArmBackend.options`) is found without importing a built-in backend's
module (:data:`OPTIONS`); a plugin's is read from its class.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any

from hal.errors import HardwareInitError, UnknownBackendError
from hal.interface import ArmBackend
from hal.options import BackendOptions

BACKENDS: dict[str, str] = {
    "pybullet": "hal.backends.pybullet_arm:PybulletArm",
    "franka": "hal.backends.franka:FrankaArm",
    "replay": "hal.backends.replay:ReplayArm",
}
#: the options model of each built-in backend, in modules that import no backend package.
OPTIONS: dict[str, str] = {
    "pybullet": "hal.backends.options:PybulletOptions",
    "franka": "hal.backends.options:FrankaOptions",
    "replay": "hal.backends.options:ReplayOptions",
}
GROUP = "skind.hal"


def known_backends() -> list[str]:
    """Names of built-in and entry-point backends, sorted."""
    names = set(BACKENDS)
    names.update(ep.name for ep in entry_points(group=GROUP))
    return sorted(names)


def is_registered(name: str) -> bool:
    """Whether ``name`` is a built-in or entry-point backend (imports nothing)."""
    return name in BACKENDS or any(ep.name == name for ep in entry_points(group=GROUP))


def backend_options(name: str) -> type[BackendOptions]:
    """The options model of backend ``name``; a built-in's is imported without its backend.

    Raises:
        UnknownBackendError: no such backend.
        HardwareInitError: a plugin backend's module cannot be imported.
    """
    target = OPTIONS.get(name)
    if target is None:
        return backend_class(name).options
    module_name, _, attr = target.partition(":")
    model: type[BackendOptions] = getattr(importlib.import_module(module_name), attr)
    return model


def backend_class(name: str) -> type[ArmBackend]:
    """Import and return the backend class registered as ``name``.

    Raises:
        UnknownBackendError: no such backend (the message lists the known ones).
        HardwareInitError: the backend's module cannot be imported (e.g. missing package).
    """
    target = BACKENDS.get(name)
    if target is None:
        for ep in entry_points(group=GROUP):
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
