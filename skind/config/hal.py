"""The ``[hal]`` section: which arm backend runs, who produces skin frames, the backends' options.

Each backend's ``[hal.<name>]`` table is validated by that backend's options model
(:attr:`hal.interface.ArmBackend.options`). The built-in backends' tables are fields of
:class:`HalConfig` (each validated whichever backend runs); a plugin backend's table is
validated when it is the configured backend, with the model its class declares, and errors
name the same dotted keys (``hal.<name>.<key>``).
"""

from __future__ import annotations

import functools
from typing import Any, Literal

from pydantic import (
    Field,
    ModelWrapValidatorHandler,
    PrivateAttr,
    SerializationInfo,
    SerializerFunctionWrapHandler,
    ValidationError,
    create_model,
    model_serializer,
    model_validator,
)
from pydantic_core import PydanticCustomError

from hal.backends.options import FrankaOptions, PybulletOptions, ReplayOptions
from hal.errors import HalError
from hal.options import BackendOptions
from hal.registry import backend_options, is_registered
from skind.config.base import Model

__all__ = ["FrankaConfig", "HalConfig", "PybulletConfig", "ReplayConfig"]

#: the built-in backends' options under the configuration's names.
PybulletConfig = PybulletOptions
FrankaConfig = FrankaOptions
ReplayConfig = ReplayOptions


class HalConfig(Model):
    """Which arm backend to run and its settings."""

    backend: str = "pybullet"
    #: who produces skin frames in this configuration: ``world`` = the emulated skin ray-casts
    #: in the pybullet backend's own world; ``kinematic`` = it ray-casts in a kinematic-only
    #: world that follows the measured joints (a real or remote arm without real skin);
    #: ``off`` = real skin units on the configured buses; ``auto`` = ``world`` for pybullet,
    #: else ``off``.
    skin_emulator: Literal["auto", "world", "kinematic", "off"] = "auto"
    pybullet: PybulletConfig = PybulletConfig()
    franka: FrankaConfig = FrankaConfig()
    replay: ReplayConfig = ReplayConfig()
    #: the options of a plugin backend (its ``[hal.<backend>]`` table), None for a built-in.
    _plugin: BackendOptions | None = PrivateAttr(default=None)

    @model_validator(mode="wrap")
    @classmethod
    def _plugin_table(cls, data: Any, handler: ModelWrapValidatorHandler[HalConfig]) -> HalConfig:
        """Validate a plugin backend's table with its own options model.

        An unknown backend is left to the builder (it names the known ones); its table, if
        any, is then refused as an unknown key.
        """
        name = data.get("backend") if isinstance(data, dict) else None
        if not isinstance(name, str) or name in cls.model_fields or not is_registered(name):
            return handler(data)
        try:
            model = backend_options(name)
        except HalError as exc:  # located at hal.backend
            error = PydanticCustomError("backend_options", "{reason}", {"reason": str(exc)})
            raise ValidationError.from_exception_data(
                cls.__name__, [{"type": error, "loc": ("backend",), "input": name}]
            ) from None
        hal = handler({k: v for k, v in data.items() if k != name})
        table = _table_model(name, model).model_validate({name: data.get(name, {})})
        hal._plugin = table.options
        return hal

    @model_serializer(mode="wrap")
    def _dump(self, handler: SerializerFunctionWrapHandler, info: SerializationInfo) -> Any:
        """The fields, plus a plugin backend's table under its name (so a dump validates back)."""
        out = handler(self)
        if self._plugin is not None and isinstance(out, dict):
            out[self.backend] = self._plugin.model_dump(mode=info.mode)
        return out

    @property
    def options(self) -> BackendOptions:
        """The configured backend's options (empty for an unknown backend)."""
        if self.backend in type(self).model_fields:
            value = getattr(self, self.backend)
            if isinstance(value, BackendOptions):
                return value
        return self._plugin if self._plugin is not None else BackendOptions()


@functools.cache
def _table_model(name: str, model: type[BackendOptions]) -> type[_Table]:
    """A one-field model ``{name: model}``, so a plugin table's errors are located under it."""
    return create_model(
        f"HalTable_{name}",
        __base__=_Table,
        options=(model, Field(alias=name)),
    )


class _Table(Model):
    """Base of :func:`_table_model`'s models."""

    options: BackendOptions
