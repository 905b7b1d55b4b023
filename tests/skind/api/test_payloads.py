"""The API's payload bytes, exactly (the spec's field order, separators and nulls)."""

from __future__ import annotations

import numpy as np

from skind.api.payloads import json_bytes, points_payload, snapshot, state_payload
from skind.runtime.ports import Mode


def test_state_bytes_are_the_specs_and_a_mode_enum_publishes_its_value() -> None:
    snap = (
        1.25, 42, Mode.MOVING, np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]), (0.0,) * 7,
        np.array([0.4, 0.1, 0.5]), (0.0, 0.0, 0.0, 1.0), "g-1", float("inf"), 3, None, None,
    )  # fmt: skip
    assert state_payload(snap) == (
        b'{"t":1.25,"seq":42,"mode":"moving","q":[0.0,0.1,0.2,0.3,0.4,0.5,0.6],'
        b'"dq":[0.0,0.0,0.0,0.0,0.0,0.0,0.0],"ee_position":[0.4,0.1,0.5],'
        b'"ee_orientation":[0.0,0.0,0.0,1.0],"goal_id":"g-1","min_distance":null,'
        b'"stale_sensors":3,"fault":null,"stop_cause":null}'
    )
    assert state_payload((*snap[:2], "moving", *snap[3:])) == state_payload(snap)


def test_points_bytes_leave_non_finite_rows_out() -> None:
    pts = np.array([[0.1, 0.2, 0.3], [np.nan, 0.0, 0.0], [1e-3, -2.0, 0.25]])
    payload, n_bad = points_payload((2.5, pts, np.array([4, 5, 6])))
    assert payload == b'{"t":2.5,"points":[[0.1,0.2,0.3],[0.001,-2.0,0.25]],"sensor_ids":[4,6]}'
    assert n_bad == 1


def test_reply_documents_are_json_safe() -> None:
    doc = {"mode": Mode.FAULT, "x": np.float64(1.5), "y": float("nan"), "z": [np.int64(3)]}
    assert json_bytes(doc) == b'{"mode": "fault", "x": 1.5, "y": null, "z": [3]}'


def test_snapshots_copy_arrays_and_keep_tuples() -> None:
    live = np.zeros(3)
    snap = snapshot(live)
    live[0] = 1.0
    assert snap[0] == 0.0
    t = (1.0, 2.0)
    assert snapshot(t) is t
    assert snapshot([1.0, 2.0]) == (1.0, 2.0)
