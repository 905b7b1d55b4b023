"""The end-effector task every controller tracks, computed once per cycle by the caller."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hal.types import FloatArray


@dataclass
class TaskRef:
    """Desired end-effector twist for this cycle.

    Attributes:
        xdot: (6,) desired twist of the tool frame, base-frame axes: linear velocity of the tool
            origin (m/s) then angular velocity (rad/s).
        use_orientation: False for a position-only task: only ``xdot[:3]`` is tracked.

    """

    xdot: FloatArray = field(default_factory=lambda: np.zeros(6))
    use_orientation: bool = False
