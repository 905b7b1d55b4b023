"""The base of a backend's options: the model of its ``[hal.<name>]`` configuration table.

Each backend class names its model (:attr:`hal.interface.ArmBackend.options`); the configuration
validates the configured backend's table with it, so a plugin backend gets its own options too.
An options module must not import the backend's heavy packages (pybullet, pylibfranka): the
configuration imports it to validate a file on any machine.
"""

from __future__ import annotations

from typing import TypeVar

from pydantic import BaseModel, ConfigDict

from hal.errors import HardwareInitError


class BackendOptions(BaseModel):
    """Options of a backend: frozen, unknown keys refused, no NaN. The base has no fields."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


OptionsT = TypeVar("OptionsT", bound=BackendOptions)


def expect_options(options: BackendOptions, model: type[OptionsT], backend: str) -> OptionsT:
    """``options`` as an instance of ``model``.

    Raises:
        HardwareInitError: ``options`` is another backend's model.
    """
    if not isinstance(options, model):
        raise HardwareInitError(
            f"{backend}: options must be {model.__name__}, got {type(options).__name__}"
        )
    return options
