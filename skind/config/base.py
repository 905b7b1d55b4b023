"""The base of every configuration model, its vector types, and error-location formatting."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

Vec3 = tuple[float, float, float]
Vec7 = tuple[float, float, float, float, float, float, float]
PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]


class Model(BaseModel):
    """Base for every configuration model: frozen, unknown keys refused, no NaN."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


def format_loc(loc: tuple[int | str, ...]) -> str:
    """A pydantic error location as a dotted key, e.g. ``robot.limits.dq_max[3]``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + part
    return out or "<root>"
