"""Goal schema: every malformed request is refused with a message naming what is wrong."""

import json
import math

import pytest

from skind.api.goals import Goal, parse_goal
from skind.config import Workspace
from skind.errors import GoalError

WS = Workspace()
CAP = 0.5
DEFAULT = 0.25
OK_POS = [0.4, 0.1, 0.5]


def parse(payload: bytes | str | dict[str, object]) -> Goal:
    if isinstance(payload, dict):
        payload = json.dumps(payload)
    if isinstance(payload, str):
        payload = payload.encode()
    return parse_goal(payload, WS, CAP, DEFAULT)


def refused(payload: bytes | str | dict[str, object]) -> str:
    with pytest.raises(GoalError) as info:
        parse(payload)
    return str(info.value)


def test_minimal_goal_gets_generated_id_and_default_speed() -> None:
    goal = parse({"position": OK_POS})
    assert goal.position == tuple(OK_POS)
    assert goal.orientation is None
    assert goal.max_speed == DEFAULT
    assert len(goal.id) == 32 and int(goal.id, 16) >= 0
    assert parse({"position": OK_POS}).id != goal.id


def test_full_goal_keeps_id_and_normalises_orientation_exactly() -> None:
    q = [0.0, 0.0, 0.0, 1.0005]
    goal = parse({"id": "g1", "position": OK_POS, "orientation": q, "max_speed": 0.1})
    assert goal.id == "g1"
    assert goal.max_speed == 0.1
    assert goal.orientation == (0.0, 0.0, 0.0, 1.0)
    s = 0.5 * (1 + 4e-4)
    goal = parse({"position": OK_POS, "orientation": [s, s, s, s]})
    assert goal.orientation is not None
    assert math.isclose(math.hypot(*goal.orientation), 1.0, rel_tol=0, abs_tol=1e-15)


def test_integers_are_numbers() -> None:
    assert parse({"position": [0, 0.3, 1]}).position == (0.0, 0.3, 1.0)


def test_max_speed_is_capped_by_configuration() -> None:
    assert parse({"position": OK_POS, "max_speed": 3.0}).max_speed == CAP
    assert parse_goal(json.dumps({"position": OK_POS}).encode(), WS, 0.1, 0.25).max_speed == 0.1


def test_unknown_fields_are_ignored() -> None:
    goal = parse({"position": OK_POS, "frame": "base", "priority": 3, "extra": {"a": [1]}})
    assert goal.position == tuple(OK_POS)


def test_goal_is_frozen() -> None:
    goal = parse({"position": OK_POS})
    with pytest.raises(AttributeError):
        goal.id = "other"  # type: ignore[misc]


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        (b"", "not JSON: empty payload"),
        (b"   ", "not JSON: empty payload"),
        (b"{position: [1, 2, 3]}", "not JSON: Expecting property name enclosed in double quotes"),
        (b'{"position": [0.4, 0.1, 0.5]', "not JSON: Expecting ',' delimiter"),
        (b"\xff\xfe", "not JSON: not UTF-8"),
        (b"[0.4, 0.1, 0.5]", "goal must be a JSON object, got array"),
        (b'"hello"', "goal must be a JSON object, got string"),
        (b"null", "goal must be a JSON object, got null"),
        (b"3.5", "goal must be a JSON object, got number"),
        (b'{"position": [0.4, 0.1, 0.5]}'.decode().encode("utf-16"), "not JSON: not UTF-8"),
    ],
)
def test_not_json_or_not_an_object(payload: bytes, message: str) -> None:
    assert refused(payload).startswith(message)


