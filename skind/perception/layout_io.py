"""The skin layout's file I/O: the ``[skin]`` table from TOML, and the layout as JSON."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from skind.config.skin import SkinConfig
from skind.errors import ConfigError
from skind.perception.layout import ResolvedLayout

__all__ = ["layout_json", "load_skin_config", "parse_skin_config"]


def layout_json(resolved: ResolvedLayout) -> dict[str, Any]:
    """Build the ``skind layout --json`` document.

    ``{"buses": [{"interface", "channel", "load", "units": [{"id", "link", "sensors"}]}]}`` with
    ``load`` the computed fraction of the bus's capacity (0..1, at
    :data:`~skind.config.skin.BITS_PER_FRAME` bits per frame) and ``sensors`` the number of
    proximity sensors of the unit.
    """
    return {
        "buses": [
            {
                "interface": b.interface,
                "channel": b.channel,
                "load": round(b.load, 4),
                "units": [
                    {
                        "id": resolved.units[u].unit_id,
                        "link": resolved.units[u].link,
                        "sensors": resolved.units[u].n_sensors,
                    }
                    for u in b.units
                ],
            }
            for b in resolved.buses
        ]
    }


def load_skin_config(path: Path | str) -> SkinConfig:
    """Read the ``[skin]`` table of a TOML configuration file (defaults if it has none).

    Raises:
        ConfigError: the file cannot be read or parsed, or the table is invalid (naming the
            dotted key under ``skin``).

    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(p, "<file>", f"cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(p, "<toml>", f"not valid TOML: {exc}") from None
    return parse_skin_config(data.get("skin", {}), p)


def parse_skin_config(data: dict[str, Any], path: Path | str | None = None) -> SkinConfig:
    """Validate a ``[skin]`` mapping; raise ConfigError naming the file and ``skin.<key>``."""
    try:
        return SkinConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = "skin"
        for part in err["loc"]:
            key += f"[{part}]" if isinstance(part, int) else f".{part}"
        msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
        raise ConfigError(path, key, msg) from None
