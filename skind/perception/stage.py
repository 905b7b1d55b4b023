"""The perception stage of the loop: skin source -> localizer -> obstacle cloud."""

from __future__ import annotations

from typing import Any

from hal.skin import SkinSource
from skind.model.kinematics import Kinematics
from skind.perception.layout import ResolvedLayout
from skind.perception.localizer import Localizer
from skind.perception.self_filter import SelfFilter
from skind.perception.source import make_skin_source
from skind.types import ObstacleCloud

__all__ = ["SkinPerception"]


class SkinPerception:
    """The daemon's perception stage: skin source -> localizer -> obstacle cloud.

    Matches the daemon's seam ``perception.update(t, kin)``, ``perception.n_unknown``,
    ``perception.diagnostics()`` and ``perception.close()``.

    Args:
        source: the skin source (opened by :meth:`open`).
        localizer: the localizer for the same layout.
        cloud: the cloud filled every cycle.

    """

    def __init__(self, source: SkinSource, localizer: Localizer, cloud: ObstacleCloud) -> None:
        self.source = source
        self.localizer = localizer
        self.cloud = cloud
        self.t = float("-inf")

    @classmethod
    def from_layout(
        cls,
        layout: ResolvedLayout,
        kin: Kinematics,
        cloud: ObstacleCloud,
        self_filter: SelfFilter | None = None,
        **source_kwargs: Any,
    ) -> SkinPerception:
        """Build the source (not opened) and the localizer of ``layout``."""
        source = make_skin_source(layout, **source_kwargs)
        return cls(source, Localizer(layout, kin, self_filter), cloud)

    def open(self) -> None:
        """Open the skin buses (HardwareInitError naming the bus if one cannot be opened)."""
        self.source.open()

    def update(self, t: float, kin: Kinematics) -> None:
        """Receive what arrived (stamped ``t``, s, loop clock), then localize into the cloud."""
        self.t = t
        src = self.source
        src.poll(t)
        self.localizer.update(kin, src.raw_mm, src.t_rx, t, self.cloud)

    @property
    def n_unknown(self) -> int:
        """Sensors whose reading is unknown (stale, faulted, never received, too close)."""
        return self.localizer.n_unknown

    @property
    def stale_sensors(self) -> int:
        """Sensors whose reading is older than ``stale_after`` or was never received."""
        return self.source.n_stale

    def diagnostics(self) -> dict[str, Any]:
        """Driver counters (summed and per bus), unknown/stale counts, points, bus health."""
        src = self.source
        return {
            "counters": src.counters().as_dict(),
            "buses": src.bus_counters(),
            "unknown_sensors": self.localizer.n_unknown,
            "stale_sensors": src.n_stale,
            "points": self.cloud.n,
            "quiet_buses": src.quiet_buses(self.t),
            "bus_errors": src.bus_errors(),
            "poll_errors": src.poll_errors,
        }

    def close(self) -> None:
        """Close the skin buses; safe to call twice."""
        self.source.close()
