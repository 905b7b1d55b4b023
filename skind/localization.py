"""Skin readings to obstacle points in the base frame (algorithms.md §1, seed §3.2.3).

For sensor i on link j, ``⁰T_Si = ⁰T_j(q) · ʲT_Si`` and a reading d gives the point
``o_i = ⁰p_Si + d · ⁰R_Si ê`` with ê the sensor's beam axis (+z, the spec's "own z axis"; the
seed's Gazebo code used +x, defect #3). All sensors are handled in one batched numpy pass per
cycle: the distinct links' placements are gathered once, then every sensor's origin and beam
come from two ``einsum`` calls against precomputed link-frame vectors.

Each sensor is in one of three states (int8 codes):

* ``POINT`` (1): a reading in ``[min_range, max_range]`` that is fresh: a point.
* ``FREE`` (0): fresh, and no target within range (``0xFFFF``, or a distance past
  ``max_range``): free space up to the sensor's maximum range.
* ``UNKNOWN`` (-1): stale (older than ``stale_after``, or never received), faulted (``0xFFFE``)
  or closer than ``min_range``. Unknown is never free.

Points of ``POINT`` sensors go into the :class:`~skind.types.ObstacleCloud` unless they lie
below the floor height or the injected self filter says they are on the robot; such a sensor
stays ``POINT`` (its reading is valid), it just publishes nothing (``kept`` is False).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from hal.skin import DIST_FAULT, SkinSource
from skind.kinematics import Kinematics
from skind.skin_layout import ResolvedLayout, make_skin_source
from skind.types import ObstacleCloud

__all__ = [
    "FREE",
    "POINT",
    "UNKNOWN",
    "Localizer",
    "SelfFilter",
    "SkinPerception",
    "SphereSelfFilter",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

POINT: Final = 1
FREE: Final = 0
UNKNOWN: Final = -1

SelfFilter = Callable[[FloatArray], BoolArray]
"""``f(points (m, 3) base frame) -> (m,) bool``: True for the points to drop (on the robot)."""


class Localizer:
    """Batched sensor poses, per-sensor states and the filtered obstacle cloud.

    Args:
        layout: the resolved skin layout.
        kin: the kinematics (its frames must include every link of the layout).
        self_filter: drops points on the robot's own body (e.g. ``BodyModel.points_inside`` with
            a margin, or :class:`SphereSelfFilter`); None keeps them.
        floor_z: drop points with z below this (m, base frame); default the layout's, None
            disables floor removal.

    Attributes (valid after :meth:`update`, all preallocated, length n = sensors):
        state: ``int8 (n,)`` POINT / FREE / UNKNOWN.
        unknown_mask: ``bool (n,)`` state == UNKNOWN.
        n_unknown: count of unknown sensors.
        kept: ``bool (n,)`` the sensor's point went into the cloud.
        distances: ``(n,)`` reading (m) of each sensor (meaningful where state == POINT).
        origins: ``(n, 3)`` sensor origins (m, base frame).
        beams: ``(n, 3)`` beam directions (unit, base frame).
        points: ``(n, 3)`` ``origins + distances * beams`` for every sensor (only POINT rows
            are obstacle points).
        nearest: smallest distance (m) over the kept points, ``inf`` when none.

    """

    def __init__(
        self,
        layout: ResolvedLayout,
        kin: Kinematics,
        self_filter: SelfFilter | None = None,
        floor_z: float | str | None = "layout",
    ) -> None:
        n = layout.n_sensors
        self.n_sensors = n
        self.stale_after = layout.stale_after
        self.floor_z: float | None = layout.floor_z if floor_z == "layout" else (
            None if floor_z is None else float(floor_z)
        )
        self.self_filter = self_filter
        self.links = layout.links
        self._fids = [kin.frame_id(link) for link in layout.links]
        slot = {link: i for i, link in enumerate(layout.links)}
        self._slot = np.array([slot[link] for link in layout.sensor_link], dtype=np.intp)
        M = layout.sensor_mount
        p_local = M[:, :3, 3]
        a_local = np.einsum("nij,nj->ni", M[:, :3, :3], layout.sensor_axis)
        a_local /= np.linalg.norm(a_local, axis=1, keepdims=True)
        L = len(self._fids)
        # One matmul places every sensor: rows 0..n-1 hold [p, 1] and rows n..2n-1 hold [a, 0]
        # (origin and beam in the link frame, homogeneous) in the 4 columns of the sensor's link,
        # so V @ stack_j(⁰T_j[:3, :]ᵀ) = [origins; beams] in the base frame.
        self._V = np.zeros((2 * n, 4 * L))
        for i in range(n):
            c = 4 * int(self._slot[i])
            self._V[i, c : c + 3] = p_local[i]
            self._V[i, c + 3] = 1.0
            self._V[n + i, c : c + 3] = a_local[i]
        self._H = np.zeros((L, 4, 4))
        self._OB = np.zeros((2 * n, 3))
        self.origins = self._OB[:n]
        self.beams = self._OB[n:]
        # range limits in the wire's mm codes: a POINT needs min_mm <= code <= max_mm
        self._min_mm = np.ceil(layout.min_range * 1000.0 - 1e-6).astype(np.int64)
        self._max_mm = np.floor(layout.max_range * 1000.0 + 1e-6).astype(np.int64)
        self.points = np.zeros((n, 3))
        self.distances = np.zeros(n)
        self.state = np.full(n, UNKNOWN, dtype=np.int8)
        self.unknown_mask = np.ones(n, dtype=bool)
        self.kept = np.zeros(n, dtype=bool)
        self.n_unknown = n
        self.nearest = float("inf")
        self._age = np.zeros(n)
        self._fresh = np.zeros(n, dtype=bool)
        self._free = np.zeros(n, dtype=bool)
        self._tmp = np.zeros(n, dtype=bool)
        self._tmp2 = np.zeros(n, dtype=bool)

    def update_poses(self, kin: Kinematics) -> None:
        """Sensor origins and beams in the base frame from the current kinematics."""
        oMf = kin.data.oMf
        np.stack([oMf[f].homogeneous for f in self._fids], out=self._H)
        Mt = self._H[:, :3, :].transpose(0, 2, 1).reshape(-1, 3)
        np.matmul(self._V, Mt, out=self._OB)

    def update(
        self,
        kin: Kinematics,
        raw_mm: NDArray[np.uint16],
        t_rx: FloatArray,
        now: float,
        cloud: ObstacleCloud,
    ) -> None:
        """Localize every sensor and refill ``cloud``.

        Args:
            kin: kinematics already updated with this cycle's joints.
            raw_mm: ``uint16 (n,)`` distance codes (mm, 0xFFFF free, 0xFFFE fault).
            t_rx: ``(n,)`` receive times (s, loop clock), -inf when never received.
            now: the loop clock (s).
            cloud: filled in place (points in m, base frame; sensor ids = global indices;
                velocities zero; ``t`` = newest receive time among its points, else ``now``).

        """
        self.update_poses(kin)
        # states: fresh (age within stale_after; NaN is not), then by code
        np.subtract(now, t_rx, out=self._age)
        fresh = np.less_equal(self._age, self.stale_after, out=self._fresh)
        point = np.greater_equal(raw_mm, self._min_mm, out=self._tmp)
        point &= np.less_equal(raw_mm, self._max_mm, out=self._tmp2)
        point &= fresh
        free = np.greater(raw_mm, self._max_mm, out=self._free)  # FREE code or beyond range
        free &= np.not_equal(raw_mm, DIST_FAULT, out=self._tmp2)
        free &= fresh
        np.logical_or(point, free, out=self.unknown_mask)
        np.logical_not(self.unknown_mask, out=self.unknown_mask)
        np.subtract(point.view(np.int8), self.unknown_mask.view(np.int8), out=self.state)
        self.n_unknown = int(np.count_nonzero(self.unknown_mask))
        # points: origin + d * beam, published if POINT, finite, above the floor, not self
        np.multiply(raw_mm, 0.001, out=self.distances)
        np.multiply(self.beams, self.distances[:, None], out=self.points)
        self.points += self.origins
        np.copyto(self.kept, point)
        if not np.isfinite(self._H).all():  # NaN joints: nothing finite to publish
            self.kept[:] = False
        if self.floor_z is not None:
            self.kept &= np.greater_equal(self.points[:, 2], self.floor_z, out=self._tmp2)
        idx = np.flatnonzero(self.kept)
        if self.self_filter is not None and idx.size:
            drop = np.asarray(self.self_filter(self.points[idx]), dtype=bool)
            if drop.any():
                self.kept[idx[drop]] = False
                idx = idx[~drop]
        n = min(idx.size, cloud.capacity)
        idx = idx[:n]
        cloud.points[:n] = self.points[idx]
        cloud.velocities[:n] = 0.0
        cloud.sensor_ids[:n] = idx
        cloud.n = n
        if n:
            cloud.t = float(t_rx[idx].max())
            self.nearest = float(self.distances[idx].min())
        else:
            cloud.t = float(now)
            self.nearest = float("inf")

    def unknown_count_for(self, sensors: Sequence[int] | NDArray[np.integer] | range) -> int:
        """How many of the given global sensor indices are unknown."""
        sel = np.asarray(list(sensors) if isinstance(sensors, range) else sensors, dtype=np.intp)
        return int(np.count_nonzero(self.unknown_mask[sel]))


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
