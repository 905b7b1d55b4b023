"""Plain data passed between the stages of one cycle (preallocated, filled in place)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hal.types import FloatArray, IntArray


@dataclass
class ObstacleCloud:
    """Perceived obstacle points in the base frame, after self and floor filtering.

    Only the first ``n`` rows are valid. ``velocities`` (m/s) are zero where not estimated.

    Attributes:
        points: (capacity, 3) positions (m), base frame.
        velocities: (capacity, 3) estimated point velocities (m/s), base frame.
        sensor_ids: (capacity,) global index of the sensor that saw each point.
        n: number of valid rows.
        t: time (s, loop clock) of the newest reading that went into the cloud.
    """

    capacity: int
    points: FloatArray = field(init=False)
    velocities: FloatArray = field(init=False)
    sensor_ids: IntArray = field(init=False)
    n: int = 0
    t: float = 0.0

    def __post_init__(self) -> None:
        self.points = np.zeros((self.capacity, 3))
        self.velocities = np.zeros((self.capacity, 3))
        self.sensor_ids = np.zeros(self.capacity, dtype=np.int64)

    def clear(self) -> None:
        """Forget every point."""
        self.n = 0

    def set_points(self, points: FloatArray, velocities: FloatArray | None = None) -> None:
        """Replace the cloud with ``points`` (m, 3 columns); for tests and scripted obstacles."""
        n = min(len(points), self.capacity)
        self.points[:n] = points[:n]
        if velocities is None:
            self.velocities[:n] = 0.0
        else:
            self.velocities[:n] = velocities[:n]
        self.sensor_ids[:n] = np.arange(n)
        self.n = n

    @property
    def valid_points(self) -> FloatArray:
        """View of the valid points (n, 3)."""
        return self.points[: self.n]
