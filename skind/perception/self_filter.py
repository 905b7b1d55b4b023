"""The skin's self filter: drop readings that hit the robot's own body (seed §3.2.3).

A beam that meets another part of the arm (the hand seeing the forearm) returns a point on the
robot's surface, inside the body model's capsules: such points are dropped. But a beam never
re-enters the link it is mounted on: it leaves that link's convex collision hull outward. The
capsules of the sensor's own link are larger than the hull (they contain it with a margin), so
near the sensor an obstacle can be inside an own-link capsule without touching the link: that
point is an obstacle closer than the control geometry, the most urgent reading there is, and
must reach the controller. The filter (:class:`CapsuleSelfFilter`, evaluated in the localizer's
compiled cycle) therefore ignores, per sensor, the capsules of its own link whose volume (plus
the margin) contains the sensor's origin: :func:`own_capsules`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from hal.types import BoolArray, FloatArray
from skind.config import BodyConfig
from skind.model.kinematics import Kinematics

if TYPE_CHECKING:
    from skind.model.body import BodyModel
    from skind.perception.layout import ResolvedLayout

__all__ = [
    "CapsuleSelfFilter",
    "SelfFilter",
    "SphereSelfFilter",
    "layout_self_filter",
    "own_capsules",
]

SelfFilter = Callable[[FloatArray], BoolArray]
"""``f(points (m, 3) base frame) -> (m,) bool``: True for the points to drop (on the robot).

``points`` is a view of a scratch buffer, valid during the call only."""


class CapsuleSelfFilter:
    """Self filter of a :class:`~skind.model.body.BodyModel`'s capsules grown by ``margin``.

    Calling it is ``body.points_inside(points, margin)``. A :class:`Localizer` given one
    evaluates the same test inside its compiled cycle, on the capsules' current ``center``,
    ``axis``, ``half_length`` and ``radius`` (so ``body.update`` must have run for the cycle,
    as for the call), without a Python call per cycle; the result is the same up to rounding
    for points on a capsule's surface (within about 1e-15 m).

    With ``own`` (:func:`own_capsules`), a reading of sensor i is not tested against the
    capsules k with ``own[i, k]``: the capsules of its own link that contain it.
    A beam leaves its own link's convex hull and never meets that link again, so a point
    inside such a capsule is an obstacle closer than the control geometry, not the robot.
    Only the localizer's compiled cycle knows each point's sensor; a plain call tests every
    capsule (use :meth:`drops` for the per-sensor test).

    Args:
        body: the body model (updated every cycle before the localizer).
        margin: added to every capsule radius (m).
        own: ``(n_sensors, n_capsules)`` capsules each sensor ignores; None: none.

    """

    def __init__(self, body: BodyModel, margin: float = 0.0, own: BoolArray | None = None) -> None:
        self.body = body
        self.margin = float(margin)
        if own is not None and (own.ndim != 2 or own.shape[1] != body.n):
            raise ValueError(f"own must be (n_sensors, {body.n}), got {own.shape}")
        self.own: BoolArray | None = (
            None if own is None else np.ascontiguousarray(own, dtype=np.bool_)
        )

    def __call__(self, points: FloatArray) -> BoolArray:
        """Return True for the points within ``margin`` of some capsule."""
        return self.body.points_inside(points, self.margin)

    def drops(self, points: FloatArray, sensors: NDArray[np.intp]) -> BoolArray:
        """The localizer's test: True for points within ``margin`` of a non-own capsule.

        ``sensors`` are the global indices of the sensors that measured ``points``.
        """
        if len(points) == 0:
            return np.zeros(0, dtype=bool)
        d = self.body.distances(points)  # (n_capsules, N), to the surfaces
        inside = d <= self.margin
        if self.own is not None:
            inside &= ~self.own[np.asarray(sensors, dtype=np.intp)].T
        out: BoolArray = np.asarray(inside.any(axis=0), dtype=bool)
        return out


class SphereSelfFilter:
    """Self filter of link-attached spheres (the seed's self-spheres, §3.2.3).

    Args:
        kin: the kinematics, updated every cycle before the filter is called.
        spheres: ``(link, centre (3,) m in the link frame, radius m)`` per sphere.
        margin: added to every radius (m).

    """

    def __init__(
        self,
        kin: Kinematics,
        spheres: Sequence[tuple[str, Sequence[float], float]],
        margin: float = 0.0,
    ) -> None:
        self.kin = kin
        self._fids = [kin.frame_id(s[0]) for s in spheres]
        self._c_local = np.array([s[1] for s in spheres], dtype=float).reshape(-1, 3)
        self._r2 = (np.array([s[2] for s in spheres], dtype=float) + margin) ** 2
        self._c = np.zeros_like(self._c_local)

    def centres(self) -> FloatArray:
        """Sphere centres (k, 3) in the base frame at the kinematics' current joints."""
        for k, fid in enumerate(self._fids):
            oMf = self.kin.data.oMf[fid]
            self._c[k] = oMf.rotation @ self._c_local[k] + oMf.translation
        return self._c

    def __call__(self, points: FloatArray) -> BoolArray:
        """Return True for the points inside any sphere."""
        c = self.centres()
        d2 = ((points[:, None, :] - c[None, :, :]) ** 2).sum(axis=2)
        out: BoolArray = (d2 <= self._r2[None, :]).any(axis=1)
        return out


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
