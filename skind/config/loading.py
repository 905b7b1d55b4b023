"""Loading: TOML files to a validated :class:`~skind.config.root.SkindConfig`.

An invalid file raises :class:`~skind.errors.ConfigError` in one line naming the file, the
dotted key and what was expected.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from skind.config.base import format_loc
from skind.config.root import SkindConfig
from skind.errors import ConfigError

#: ``config/`` of a source checkout (absent in an installed wheel).
CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"


def parse_config(data: dict[str, Any], path: Path | str | None = None) -> SkindConfig:
    """Validate a configuration mapping; raise ConfigError naming the file and key."""
    try:
        return SkindConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = format_loc(tuple(err["loc"]))
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "missing" and err["loc"] and isinstance(err["loc"][-1], int):
            key = format_loc(tuple(err["loc"][:-1]))
            msg = f"too few values: item [{err['loc'][-1]}] is missing"
        elif err["type"] == "too_long":
            msg = f"too many values: {msg}"
        elif "input" in err and err["type"] != "missing":
            msg = f"{msg} (got {err['input']!r})"
        more = f" (and {len(exc.errors()) - 1} more problems)" if len(exc.errors()) > 1 else ""
        raise ConfigError(path, key, msg + more) from None


def load_config(path: Path | str | None = None) -> SkindConfig:
    """Load and validate a TOML configuration file; None gives the embedded default.

    The embedded default is ``config/sim.toml`` in a source checkout; an installed wheel has no
    ``config/`` folder and uses the model defaults, which that file spells out (a test keeps the
    two equal).
    """
    if path is None:
        path = CONFIG_DIR / "sim.toml"
        if not path.is_file():
            return SkindConfig()
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(path, "<file>", f"cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        problem = f"not UTF-8 text: byte 0x{exc.object[exc.start]:02x} at offset {exc.start}"
        raise ConfigError(path, "<file>", problem) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "<toml>", f"not valid TOML: {exc}") from None
    return parse_config(data, path)
