"""The key expressions of the Zenoh API (``shared/spec/zenoh-api.md``): ``<prefix>/<robot>/*``."""

from __future__ import annotations

from dataclasses import dataclass

import zenoh

from skind.errors import ConfigError

__all__ = ["Keys"]


@dataclass(frozen=True)
class Keys:
    """The key expressions of one robot's interface."""

    state: str
    points: str
    diagnostics: str
    goal: str
    stop: str
    recover: str
    alive: str

    @classmethod
    def for_robot(cls, prefix: str, robot: str) -> Keys:
        """Build the keys ``<prefix>/<robot>/<name>``.

        Raises:
            ConfigError: the prefix or robot name does not give valid Zenoh key expressions.

        """
        base = f"{prefix}/{robot}"
        try:
            zenoh.KeyExpr(base)
        except zenoh.ZError as exc:
            raise ConfigError(
                None, "zenoh.prefix", f"{base!r} is not a valid Zenoh key expression: {exc}"
            ) from None
        return cls(
            state=f"{base}/state",
            points=f"{base}/points",
            diagnostics=f"{base}/diagnostics",
            goal=f"{base}/goal",
            stop=f"{base}/stop",
            recover=f"{base}/recover",
            alive=f"{base}/alive",
        )
