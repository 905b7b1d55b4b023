"""Goal requests received on ``<prefix>/<robot>/goal``: schema, validation and normalisation.

The wire format is the one of ``shared/spec/zenoh-api.md``::

    {"id": str (optional), "position": [x, y, z], "orientation": [x, y, z, w] (optional),
     "max_speed": float (optional, m/s)}

Unknown fields are ignored (the spec lets writers add fields). Everything else that is wrong
raises :class:`~skind.errors.GoalError` whose message names the field and the problem, e.g.
``position[1]: must be finite`` or ``orientation: not a unit quaternion (norm 1.3)``; the Zenoh
interface sends that text back in the error reply.
"""

from __future__ import annotations

import json
import math
import uuid
from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError
from pydantic_core import ErrorDetails

from skind.config import Workspace
from skind.errors import GoalError

__all__ = ["ORIENTATION_TOLERANCE", "Goal", "GoalRequest", "parse_goal"]

#: largest accepted deviation of a quaternion's norm from 1 before it is normalised.
ORIENTATION_TOLERANCE = 1e-3
#: longest accepted goal id (characters); the id is echoed in every state sample.
MAX_ID_LENGTH = 256

#: a JSON number: int or float, never a bool or a numeric string; NaN/inf refused by the model.
_Number = Annotated[float, Strict()]


class GoalRequest(BaseModel):
    """The goal payload as sent by a client, before workspace checks and defaults.

    Attributes:
        id: client-chosen goal id; generated when absent.
        position: target end-effector position (m, base frame).
        orientation: target end-effector orientation, quaternion [x, y, z, w]; None for a
            position-only task.
        max_speed: requested end-effector speed limit (m/s), capped by the configuration.

    """

    model_config = ConfigDict(frozen=True, extra="ignore", allow_inf_nan=False)

    id: Annotated[str, Strict(), Field(min_length=1, max_length=MAX_ID_LENGTH)] | None = None
    position: Annotated[list[_Number], Field(min_length=3, max_length=3)]
    orientation: Annotated[list[_Number], Field(min_length=4, max_length=4)] | None = None
    max_speed: Annotated[_Number, Field(gt=0.0)] | None = None


@dataclass(frozen=True, slots=True)
class Goal:
    """A validated goal, ready for the control loop.

    Attributes:
        id: the client's id, or a generated uuid4 hex string.
        position: target end-effector position (m, base frame), inside the workspace.
        orientation: unit quaternion [x, y, z, w] (normalised exactly), or None for a
            position-only task.
        max_speed: end-effector speed limit (m/s), > 0 and at most the configured maximum.

    """

    id: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float] | None
    max_speed: float


#: JSON names of the types json.loads returns, for messages.
_JSON_KINDS: dict[type, str] = {
    list: "array",
    str: "string",
    int: "number",
    float: "number",
    bool: "boolean",
    type(None): "null",
}


def _short_repr(value: Any, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _describe(err: ErrorDetails) -> str:
    """One ``field[index]: problem`` line for a pydantic error."""
    loc = ""
    for part in err["loc"]:
        loc += f"[{part}]" if isinstance(part, int) else ("." if loc else "") + str(part)
    kind = err["type"]
    ctx = err.get("ctx", {})
    got = _short_repr(err.get("input"))
    if kind == "missing":
        problem = "field required"
    elif kind == "finite_number":
        problem = "must be finite"
    elif kind in ("float_type", "float_parsing"):
        problem = f"must be a number (got {got})"
    elif kind == "greater_than":
        problem = f"must be greater than {ctx.get('gt')} (got {got})"
    elif kind == "string_type":
        problem = f"must be a string (got {got})"
    elif kind == "string_too_short":
        problem = "must not be empty"
    elif kind == "string_too_long":
        problem = f"must be at most {ctx.get('max_length')} characters"
    elif kind == "list_type":
        problem = f"must be a list of numbers (got {got})"
    elif kind in ("too_short", "too_long"):
        n = ctx.get("min_length") if kind == "too_short" else ctx.get("max_length")
        problem = f"must have {n} numbers, got {ctx.get('actual_length')}"
    else:
        problem = err["msg"][:1].lower() + err["msg"][1:]
    return f"{loc or '<goal>'}: {problem}"


def _decode(payload: bytes) -> dict[str, Any]:
    if not payload.strip():
        raise GoalError("not JSON: empty payload")
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise GoalError(f"not JSON: not UTF-8 ({exc.reason} at byte {exc.start})") from None
    try:
        # Python's json accepts the NaN/Infinity literals; they decode to floats that the model
        # then refuses as non-finite, so both spellings of "not a finite number" are refused.
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise GoalError(f"not JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except ValueError as exc:  # e.g. an integer literal longer than Python's digit limit
        raise GoalError(f"not JSON: {exc}") from None
    except RecursionError:
        raise GoalError("not JSON: nested too deeply") from None
    if not isinstance(data, dict):
        kind = _JSON_KINDS.get(type(data), type(data).__name__)
        raise GoalError(f"goal must be a JSON object, got {kind}")
    return data


def parse_goal(
    payload: bytes, workspace: Workspace, max_speed_cap: float, default_speed: float
) -> Goal:
    """Validate a goal request payload and turn it into a :class:`Goal`.

    Args:
        payload: the raw request payload (UTF-8 JSON object).
        workspace: where goal positions may lie.
        max_speed_cap: largest end-effector speed (m/s) a goal may get (``IkConfig.max_speed``);
            a larger requested ``max_speed`` is lowered to it.
        default_speed: speed (m/s) of a goal that gives none (``IkConfig.default_speed``), also
            capped by ``max_speed_cap``.

    Returns:
        The validated goal; its orientation (if any) is normalised to unit length.

    Raises:
        GoalError: the payload is not JSON, does not match the schema, holds non-finite numbers
            or a non-unit quaternion, or the position lies outside the workspace. The message
            names the field and what is wrong.

    """
    data = _decode(payload)
    try:
        req = GoalRequest.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        more = f" (and {len(errors) - 1} more problems)" if len(errors) > 1 else ""
        raise GoalError(_describe(errors[0]) + more) from None

    x, y, z = req.position
    position = (x, y, z)
    outside = workspace.contains(position)
    if outside is not None:
        raise GoalError(f"position: {outside}")

    orientation: tuple[float, float, float, float] | None = None
    if req.orientation is not None:
        norm = math.hypot(*req.orientation)
        if not abs(norm - 1.0) <= ORIENTATION_TOLERANCE:
            raise GoalError(
                f"orientation: not a unit quaternion (norm {norm:.6g}, "
                f"expected 1 within {ORIENTATION_TOLERANCE:g})"
            )
        qx, qy, qz, qw = (c / norm for c in req.orientation)
        orientation = (qx, qy, qz, qw)

    speed = default_speed if req.max_speed is None else req.max_speed
    return Goal(
        id=req.id if req.id is not None else uuid.uuid4().hex,
        position=position,
        orientation=orientation,
        max_speed=min(speed, max_speed_cap),
    )
