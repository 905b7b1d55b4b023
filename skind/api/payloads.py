"""The JSON payloads of the Zenoh API: state, points, and the replies' documents.

The bytes are the spec's (``shared/spec/zenoh-api.md``): compact separators for state and
points, ``allow_nan=False`` everywhere.

Non-finite numbers. JSON has no NaN. A non-finite ``min_distance`` is published as ``null``
(the spec allows null, meaning nothing is perceived). Any other non-finite field makes the whole
state sample invalid (:func:`state_payload` raises; the server counts and skips it). Non-finite
obstacle points are left out of ``points``.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "PointsSnapshot",
    "StateSnapshot",
    "json_bytes",
    "jsonable",
    "points_payload",
    "snapshot",
    "state_payload",
]

#: a state sample as the loop hands it over (the fields of ``offer_state``, in order).
StateSnapshot = tuple[Any, ...]
#: a points sample: loop time (s), points (n, 3; m, base frame), sensor ids (n,).
PointsSnapshot = tuple[float, NDArray[np.float64], NDArray[np.int64]]


def snapshot(values: Any) -> Any:
    """Snapshot a vector: arrays are copied, tuples kept, other sequences made tuples."""
    if isinstance(values, np.ndarray):
        return values.copy()
    if isinstance(values, tuple):
        return values
    return tuple(values)


def _floats(values: Any, n: int, name: str) -> list[float]:
    out: list[float] = (
        np.asarray(values, dtype=np.float64).tolist()
        if isinstance(values, np.ndarray)
        else [float(v) for v in values]
    )
    if len(out) != n:
        raise ValueError(f"{name}: expected {n} values, got {len(out)}")
    return out


def state_payload(snap: StateSnapshot) -> bytes:
    """Serialise a snapshot taken by :meth:`ZenohInterface.offer_state` to the state JSON.

    Raises:
        ValueError: a field other than ``min_distance`` is not finite, or a vector has the
            wrong length.

    """
    t, seq, mode, q, dq, ee_position, ee_orientation, goal_id, min_distance, stale, fault = snap[
        :11
    ]
    stop_cause = snap[11] if len(snap) > 11 else None
    if min_distance is not None:
        min_distance = float(min_distance)
        if not math.isfinite(min_distance):
            min_distance = None
    doc = {
        "t": float(t),
        "seq": int(seq),
        "mode": mode if isinstance(mode, str) else str(mode),
        "q": _floats(q, 7, "q"),
        "dq": _floats(dq, 7, "dq"),
        "ee_position": _floats(ee_position, 3, "ee_position"),
        "ee_orientation": _floats(ee_orientation, 4, "ee_orientation"),
        "goal_id": goal_id if goal_id is None or isinstance(goal_id, str) else str(goal_id),
        "min_distance": min_distance,
        "stale_sensors": int(stale),
        "fault": fault if fault is None or isinstance(fault, str) else str(fault),
        "stop_cause": stop_cause if stop_cause is None else str(stop_cause),
    }
    try:
        return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode()
    except ValueError:
        bad = [k for k, v in doc.items() if not _all_finite(v)]
        raise ValueError(f"non-finite value in {', '.join(bad)}") from None


def _all_finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list):
        return all(_all_finite(v) for v in value)
    return True


def points_payload(snap: PointsSnapshot) -> tuple[bytes, int]:
    """Serialise a points snapshot; return the JSON and how many non-finite rows were left out.

    Raises:
        ValueError: the arrays do not have the shapes (n, 3) and (n,), or ``t`` is not finite.

    """
    t, points, sensor_ids = snap
    if points.ndim != 2 or points.shape[1] != 3 or sensor_ids.shape != (points.shape[0],):
        raise ValueError(
            f"points must be (n, 3) with sensor_ids (n,), got {points.shape} and {sensor_ids.shape}"
        )
    if not math.isfinite(t):
        raise ValueError(f"t = {t} is not finite")
    finite = np.isfinite(points).all(axis=1)
    n_bad = int(points.shape[0] - np.count_nonzero(finite))
    if n_bad:
        points, sensor_ids = points[finite], sensor_ids[finite]
    doc = {"t": float(t), "points": points.tolist(), "sensor_ids": sensor_ids.tolist()}
    return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode(), n_bad


def jsonable(value: Any) -> Any:
    """``value`` made JSON-safe: numpy to Python, non-finite floats to None, unknowns to str."""
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray | np.generic):
        return jsonable(value.tolist())
    return str(value)


def json_bytes(doc: dict[str, Any]) -> bytes:
    """``doc`` made JSON-safe (:func:`jsonable`) and encoded: the replies and diagnostics."""
    return json.dumps(jsonable(doc), allow_nan=False).encode()
