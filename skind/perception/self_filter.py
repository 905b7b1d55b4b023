"""The skin's self filter: drop readings that hit the robot's own body (seed §3.2.3).

A beam that meets another part of the arm (the hand seeing the forearm) returns a point on the
robot's surface, inside the body model's capsules: such points are dropped. But a beam never
re-enters the link it is mounted on: it leaves that link's convex collision hull outward. The
capsules of the sensor's own link are larger than the hull (they contain it with a margin), so
near the sensor an obstacle can be inside an own-link capsule without touching the link: that
point is an obstacle closer than the control geometry, the most urgent reading there is, and
must reach the controller. The filter (:class:`skind.perception.localizer.CapsuleSelfFilter`,
evaluated
in the localizer's compiled cycle) therefore ignores, per sensor, the capsules of its own link
whose volume (plus the margin) contains the sensor's origin: :func:`own_capsules`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from hal.types import BoolArray, FloatArray
from skind.config import BodyConfig
from skind.perception.localizer import CapsuleSelfFilter

if TYPE_CHECKING:
    from skind.model.body import BodyModel
    from skind.perception.layout import ResolvedLayout

__all__ = ["layout_self_filter", "own_capsules"]


def own_capsules(
    body: BodyConfig, sensor_link: Sequence[str], sensor_origin: FloatArray, margin: float
) -> BoolArray:
    """``(n_sensors, n_capsules)``: capsule c is on sensor i's link and contains its origin.

    Args:
        body: the capsules (segment ends in their link's frame, m).
        sensor_link: each sensor's link.
        sensor_origin: ``(n, 3)`` sensor origins (m) in their link's frame.
        margin: added to every radius (m), as the filter does.

    """
    n, k = len(sensor_link), len(body.capsules)
    out = np.zeros((n, k), dtype=bool)
    for c, cap in enumerate(body.capsules):
        rows = [i for i in range(n) if sensor_link[i] == cap.link]
        if not rows:
            continue
        a, b = np.asarray(cap.a, dtype=float), np.asarray(cap.b, dtype=float)
        ab = b - a
        L2 = float(ab @ ab)
        p = sensor_origin[rows]
        s = np.clip((p - a) @ ab / L2, 0.0, 1.0) if L2 > 0.0 else np.zeros(len(rows))
        dist = np.linalg.norm(p - (a + s[:, None] * ab), axis=1)
        out[rows, c] = dist <= cap.radius + margin
    return out


def layout_self_filter(
    body: BodyModel, cfg: BodyConfig, layout: ResolvedLayout
) -> CapsuleSelfFilter:
    """The daemon's self filter for ``layout``.

    ``body``'s capsules grown by ``cfg.self_filter_margin`` (m); each sensor ignores the
    capsules of its own link that contain it (:func:`own_capsules`).
    """
    margin = cfg.self_filter_margin
    own = own_capsules(cfg, layout.sensor_link, layout.sensor_mount[:, :3, 3], margin)
    return CapsuleSelfFilter(body, margin, own=own)
