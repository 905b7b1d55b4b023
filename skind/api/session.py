"""The daemon's Zenoh session configuration, from the ``[zenoh]`` section."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import zenoh

from skind.config import ZenohConfig
from skind.errors import ConfigError

__all__ = ["build_zenoh_config"]

#: protocols whose address is ``host:port`` (IPv6 hosts in brackets).
_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_IP_LOCATOR = re.compile(
    r"^[a-z]+/(\[[0-9A-Fa-f:.]+\]|[^\s:/?#\[\]]+):"
    r"([0-9]|[1-9][0-9]{1,3}|[1-5][0-9]{4}|6[0-4][0-9]{3}|65[0-4][0-9]{2}|655[0-2][0-9]|6553[0-5])"
    r"([?#].*)?$"
)


def build_zenoh_config(cfg: ZenohConfig, path: Path | str | None = None) -> zenoh.Config:
    """Build the Zenoh session configuration of the daemon.

    Starts from ``cfg.config_file`` when given, then sets ``mode`` and
    ``scouting/multicast/enabled``, and ``listen/endpoints`` / ``connect/endpoints`` when they
    are non-empty. Without a config file, empty endpoint lists are set too, so an empty
    ``listen`` means "do not listen" rather than Zenoh's default of every interface; with a
    file, an empty list leaves the file's endpoints in place. ``path`` is the skind
    configuration file the section came from, named in errors.

    Raises:
        ConfigError: the Zenoh file cannot be read or a value is refused by Zenoh (a refused
            endpoint is located at its index, e.g. ``zenoh.listen[0]``).

    """
    if cfg.config_file:
        try:
            conf = zenoh.Config.from_file(cfg.config_file)
        except zenoh.ZError as exc:
            raise ConfigError(
                path,
                "zenoh.config_file",
                f"{cfg.config_file}: not a usable Zenoh configuration: {_reason(exc)}",
            ) from None
    else:
        conf = zenoh.Config()
    for name in ("listen", "connect"):
        for i, endpoint in enumerate(getattr(cfg, name)):
            try:
                zenoh.Config().insert_json5(f"{name}/endpoints", json.dumps([endpoint]))
            except zenoh.ZError as exc:
                problem = f"{endpoint!r} is not a Zenoh endpoint: {_reason(exc)}"
                raise ConfigError(path, f"zenoh.{name}[{i}]", problem) from None
            if not _IP_LOCATOR.match(endpoint) and endpoint.split("/", 1)[0] in _IP_PROTOCOLS:
                problem = f"{endpoint!r}: expected <protocol>/<host>:<port>, port 0..65535"
                raise ConfigError(path, f"zenoh.{name}[{i}]", problem)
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
            problem = f"refused by Zenoh ({value!r}): {_reason(exc)}"
            raise ConfigError(path, name, problem) from None
    return conf


def _reason(exc: zenoh.ZError) -> str:
    """Zenoh's message without the Rust wrapper and the source locations it appends."""
    text = str(exc)
    inner = re.search(r'msg: "(.*?)"', text)
    if inner is not None:
        text = inner.group(1)
    return re.sub(r" at /\S+:\d+\.?", "", text).strip()
