"""Section ``[zenoh]``: the Zenoh session and the API's key prefix and rates."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from skind.config.base import Model


class ZenohConfig(Model):
    """The Zenoh session and the API's key prefix and rates."""

    prefix: str = Field(default="skind", pattern=r"^[A-Za-z0-9_\-/]+$")
    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    #: optional Zenoh JSON5 file; applied first, then the keys above.
    config_file: str | None = None
    state_rate_hz: float = Field(default=100.0, gt=0.0, le=1000.0)
    diagnostics_rate_hz: float = Field(default=1.0, gt=0.0, le=10.0)
