"""Skin readings to obstacle points in the base frame (algorithms.md §1, seed §3.2.3).

For sensor i on link j, ``⁰T_Si = ⁰T_j(q) · ʲT_Si`` and a reading d gives the point
``o_i = ⁰p_Si + d · ⁰R_Si ê`` with ê the sensor's beam axis (+z, the spec's "own z axis"; the
seed's Gazebo code used +x, defect #3).

**Incremental, measurement-time localization.** A reading describes where an obstacle was,
in the world, when it was measured. The localizer therefore places a reading once, through
the sensor's pose of the cycle in which the reading is first seen (normally the cycle that
received it, ``t_rx == now``), stores that base-frame point and keeps it unchanged until the
sensor's next reading. It does **not** re-project stored readings through the current pose
each cycle: that would carry every old point along with the arm (a point measured 15 ms ago
on a moving link would move with the link although the obstacle did not). Per cycle, only the
sensors whose reading changed since the last update (about 8 of 162 in steady state, i.e. the
2-3 PROX frames received) are placed: row by row in plain floats when they are few (the link's
transform read once per run of sensors on one link), with one small matmul per run when many
(the first update, :meth:`Localizer.update_poses`). Everything else per cycle is a few
whole-array operations: freshness, the three states and the cloud rebuilt from the stored
points.

Each sensor is in one of three states (int8 codes):

* ``POINT`` (1): a reading in ``[min_range, max_range]`` that is fresh: a point.
* ``FREE`` (0): fresh, and no target within range (``0xFFFF``, or a distance past
  ``max_range``): free space up to the sensor's maximum range.
* ``UNKNOWN`` (-1): stale (older than ``stale_after``, or never received), faulted (``0xFFFE``)
  or closer than ``min_range``. Unknown is never free.

Points of ``POINT`` sensors go into the :class:`~skind.types.ObstacleCloud` unless they lie
below the floor height or the injected self filter says they are on the robot; such a sensor
stays ``POINT`` (its reading is valid), it just publishes nothing (``kept`` is False).

**The self filter runs at measurement time only**, on the points placed in that cycle, with
the kinematics of that cycle. A point that is outside the robot's body when it is measured is
an external obstacle (or noise) at that time. If the arm later moves onto a stored point (it
is then inside the current body), the arm has moved to where an obstacle was: that is contact
(or imminent contact) with a real object, and the point must stay visible to the controller,
never be silently filtered away. It is replaced by the sensor's next reading within one PROX
period (20 ms) anyway, and dropped once it is stale. The floor filter is static and is also
evaluated once per reading.

A reading that arrives while the kinematics are not finite (NaN joints) has no
measurement-time pose, hence no point: it is never published (not even once the joints are
finite again, which would place it at a later pose); the sensor stays ``POINT`` (its reading
is valid) and publishes again with its next reading.
"""

from __future__ import annotations

import math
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

_N_CODES: Final = 0x10000
_SCALAR_MAX: Final = 24  # up to this many new readings per cycle, place them one by one

SelfFilter = Callable[[FloatArray], BoolArray]
"""``f(points (m, 3) base frame) -> (m,) bool``: True for the points to drop (on the robot)."""


#: approach speeds (m/s) outside (-VELOCITY_MAX, -VELOCITY_DEADBAND) are taken as 0: above the
#: maximum the beam jumped to another object, under the deadband it is range noise
VELOCITY_MAX = 2.0
VELOCITY_DEADBAND = 0.03
#: weight of the newest difference in the smoothed approach speed
VELOCITY_ALPHA = 0.5