def test_missing_position() -> None:
    assert refused({}) == "position: field required"
    assert refused({"id": "a", "orientation": [0, 0, 0, 1]}) == "position: field required"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"position": [0.4, NaN, 0.5]}', "position[1]: must be finite"),
        ('{"position": [Infinity, 0.1, 0.5]}', "position[0]: must be finite"),
        ('{"position": [0.4, 0.1, -Infinity]}', "position[2]: must be finite"),
        ('{"position": [0.4, 0.1, 1e400]}', "position[2]: must be finite"),
        (
            '{"position": [0.4, 0.1, 0.5], "orientation": [0, 0, NaN, 1]}',
            "orientation[2]: must be finite",
        ),
        ('{"position": [0.4, 0.1, 0.5], "max_speed": NaN}', "max_speed: must be finite"),
        ('{"position": [0.4, 0.1, 0.5], "max_speed": Infinity}', "max_speed: must be finite"),
    ],
)
def test_non_finite_numbers_refused_including_nan_literals(text: str, message: str) -> None:
    # JSON has no NaN, but Python's json accepts the NaN/Infinity literals: both are refused.
    assert refused(text) == message


def test_non_finite_from_python_objects() -> None:
    # json.dumps writes NaN literals by default; the parser must still refuse them.
    assert refused({"position": [0.4, float("nan"), 0.5]}) == "position[1]: must be finite"


@pytest.mark.parametrize(
    ("orientation", "norm"),
    [
        ([0, 0, 0, 1.3], "1.3"),
        ([0, 0, 0, 0], "0"),
        ([1, 1, 1, 1], "2"),
        ([0, 0, 0, 1.002], "1.002"),
    ],
)
def test_non_unit_quaternion(orientation: list[float], norm: str) -> None:
    msg = refused({"position": OK_POS, "orientation": orientation})
    assert msg.startswith(f"orientation: not a unit quaternion (norm {norm}")


def test_outside_workspace_names_axis_and_box() -> None:
    msg = refused({"position": [2.0, 0.0, 0.5]})
    assert msg == "position: x = 2.000 m is outside the workspace box [-0.9, 0.9]"
    assert refused({"position": [0.4, 0.0, 0.0]}).startswith("position: z = 0.000 m is outside")


def test_outside_reach_shell() -> None:
    msg = refused({"position": [0.05, 0.0, 0.333]})
    assert msg.startswith("position: distance 0.050 m from the shoulder is outside the reach shell")


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"position": "0.4 0.1 0.5"}, "position: must be a list of numbers (got '0.4 0.1 0.5')"),
        ({"position": None}, "position: must be a list of numbers (got None)"),
        ({"position": {"x": 1}}, "position: must be a list of numbers"),
        ({"position": [0.4, 0.1]}, "position: must have 3 numbers, got 2"),
        ({"position": [0.4, 0.1, 0.5, 1.0]}, "position: must have 3 numbers, got 4"),
        ({"position": [0.4, "0.1", 0.5]}, "position[1]: must be a number (got '0.1')"),
        ({"position": [0.4, True, 0.5]}, "position[1]: must be a number (got True)"),
        ({"position": [0.4, None, 0.5]}, "position[1]: must be a number (got None)"),
        ({"position": OK_POS, "orientation": [0, 0, 1]}, "orientation: must have 4 numbers, got 3"),
        ({"position": OK_POS, "orientation": "identity"}, "orientation: must be a list of numbers"),
        ({"position": OK_POS, "id": 7}, "id: must be a string (got 7)"),
        ({"position": OK_POS, "id": ""}, "id: must not be empty"),
        ({"position": OK_POS, "id": "x" * 300}, "id: must be at most 256 characters"),
        ({"position": OK_POS, "max_speed": "fast"}, "max_speed: must be a number (got 'fast')"),
        ({"position": OK_POS, "max_speed": 0}, "max_speed: must be greater than 0.0 (got 0)"),
        ({"position": OK_POS, "max_speed": -0.1}, "max_speed: must be greater than 0.0 (got -0.1)"),
    ],
)
def test_wrong_types_and_shapes(doc: dict[str, object], message: str) -> None:
    assert refused(doc).startswith(message)


def test_several_problems_reports_the_first_and_counts_the_rest() -> None:
    msg = refused({"position": [0.4, "a", "b"]})
    assert msg == "position[1]: must be a number (got 'a') (and 1 more problems)"


def test_optional_fields_may_be_null() -> None:
    goal = parse({"id": None, "position": OK_POS, "orientation": None, "max_speed": None})
    assert goal.orientation is None and goal.max_speed == DEFAULT
