"""The daemon's Zenoh session configuration, from the ``[zenoh]`` section."""

from __future__ import annotations

import json
from typing import Any

import zenoh

from skind.config import ZenohConfig
from skind.errors import ConfigError

__all__ = ["build_zenoh_config"]


def build_zenoh_config(cfg: ZenohConfig) -> zenoh.Config:
    """Build the Zenoh session configuration of the daemon.

    Starts from ``cfg.config_file`` when given, then sets ``mode`` and
    ``scouting/multicast/enabled``, and ``listen/endpoints`` / ``connect/endpoints`` when they
    are non-empty. Without a config file, empty endpoint lists are set too, so an empty
    ``listen`` means "do not listen" rather than Zenoh's default of every interface; with a
    file, an empty list leaves the file's endpoints in place.

    Raises:
        ConfigError: the file cannot be read or a value is refused by Zenoh.

    """
    if cfg.config_file:
        try:
            conf = zenoh.Config.from_file(cfg.config_file)
        except zenoh.ZError as exc:
            raise ConfigError(
                cfg.config_file, "zenoh.config_file", f"not a usable Zenoh configuration: {exc}"
            ) from None
    else:
        conf = zenoh.Config()
    settings: list[tuple[str, str, Any]] = [
        ("zenoh.mode", "mode", cfg.mode),
        ("zenoh.multicast_scouting", "scouting/multicast/enabled", cfg.multicast_scouting),
    ]
    if cfg.listen or not cfg.config_file:
        settings.append(("zenoh.listen", "listen/endpoints", list(cfg.listen)))
    if cfg.connect or not cfg.config_file:
        settings.append(("zenoh.connect", "connect/endpoints", list(cfg.connect)))
    for name, key, value in settings:
        try:
            conf.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            problem = f"refused by Zenoh ({value!r}): {exc}"
            raise ConfigError(cfg.config_file, name, problem) from None
    return conf