class Localizer:
    """Measurement-time sensor poses and points, per-sensor states and the obstacle cloud.

    See the module docstring for the semantics: a reading is placed once, with the pose of
    the cycle it is first seen in, and its point is kept in the base frame until the sensor's
    next reading; the self and floor filters run once per reading.

    Args:
        layout: the resolved skin layout.
        kin: the kinematics (its frames must include every link of the layout).
        self_filter: drops points on the robot's own body (e.g. ``BodyModel.points_inside`` with
            a margin, or :class:`SphereSelfFilter`); evaluated only on the points placed in a
            cycle, with that cycle's kinematics; None keeps them.
        floor_z: drop points with z below this (m, base frame); default the layout's, None
            disables floor removal.

    Attributes (valid after :meth:`update`, all preallocated, length n = sensors):
        state: ``int8 (n,)`` POINT / FREE / UNKNOWN.
        unknown_mask: ``bool (n,)`` state == UNKNOWN.
        n_unknown: count of unknown sensors.
        kept: ``bool (n,)`` the sensor's point went into the cloud.
        distances: ``(n,)`` reading (m) of each sensor (meaningful where state == POINT).
        origins: ``(n, 3)`` sensor origins (m, base frame) at the pose each sensor was last
            placed with: the cycle its current reading was first seen in (or the last
            :meth:`update_poses` call, which re-places every sensor and its reading).
        beams: ``(n, 3)`` beam directions (unit, base frame), placed like ``origins``.
        points: ``(n, 3)`` ``origin + distance * beam`` of each sensor's current reading, at
            its measurement-time pose (only POINT rows are obstacle points; NaN rows were
            placed with non-finite kinematics).
        t_placed: ``(n,)`` receive time (s) of the reading each row of ``points`` belongs to
            (NaN before the first update).
        n_placed: sensors placed by the last :meth:`update`.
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
        self.floor_z: float | None = (
            layout.floor_z if floor_z == "layout" else (None if floor_z is None else float(floor_z))
        )
        self.self_filter = self_filter
        self.links = layout.links
        self._fids = [kin.frame_id(link) for link in layout.links]
        slot = {link: i for i, link in enumerate(layout.links)}
        self._slot = np.array([slot[link] for link in layout.sensor_link], dtype=np.intp)
        self._slot_list: list[int] = self._slot.tolist()
        M = layout.sensor_mount
        a_local = np.einsum("nij,nj->ni", M[:, :3, :3], layout.sensor_axis)
        a_local /= np.linalg.norm(a_local, axis=1, keepdims=True)
        # Per sensor, origin and beam in its link frame as homogeneous rows 2i = [p, 1] and
        # 2i+1 = [a, 0]: a run a..b-1 of sensors on one link j is placed by one small matmul,
        # L[2a:2b] @ (⁰T_j[:3, :])ᵀ -> rows 2i = origin, 2i+1 = beam (base frame).
        self._L = np.zeros((2 * n, 4))
        self._L[0::2, :3] = M[:, :3, 3]
        self._L[0::2, 3] = 1.0
        self._L[1::2, :3] = a_local
        self._OB = np.zeros((2 * n, 3))
        self.origins = self._OB[0::2]
        self.beams = self._OB[1::2]
        # end (exclusive) of the block of consecutive sensors on the same link as sensor i
        block_end = [n] * n
        for i in range(n - 2, -1, -1):
            same = self._slot_list[i + 1] == self._slot_list[i]
            block_end[i] = block_end[i + 1] if same else i + 1
        self._block_end = block_end
        # range limits in the wire's mm codes: a POINT needs min_mm <= code <= max_mm (codes
        # above 0xFFFD are FREE/FAULT, so max_mm is clipped there)
        self._min_mm = np.clip(np.ceil(layout.min_range * 1000.0 - 1e-6), 0, 0xFFFD).astype(
            np.uint16
        )
        self._max_mm = np.clip(np.floor(layout.max_range * 1000.0 + 1e-6), 0, 0xFFFD).astype(
            np.uint16
        )
        # the code -> state-if-fresh table when every sensor has the same limits (the usual
        # layout), else the state is classified per sensor with the limit arrays
        self._lut: NDArray[np.int8] | None = None
        if (
            n
            and np.all(self._min_mm == self._min_mm[0])
            and np.all(self._max_mm == self._max_mm[0])
        ):
            lo, hi = int(self._min_mm[0]), int(self._max_mm[0])
            lut = np.full(_N_CODES, FREE, dtype=np.int8)
            lut[:lo] = UNKNOWN
            lut[lo : hi + 1] = POINT
            lut[DIST_FAULT] = UNKNOWN
            self._lut = lut
        self.points = np.zeros((n, 3))
        self.distances = np.zeros(n)
        self._d_col = self.distances[:, None]
        self._p_z = self.points[:, 2]
        self.state = np.full(n, UNKNOWN, dtype=np.int8)
        self.unknown_mask = np.ones(n, dtype=bool)
        self.kept = np.zeros(n, dtype=bool)
        self.n_unknown = n
        self._n_kept = 0
        self.t_placed = np.full(n, np.nan)
        self.n_placed = 0
        self._raw_placed = np.zeros(n, dtype=np.uint16)
        self._code = np.full(n, UNKNOWN, dtype=np.int8)  # the state if fresh, by code alone
        self._not_self = np.ones(n, dtype=bool)
        self._pub = np.zeros(n, dtype=bool)  # the point is publishable while fresh
        self._age = np.zeros(n)
        self._fresh = np.zeros(n, dtype=bool)
        self._changed = np.zeros(n, dtype=bool)
        self._tmp = np.zeros(n, dtype=bool)
        self._all = np.arange(n, dtype=np.intp)
        # the scalar path (few new readings): plain floats and flat memoryviews, whose item
        # stores cost tens of ns, where every numpy call costs microseconds once the rest of
        # the cycle (QP, pinocchio, bullet) has evicted numpy's code from the caches
        self._p_list: list[tuple[float, float, float]] = [
            (float(x), float(y), float(z)) for x, y, z in M[:, :3, 3]
        ]
        self._a_list: list[tuple[float, float, float]] = [
            (float(x), float(y), float(z)) for x, y, z in a_local
        ]
        self._lut_list: list[int] | None = None if self._lut is None else self._lut.tolist()
        self._lim_list: list[tuple[int, int]] = list(
            zip(self._min_mm.tolist(), self._max_mm.tolist(), strict=True)
        )
        self._mv_ob = self._OB.reshape(-1).data  # (views of the same, C-contiguous buffers)
        self._mv_pts = self.points.reshape(-1).data
        self._mv_d = self.distances.data
        self._mv_code = self._code.data
        self._mv_pub = self._pub.data
        self._mv_ns = self._not_self.data
        #: approach velocity (m/s, base frame) of each stored point, along its beam: the change
        #: of the world point between two consecutive readings of the same sensor, projected on
        #: the beam (so the sensor's own motion cancels), smoothed, approach only (receding is
        #: taken as 0: never loosen a constraint on noise); 0 for a first reading or a jump.
        self.velocities = np.zeros((n, 3))
        self._vr: list[float] = [0.0] * n
        self._mv_vel = self.velocities.reshape(-1).data
        #: obstacle memory (s): a sensor's last published point stays in the cloud this long
        #: after its reading, even once the sensor has turned away (it reads free) or its data
        #: went stale: a target that left a beam's view because the arm moved is not gone.
        #: 0 disables it. Remembered points carry no velocity.
        self.memory_s = 0.0
        self.mem_points = np.zeros((n, 3))
        self.mem_t = np.full(n, -np.inf)
        self._mem_mask = np.zeros(n, dtype=bool)
        #: readings further apart than this (s) are not differenced (a gap, not a stream)
        self.velocity_dt_max = 2.5 / max(layout.rates.prox_rate_hz, 1e-9)

    # -- placement ---------------------------------------------------------------------------
    def _runs(self, idx: list[int]) -> list[tuple[int, int]]:
        """Split sorted sensor indices into maximal runs of consecutive sensors on one link."""
        runs: list[tuple[int, int]] = []
        end = self._block_end
        j, m = 0, len(idx)
        while j < m:
            a = idx[j]
            b = a + 1
            j += 1
            stop = end[a]
            while j < m and idx[j] == b and b < stop:
                b += 1
                j += 1
            runs.append((a, b))
        return runs

    def update_poses(self, kin: Kinematics) -> None:
        """Place every sensor, and re-place its current reading, at the current kinematics.

        Not part of the cycle (which places only new readings): for tests and tools that want
        every sensor's pose now. Points move to the current pose, as if every current reading
        had just been measured.
        """
        self._place(kin, self._all, self._raw_placed, self.t_placed)

    def _place(
        self,
        kin: Kinematics,
        idx: NDArray[np.intp],
        raw_mm: NDArray[np.uint16],
        t_rx: FloatArray,
    ) -> None:
        """Place the readings of sensors ``idx`` (sorted, non-empty) at the current pose.

        Poses are placed run by run; the cheap per-row quantities (distance, point, state by
        code, publishable) are then recomputed for every row in a few whole-array operations
        (at 162 rows numpy's per-call cost, not the row count, is what costs): for the rows
        that were not placed they are pure functions of what is already stored for them (their
        own measurement-time pose and code), so they come out unchanged. The self filter sees
        only the rows of ``idx``.
        """
        oMf = kin.data.oMf
        L, OB, fids, slots = self._L, self._OB, self._fids, self._slot_list
        il = idx.tolist()
        for a, b in self._runs(il):
            h = oMf[fids[slots[a]]].homogeneous
            np.matmul(L[2 * a : 2 * b], h[:3].T, out=OB[2 * a : 2 * b])
        np.copyto(self._raw_placed, raw_mm)  # every row whose code changed is in idx
        np.copyto(self.t_placed, t_rx)
        self.velocities[idx] = 0.0  # a batch (first update, a gap): no stream to difference
        for i in idx.tolist():
            self._vr[i] = 0.0
        raw = self._raw_placed
        np.multiply(raw, 0.001, out=self.distances)
        p = np.multiply(self.beams, self._d_col, out=self.points)
        p += self.origins
        # the state each reading has while fresh, by its code alone
        code = self._code
        if self._lut is not None:
            np.take(self._lut, raw, out=code)
        else:
            point = np.greater_equal(raw, self._min_mm)
            point &= np.less_equal(raw, self._max_mm)
            free = np.greater(raw, self._max_mm)
            free &= raw != DIST_FAULT
            code.fill(UNKNOWN)
            code[free] = FREE
            code[point] = POINT
        # publishable while fresh: a point, finite, above the floor, not on the robot when
        # it was measured
        pub = np.equal(code, POINT, out=self._pub)
        if not math.isfinite(float(p.sum())):  # a NaN pose (now or for an older reading)
            pub &= np.isfinite(p).all(axis=1)
        if self.floor_z is not None:
            np.greater_equal(self._p_z, self.floor_z, out=pub, where=pub)
        if self.self_filter is not None:
            ns = self._not_self
            ns[idx] = True
            cand = idx[pub[idx]]
            if cand.size:
                drop = np.asarray(self.self_filter(p[cand]), dtype=bool)
                if drop.any():
                    ns[cand[drop]] = False
            pub &= ns

    def _place_few(
        self,
        kin: Kinematics,
        idx: NDArray[np.intp],
        raw_mm: NDArray[np.uint16],
        t_rx: FloatArray,
    ) -> None:
        """:meth:`_place` for a few readings, row by row in plain floats (same results).

        ``origin = R p + t``, ``beam = R a``, ``point = origin + d beam`` with the link's
        transform read once per run; rows are written through flat memoryviews.
        """
        oMf = kin.data.oMf
        fids, slots = self._fids, self._slot_list
        pl, al, lut, lim = self._p_list, self._a_list, self._lut_list, self._lim_list
        mob, mpt, md = self._mv_ob, self._mv_pts, self._mv_d
        mcode, mpub, mns = self._mv_code, self._mv_pub, self._mv_ns
        floor = -math.inf if self.floor_z is None else self.floor_z
        isfinite = math.isfinite
        il = idx.tolist()
        raws = raw_mm.tolist()
        t_old = self.t_placed.tolist()
        t_new = t_rx.tolist()
        vr_list, mvel = self._vr, self._mv_vel
        dt_max = self.velocity_dt_max
        cand: list[int] = []
        for a, b in self._runs(il):
            (r0, r1, r2, t0), (r3, r4, r5, t1), (r6, r7, r8, t2), _ = oMf[
                fids[slots[a]]
            ].homogeneous.tolist()
            for i in range(a, b):
                c = raws[i]
                px, py, pz = pl[i]
                ax, ay, az = al[i]
                ox = r0 * px + r1 * py + r2 * pz + t0
                oy = r3 * px + r4 * py + r5 * pz + t1
                oz = r6 * px + r7 * py + r8 * pz + t2
                bx = r0 * ax + r1 * ay + r2 * az
                by = r3 * ax + r4 * ay + r5 * az
                bz = r6 * ax + r7 * ay + r8 * az
                d = c * 0.001
                qx = ox + d * bx
                qy = oy + d * by
                qz = oz + d * bz
                k = 6 * i
                mob[k] = ox
                mob[k + 1] = oy
                mob[k + 2] = oz
                mob[k + 3] = bx
                mob[k + 4] = by
                mob[k + 5] = bz
                k = 3 * i
                md[i] = d
                if lut is not None:
                    code = lut[c]
                else:
                    lo, hi = lim[i]
                    code = (
                        POINT
                        if lo <= c <= hi
                        else (FREE if c > hi and c != DIST_FAULT else UNKNOWN)
                    )
                mcode[i] = code
                ok = code == POINT and isfinite(qx + qy + qz) and qz >= floor
                vr = 0.0
                dt = t_new[i] - t_old[i]
                if ok and mpub[i] and 0.0 < dt <= dt_max:
                    step = (qx - mpt[k]) * bx + (qy - mpt[k + 1]) * by + (qz - mpt[k + 2]) * bz
                    v = step / dt
                    if -VELOCITY_MAX < v < -VELOCITY_DEADBAND:
                        vr = VELOCITY_ALPHA * v + (1.0 - VELOCITY_ALPHA) * vr_list[i]
                vr_list[i] = vr
                mpt[k] = qx
                mpt[k + 1] = qy
                mpt[k + 2] = qz
                mvel[k] = vr * bx
                mvel[k + 1] = vr * by
                mvel[k + 2] = vr * bz
                mpub[i] = ok
                mns[i] = True
                if ok:
                    cand.append(i)
        np.copyto(self._raw_placed, raw_mm)  # every row whose code changed is in idx
        np.copyto(self.t_placed, t_rx)
        if cand and self.self_filter is not None:
            drop = np.asarray(self.self_filter(self.points[cand]), dtype=bool)
            for i, out in zip(cand, drop.tolist(), strict=True):
                if out:
                    mns[i] = False
                    mpub[i] = False

    # -- the cycle ---------------------------------------------------------------------------
    def update(
        self,
        kin: Kinematics,
        raw_mm: NDArray[np.uint16],
        t_rx: FloatArray,
        now: float,
        cloud: ObstacleCloud,
    ) -> None:
        """Place the new readings, update every sensor's state and refill ``cloud``.

        Args:
            kin: kinematics already updated with this cycle's joints (the pose new readings
                are placed with).
            raw_mm: ``uint16 (n,)`` distance codes (mm, 0xFFFF free, 0xFFFE fault).
            t_rx: ``(n,)`` receive times (s, loop clock), -inf when never received. A sensor
                whose code or receive time differs from what was last placed has a new
                reading.
            now: the loop clock (s).
            cloud: filled in place (points in m, base frame, at measurement time; sensor ids =
                global indices; velocities = approach velocities along the beams (m/s);
                ``t`` = newest receive time among its points, else ``now``).

        """
        ch = np.not_equal(t_rx, self.t_placed, out=self._changed)
        ch |= np.not_equal(raw_mm, self._raw_placed, out=self._tmp)
        idx = ch.nonzero()[0]
        self.n_placed = int(idx.size)
        if idx.size:
            if idx.size <= _SCALAR_MAX:
                self._place_few(kin, idx, raw_mm, t_rx)
            else:
                self._place(kin, idx, raw_mm, t_rx)
        if idx.size and self.memory_s > 0.0:
            pub_idx = idx[self._pub[idx]]
            if pub_idx.size:
                self.mem_points[pub_idx] = self.points[pub_idx]
                self.mem_t[pub_idx] = t_rx[pub_idx]
        # States, every row every cycle: fresh (age within stale_after; NaN is not), then the
        # reading's own state. (Re-evaluating only the placed rows plus the expiring ones was
        # measured slower: numpy's per-call cost dominates at 162 rows, not the row count.)
        np.subtract(now, t_rx, out=self._age)
        fresh = np.less_equal(self._age, self.stale_after, out=self._fresh)
        state = self.state
        state.fill(UNKNOWN)
        np.copyto(state, self._code, where=fresh)
        np.equal(state, UNKNOWN, out=self.unknown_mask)
        self.n_unknown = int(np.count_nonzero(self.unknown_mask))
        # the cloud: the stored points of the fresh, publishable readings
        kept = np.logical_and(fresh, self._pub, out=self.kept)
        kidx = kept.nonzero()[0]
        n = min(kidx.size, cloud.capacity)
        if n < kidx.size:
            kidx = kidx[:n]
        np.take(self.points, kidx, axis=0, out=cloud.points[:n])
        np.take(self.velocities, kidx, axis=0, out=cloud.velocities[:n])
        cloud.sensor_ids[:n] = kidx
        if self.memory_s > 0.0:
            mem = np.greater_equal(self.mem_t, now - self.memory_s, out=self._mem_mask)
            mem &= ~kept
            midx = mem.nonzero()[0]
            m = min(midx.size, cloud.capacity - n)
            if m > 0:
                midx = midx[:m]
                np.take(self.mem_points, midx, axis=0, out=cloud.points[n : n + m])
                cloud.velocities[n : n + m] = 0.0
                cloud.sensor_ids[n : n + m] = midx
                n += m
        cloud.n = n
        cloud.t = float(t_rx[kidx].max()) if kidx.size else float(now)
        self._n_kept = n

    @property
    def nearest(self) -> float:
        """Smallest reading distance (m) over the points in the cloud, ``inf`` when none."""
        if not self._n_kept:
            return float("inf")
        return float(self.distances[self.kept].min())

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
