"""Section ``[workspace]``: where goals may lie (m, base frame)."""

from __future__ import annotations

import math

from pydantic import Field

from skind.config.base import Model, Vec3


class Workspace(Model):
    """Where goals may lie: an axis-aligned box and a reach shell around the shoulder (m)."""

    box_min: Vec3 = (-0.9, -0.9, 0.02)
    box_max: Vec3 = (0.9, 0.9, 1.2)
    #: centre of the reach shell (the Panda's shoulder, joint 2's axis height).
    shoulder: Vec3 = (0.0, 0.0, 0.333)
    min_reach: float = Field(default=0.20, ge=0.0)
    max_reach: float = Field(default=0.85, gt=0.0)

    def contains(self, p: Vec3 | list[float]) -> str | None:
        """Return None if ``p`` lies in the workspace, else the reason it does not."""
        for i, axis in enumerate("xyz"):
            if not self.box_min[i] <= p[i] <= self.box_max[i]:
                return (
                    f"{axis} = {p[i]:.3f} m is outside the workspace box "
                    f"[{self.box_min[i]}, {self.box_max[i]}]"
                )
        r = math.dist(p, self.shoulder)
        if not self.min_reach <= r <= self.max_reach:
            return (
                f"distance {r:.3f} m from the shoulder is outside the reach shell "
                f"[{self.min_reach}, {self.max_reach}]"
            )
        return None
