"""Benchmark scenarios (``../shared/spec/scenario.md``): TOML files validated by pydantic.

A scenario says where the robot starts (``q0``, rad), where its end effector must go (``goal``,
base frame, m) and how obstacles move (``path`` rows ``[t, x, y, z]``: piecewise linear in
simulated seconds, held before the first and after the last row). An invalid file raises
:class:`~skind.errors.ConfigError` naming the file and the key.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from hal.types import FloatArray
from skind.config.base import format_loc
from skind.errors import ConfigError

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class ScenarioGoal(_Strict):
    """The goal: position (m), optional orientation [x, y, z, w], tolerance (m)."""

    position: tuple[Finite, Finite, Finite]
    orientation: tuple[Finite, Finite, Finite, Finite] | None = None
    tolerance: Positive = 0.01

    @field_validator("orientation")
    @classmethod
    def _unit(cls, q: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if q is None:
            return None
        norm = math.sqrt(sum(v * v for v in q))
        if abs(norm - 1.0) > 1e-3:
            raise ValueError(f"not a unit quaternion (norm {norm:.4f})")
        return tuple(v / norm for v in q)


class ScenarioObstacle(_Strict):
    """A sphere (``radius``) or axis-aligned box (``half_extents``) moving along ``path``."""

    shape: Literal["sphere", "box"]
    radius: Positive | None = None
    half_extents: tuple[Positive, Positive, Positive] | None = None
    path: tuple[tuple[Finite, Finite, Finite, Finite], ...] = Field(min_length=1)

    @field_validator("path")
    @classmethod
    def _forward_in_time(
        cls, path: tuple[tuple[float, float, float, float], ...]
    ) -> tuple[tuple[float, float, float, float], ...]:
        for i in range(1, len(path)):
            if path[i][0] < path[i - 1][0]:
                raise ValueError(
                    f"row {i} goes back in time (t = {path[i][0]} after t = {path[i - 1][0]})"
                )
        return path

    @model_validator(mode="after")
    def _size(self) -> ScenarioObstacle:
        if self.shape == "sphere":
            if self.radius is None:
                raise ValueError("a sphere needs 'radius'")
            if self.half_extents is not None:
                raise ValueError("a sphere takes 'radius', not 'half_extents'")
        else:
            if self.half_extents is None:
                raise ValueError("a box needs 'half_extents'")
            if self.radius is not None:
                raise ValueError("a box takes 'half_extents', not 'radius'")
        return self

    def position_at(self, t: float) -> FloatArray:
        """Centre (m, base frame) at scenario time ``t`` (s)."""
        rows = self.path
        if t <= rows[0][0]:
            return np.array(rows[0][1:])
        for a, b in itertools.pairwise(rows):
            if t <= b[0]:
                span = b[0] - a[0]
                s = 0.0 if span <= 0.0 else (t - a[0]) / span
                pa, pb = np.array(a[1:]), np.array(b[1:])
                out: FloatArray = pa + s * (pb - pa)
                return out
        return np.array(rows[-1][1:])

    @property
    def moves(self) -> bool:
        """True when the path has more than one distinct position."""
        return len({r[1:] for r in self.path}) > 1


class Scenario(_Strict):
    """One benchmark scenario."""

    name: str = Field(min_length=1)
    duration: Positive
    q0: tuple[Finite, Finite, Finite, Finite, Finite, Finite, Finite]
    seed: int = 0
    goal: ScenarioGoal
    obstacle: tuple[ScenarioObstacle, ...] = ()


def load_scenario(path: Path | str) -> Scenario:
    """Load one scenario file; ConfigError names the file and the key on any problem."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(path, "<file>", f"cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "<toml>", f"not valid TOML: {exc}") from None
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = format_loc(tuple(err["loc"]))
        msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        raise ConfigError(path, key, msg) from None


def collect_scenarios(paths: list[str]) -> list[tuple[Path, Scenario]]:
    """Scenario files from files and directories (``*.toml``, sorted); names must be unique."""
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            files.extend(sorted(p.glob("*.toml")))
        elif p.exists():
            files.append(p)
        else:
            raise ConfigError(p, "<file>", "no such file or directory")
    out: list[tuple[Path, Scenario]] = []
    seen: dict[str, Path] = {}
    for f in files:
        sc = load_scenario(f)
        if sc.name in seen:
            raise ConfigError(f, "name", f"{sc.name!r} is also the name of {seen[sc.name]}")
        seen[sc.name] = f
        out.append((f, sc))
    return out
