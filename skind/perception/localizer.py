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
sensors whose reading changed since the last update (those of the few PROX frames received)
are placed, row by row, through their link's transform of that cycle. The whole cycle (change
detection, placement, approach velocities, states, obstacle memory and the cloud) is one
compiled kernel (:mod:`hal.jit`) over one preallocated record per sensor
(:data:`SENSOR_DTYPE`), reading the link transforms in place from pinocchio's frame
placements: at a few hundred rows numpy's per-call overhead, not the arithmetic, would be the
cost. A Python self filter is called between the kernel's two halves, on the newly placed
candidate points only.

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
from collections.abc import Sequence
from typing import Any, Final, NamedTuple

import numpy as np
from numpy.typing import NDArray

from hal.jit import kernel
from hal.skin import DIST_FAULT
from hal.types import BoolArray, FloatArray, Int8Array, IntArray
from skind.model.geometry import closest_on_segment
from skind.model.kinematics import SE3_DOUBLES, Kinematics, placement_view
from skind.perception.layout import ResolvedLayout
from skind.perception.self_filter import CapsuleSelfFilter, SelfFilter
from skind.types import ObstacleCloud

__all__ = ["FREE", "POINT", "SENSOR_DTYPE", "UNKNOWN", "Localizer"]


POINT: Final = 1
FREE: Final = 0
UNKNOWN: Final = -1

#: up to this many new readings in one update are a stream (each differenced against the
#: sensor's previous reading for the approach velocity); more (the first update, the end of a
#: gap) are a batch, placed with zero velocity
_SCALAR_MAX: Final = 24

#: approach speeds (m/s) outside (-VELOCITY_MAX, -VELOCITY_DEADBAND) are taken as 0: above the
#: maximum the beam jumped to another object, under the deadband it is range noise
VELOCITY_MAX: Final = 2.0
VELOCITY_DEADBAND: Final = 0.03
#: weight of the newest difference in the smoothed approach speed
VELOCITY_ALPHA: Final = 0.5

#: The localizer's per-sensor state: one record per sensor in one preallocated structured
#: array (the public arrays are views of its fields); the kernels read ``tab[i].point[2]``.
#: Fields (m, s, base frame unless noted):
#:
#: * ``origin`` (3), ``beam`` (3, unit): the sensor's pose at the placed reading;
#:   ``point`` (3) = ``origin + dist * beam``; ``dist`` the reading; ``t`` its receive time
#:   (NaN before the first); ``raw`` its distance code;
#: * ``vr`` the smoothed approach speed along the beam (m/s); ``vel`` (3) the approach velocity;
#: * ``mem`` (3) the last published point (obstacle memory), ``mem_t`` its receive time (-inf
#:   never);
#: * ``p_link`` (3), ``a_link`` (3): the sensor's origin and beam in its link's frame;
#: * ``frame``: pinocchio frame index of the link; ``lo``, ``hi``: range limits in mm codes
#:   (POINT for ``lo <= code <= hi``);
#: * int8 ``state`` (POINT / FREE / UNKNOWN) and 0/1 flags (viewed as bool): ``unknown``;
#:   ``kept`` (in the cloud: fresh and publishable); ``code`` (the state the placed reading has
#:   while fresh, by its code alone); ``pub`` (publishable while fresh: a finite point above the
#:   floor, not on the robot); ``not_self`` (the self filter kept the placed point).
SENSOR_DTYPE: Final = np.dtype(
    [
        ("origin", np.float64, (3,)),
        ("beam", np.float64, (3,)),
        ("point", np.float64, (3,)),
        ("dist", np.float64),
        ("t", np.float64),
        ("raw", np.float64),
        ("vr", np.float64),
        ("vel", np.float64, (3,)),
        ("mem", np.float64, (3,)),
        ("mem_t", np.float64),
        ("p_link", np.float64, (3,)),
        ("a_link", np.float64, (3,)),
        ("frame", np.int64),
        ("lo", np.int64),
        ("hi", np.int64),
        ("state", np.int8),
        ("unknown", np.int8),
        ("kept", np.int8),
        ("code", np.int8),
        ("pub", np.int8),
        ("not_self", np.int8),
    ],
    align=True,
)

SensorTable = NDArray[np.void]
"""``(n,)`` records of :data:`SENSOR_DTYPE`, one per sensor."""


class Candidates(NamedTuple):
    """The points a placement found publishable, in order (scratch, ``n`` rows each).

    Attributes:
        sensor: ``int64 (n,)`` the sensor of candidate ``j``.
        points: ``(n, 3)`` its point (m, base frame); rows ``:nc`` go to a Python self filter.

    """

    sensor: IntArray
    points: FloatArray


class Capsules(NamedTuple):
    """The capsule self filter as the kernels see it (zero rows: none).

    Attributes:
        center: ``(k, 3)`` capsule centres (m, base frame).
        axis: ``(k, 3)`` unit axes.
        half_length: ``(k,)`` half segment lengths (m).
        radius: ``(k,)`` radii (m).
        margin: added to every radius (m).
        own: ``(n_sensors, k)`` capsules each sensor ignores (zero columns: none).

    """

    center: FloatArray
    axis: FloatArray
    half_length: FloatArray
    radius: FloatArray
    margin: float
    own: BoolArray


class CloudBuffers(NamedTuple):
    """The obstacle cloud's arrays the kernels fill, and how many rows they may use."""

    points: FloatArray
    velocities: FloatArray
    sensor_ids: IntArray
    capacity: int


# -- the compiled kernels --------------------------------------------------------------------
# Plain Python over preallocated arrays, compiled by numba (hal.jit); with NUMBA_DISABLE_JIT=1
# they run as they are. Indices are never checked by numba: every array is sized in Localizer
# and the inputs' lengths are checked here. Python calls only the entry points at the end
# (:func:`_place`, :func:`_drop`, :func:`_cycle`, :func:`_finish`), with plain arrays: numba's
# dispatcher types a tuple argument element by element on every call, which costs microseconds;
# they bundle their arguments into the named structures the kernels take.


@kernel
def _place_rows(
    raw: NDArray[np.uint16],
    t_rx: FloatArray,
    frames: FloatArray,
    tab: SensorTable,
    cand: Candidates,
    caps: Capsules,
    force: bool,
    stream_max: int,
    floor: float,
    dt_max: float,
) -> tuple[int, int]:
    """Place every new reading (every reading with ``force``) at the current link poses.

    A row is new when its receive time or code differs from the placed one (a NaN time is
    always new). Writes the row's pose, point, distance, code, publishable flag (before the
    self filter) and approach velocity; the capsules ``caps`` (none: zero rows) are a self
    filter evaluated here. Returns ``(rows placed, candidates)``: the candidates (placed,
    publishable before a Python self filter) are listed in ``cand``.
    """
    n = tab.shape[0]
    if raw.shape[0] != n or t_rx.shape[0] != n:
        raise ValueError("raw_mm and t_rx must hold one entry per sensor")
    m = 0
    if force:
        m = n
    else:
        for i in range(n):
            if t_rx[i] != tab[i].t or raw[i] != tab[i].raw:
                m += 1
    if m == 0:
        return 0, 0
    stream = m <= stream_max
    nc = 0
    for i in range(n):
        row = tab[i]
        if force:
            c = int(row.raw)
            t_new = row.t
        else:
            c = int(raw[i])
            t_new = t_rx[i]
            if t_new == row.t and c == row.raw:
                continue
        k = row.frame
        # R column-major, then the translation
        r0 = frames[k, 0]
        r3 = frames[k, 1]
        r6 = frames[k, 2]
        r1 = frames[k, 3]
        r4 = frames[k, 4]
        r7 = frames[k, 5]
        r2 = frames[k, 6]
        r5 = frames[k, 7]
        r8 = frames[k, 8]
        px = row.p_link[0]
        py = row.p_link[1]
        pz = row.p_link[2]
        ax = row.a_link[0]
        ay = row.a_link[1]
        az = row.a_link[2]
        ox = r0 * px + r1 * py + r2 * pz + frames[k, 9]
        oy = r3 * px + r4 * py + r5 * pz + frames[k, 10]
        oz = r6 * px + r7 * py + r8 * pz + frames[k, 11]
        bx = r0 * ax + r1 * ay + r2 * az
        by = r3 * ax + r4 * ay + r5 * az
        bz = r6 * ax + r7 * ay + r8 * az
        d = c * 0.001
        qx = ox + d * bx
        qy = oy + d * by
        qz = oz + d * bz
        lo = row.lo
        hi = row.hi
        if lo <= c <= hi:
            code = POINT
        elif c > hi and c != DIST_FAULT:
            code = FREE
        else:
            code = UNKNOWN
        ok = code == POINT and math.isfinite(qx + qy + qz) and qz >= floor
        vr = 0.0
        if stream:
            dt = t_new - row.t
            if ok and row.pub != 0 and 0.0 < dt <= dt_max:
                step = (
                    (qx - row.point[0]) * bx + (qy - row.point[1]) * by + (qz - row.point[2]) * bz
                )
                v = step / dt
                if -VELOCITY_MAX < v < -VELOCITY_DEADBAND:
                    vr = VELOCITY_ALPHA * v + (1.0 - VELOCITY_ALPHA) * row.vr
            row.vel[0] = vr * bx
            row.vel[1] = vr * by
            row.vel[2] = vr * bz
        else:  # a batch: no stream to difference
            row.vel[0] = 0.0
            row.vel[1] = 0.0
            row.vel[2] = 0.0
        row.vr = vr
        row.origin[0] = ox
        row.origin[1] = oy
        row.origin[2] = oz
        row.beam[0] = bx
        row.beam[1] = by
        row.beam[2] = bz
        row.point[0] = qx
        row.point[1] = qy
        row.point[2] = qz
        row.dist = d
        row.t = t_new
        row.raw = c
        row.code = code
        row.pub = 1 if ok else 0
        row.not_self = 1
        if ok:
            cand.sensor[nc] = i
            cand.points[nc, 0] = qx
            cand.points[nc, 1] = qy
            cand.points[nc, 2] = qz
            nc += 1
    # the capsule self filter (BodyModel.points_inside with a margin) on the candidates
    cap_c = caps.center
    cap_u = caps.axis
    cap_h = caps.half_length
    cap_r = caps.radius
    cap_margin = caps.margin
    cap_own = caps.own
    ncap = cap_h.shape[0]
    if ncap:
        nown = cap_own.shape[1]
        for j in range(nc):
            x = cand.points[j, 0]
            y = cand.points[j, 1]
            z = cand.points[j, 2]
            sensor = cand.sensor[j]
            for k in range(ncap):
                if k < nown and cap_own[sensor, k]:
                    continue
                ux = cap_u[k, 0]
                uy = cap_u[k, 1]
                uz = cap_u[k, 2]
                dx = x - cap_c[k, 0]
                dy = y - cap_c[k, 1]
                dz = z - cap_c[k, 2]
                _, d2 = closest_on_segment(dx, dy, dz, ux, uy, uz, cap_h[k])
                r = max(cap_r[k] + cap_margin, 0.0)
                if d2 <= r * r:
                    tab[sensor].pub = 0
                    tab[sensor].not_self = 0
                    break
    return m, nc


@kernel
def _apply_drops(drop: BoolArray, nc: int, tab: SensorTable, cand: Candidates) -> None:
    """Mark the candidates the self filter dropped (``drop[j]`` for candidate ``j``)."""
    if drop.shape[0] != nc:
        raise ValueError("the self filter must return one flag per point")
    for j in range(nc):
        if drop[j]:
            row = tab[cand.sensor[j]]
            row.pub = 0
            row.not_self = 0


@kernel
def _fill(
    t_rx: FloatArray,
    tab: SensorTable,
    cand: Candidates,
    nc: int,
    now: float,
    stale: float,
    memory_s: float,
    cloud: CloudBuffers,
) -> tuple[int, float, int, float]:
    """Obstacle memory, states and the cloud; returns ``(cloud n, cloud t, unknown, nearest)``."""
    n = tab.shape[0]
    cloud_p = cloud.points
    cloud_v = cloud.velocities
    cloud_id = cloud.sensor_ids
    cap = min(cloud.capacity, cloud_p.shape[0], cloud_v.shape[0], cloud_id.shape[0])
    if memory_s > 0.0:
        for j in range(nc):
            i = cand.sensor[j]
            row = tab[i]
            if row.pub != 0:
                row.mem[0] = row.point[0]
                row.mem[1] = row.point[1]
                row.mem[2] = row.point[2]
                row.mem_t = t_rx[i]
    n_unknown = 0
    nearest = math.inf
    t = now
    k = 0
    for i in range(n):
        row = tab[i]
        fresh = now - t_rx[i] <= stale  # NaN is not fresh
        state = row.code if fresh else UNKNOWN
        row.state = state
        if state == UNKNOWN:
            row.unknown = 1
            n_unknown += 1
        else:
            row.unknown = 0
        if fresh and row.pub != 0:
            row.kept = 1
            if row.dist < nearest:
                nearest = row.dist
            if k < cap:
                cloud_p[k, 0] = row.point[0]
                cloud_p[k, 1] = row.point[1]
                cloud_p[k, 2] = row.point[2]
                cloud_v[k, 0] = row.vel[0]
                cloud_v[k, 1] = row.vel[1]
                cloud_v[k, 2] = row.vel[2]
                cloud_id[k] = i
                if k == 0 or t_rx[i] > t:
                    t = t_rx[i]
                k += 1
        else:
            row.kept = 0
    if memory_s > 0.0:
        since = now - memory_s
        for i in range(n):
            if k >= cap:
                break
            row = tab[i]
            if row.mem_t >= since and row.kept == 0:
                cloud_p[k, 0] = row.mem[0]
                cloud_p[k, 1] = row.mem[1]
                cloud_p[k, 2] = row.mem[2]
                cloud_v[k, 0] = 0.0
                cloud_v[k, 1] = 0.0
                cloud_v[k, 2] = 0.0
                cloud_id[k] = i
                k += 1
    if k == 0:
        nearest = math.inf
    return k, t, n_unknown, nearest


# -- the entry points (called from Python with plain arrays) ---------------------------------


@kernel
def _place(
    raw: NDArray[np.uint16],
    t_rx: FloatArray,
    frames: FloatArray,
    tab: SensorTable,
    cand_sensor: IntArray,
    cand_points: FloatArray,
    cap_c: FloatArray,
    cap_u: FloatArray,
    cap_h: FloatArray,
    cap_r: FloatArray,
    cap_margin: float,
    cap_own: BoolArray,
    force: bool,
    stream_max: int,
    floor: float,
    dt_max: float,
) -> tuple[int, int]:
    """:func:`_place_rows`; returns ``(rows placed, candidates)``."""
    cand = Candidates(cand_sensor, cand_points)
    caps = Capsules(cap_c, cap_u, cap_h, cap_r, cap_margin, cap_own)
    return _place_rows(raw, t_rx, frames, tab, cand, caps, force, stream_max, floor, dt_max)


@kernel
def _drop(
    drop: BoolArray, nc: int, tab: SensorTable, cand_sensor: IntArray, cand_points: FloatArray
) -> None:
    """:func:`_apply_drops`."""
    _apply_drops(drop, nc, tab, Candidates(cand_sensor, cand_points))


@kernel
def _cycle(
    raw: NDArray[np.uint16],
    t_rx: FloatArray,
    frames: FloatArray,
    tab: SensorTable,
    cand_sensor: IntArray,
    cand_points: FloatArray,
    cap_c: FloatArray,
    cap_u: FloatArray,
    cap_h: FloatArray,
    cap_r: FloatArray,
    cap_margin: float,
    cap_own: BoolArray,
    py_filter: bool,
    stream_max: int,
    floor: float,
    dt_max: float,
    now: float,
    stale: float,
    memory_s: float,
    cloud_p: FloatArray,
    cloud_v: FloatArray,
    cloud_id: IntArray,
    capacity: int,
) -> tuple[int, int, int, float, int, float]:
    """One update: placement, then (unless a Python self filter has candidates) the rest.

    Returns ``(placed, candidates, cloud n, cloud t, unknown, nearest)``; cloud n is -1 when
    the Python self filter must run on the candidates before :func:`_finish`.
    """
    cand = Candidates(cand_sensor, cand_points)
    caps = Capsules(cap_c, cap_u, cap_h, cap_r, cap_margin, cap_own)
    placed, nc = _place_rows(raw, t_rx, frames, tab, cand, caps, False, stream_max, floor, dt_max)
    if py_filter and nc > 0:
        return placed, nc, -1, 0.0, 0, 0.0
    cloud = CloudBuffers(cloud_p, cloud_v, cloud_id, capacity)
    n, t, n_unknown, nearest = _fill(t_rx, tab, cand, nc, now, stale, memory_s, cloud)
    return placed, nc, n, t, n_unknown, nearest


@kernel
def _finish(
    drop: BoolArray,
    t_rx: FloatArray,
    tab: SensorTable,
    cand_sensor: IntArray,
    cand_points: FloatArray,
    nc: int,
    now: float,
    stale: float,
    memory_s: float,
    cloud_p: FloatArray,
    cloud_v: FloatArray,
    cloud_id: IntArray,
    capacity: int,
) -> tuple[int, float, int, float]:
    """The rest of :func:`_cycle` once the Python self filter returned ``drop``."""
    cand = Candidates(cand_sensor, cand_points)
    _apply_drops(drop, nc, tab, cand)
    cloud = CloudBuffers(cloud_p, cloud_v, cloud_id, capacity)
    return _fill(t_rx, tab, cand, nc, now, stale, memory_s, cloud)


_NO_CAPS_2D: Final = np.zeros((2, 6))[:, :3]  # zero capsules, laid out like BodyModel's views
_NO_CAPS_1D: Final = np.zeros(0)
_NO_OWN: Final = np.zeros((1, 0), dtype=np.bool_)  # no own-capsule exclusions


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
            cycle, with that cycle's kinematics; None keeps them. A
            :class:`CapsuleSelfFilter` is evaluated inside the compiled cycle (same result,
            no Python call).
        floor_z: drop points with z below this (m, base frame); default the layout's, None
            disables floor removal.

    Attributes (valid after :meth:`update`, all preallocated, length n = sensors; they are
    views of the fields of the localizer's per-sensor records, written in place):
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
        velocities: ``(n, 3)`` approach velocity (m/s, base frame) of each stored point, along
            its beam: the change of the world point between two consecutive readings of the
            same sensor, projected on the beam (so the sensor's own motion cancels), smoothed,
            approach only (receding is taken as 0: never loosen a constraint on noise); 0 for a
            first reading, a jump, or a batch of more than 24 new readings in one update (the
            first update, the end of a gap: no stream to difference).
        memory_s: obstacle memory (s): a sensor's last published point stays in the cloud this
            long after its reading, even once the sensor has turned away (it reads free) or
            its data went stale: a target that left a beam's view because the arm moved is not
            gone. 0 (the default) disables it. Remembered points carry no velocity.
        mem_points: ``(n, 3)`` each sensor's last published point; ``mem_t`` ``(n,)`` its
            receive time (s), ``-inf`` never.
        velocity_dt_max: readings further apart than this (s) are not differenced (a gap, not
            a stream); default 2.5 PROX periods.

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
        fids = [kin.frame_id(link) for link in layout.links]
        slot = {link: i for i, link in enumerate(layout.links)}
        M = layout.sensor_mount
        a_local = np.einsum("nij,nj->ni", M[:, :3, :3], layout.sensor_axis)
        a_local /= np.linalg.norm(a_local, axis=1, keepdims=True)
        # the per-sensor records the kernels work on (SENSOR_DTYPE) and the candidates' scratch
        tab = np.zeros(n, dtype=(np.record, SENSOR_DTYPE))  # tab[i].field also in Python
        tab["t"] = np.nan
        tab["raw"] = 0.0
        tab["mem_t"] = -np.inf
        tab["p_link"] = M[:, :3, 3]
        tab["a_link"] = a_local
        tab["state"] = UNKNOWN
        tab["unknown"] = 1
        tab["code"] = UNKNOWN
        tab["not_self"] = 1
        tab["frame"] = [fids[slot[link]] for link in layout.sensor_link]
        # range limits in the wire's mm codes: a POINT needs min <= code <= max (codes above
        # 0xFFFD are FREE/FAULT, so max is clipped there); between max and 0xFFFE a code is
        # FREE, below min UNKNOWN (min <= max + 1 always: min_range < max_range is validated)
        tab["lo"] = np.clip(np.ceil(layout.min_range * 1000.0 - 1e-6), 0, 0xFFFD)
        tab["hi"] = np.clip(np.floor(layout.max_range * 1000.0 + 1e-6), 0, 0xFFFD)
        self._tab: SensorTable = tab
        self._cand_sensor = np.zeros(n, dtype=np.int64)
        self._cand_pts = np.zeros((n, 3))
        self.origins: FloatArray = tab["origin"]
        self.beams: FloatArray = tab["beam"]
        self.points: FloatArray = tab["point"]
        self.distances: FloatArray = tab["dist"]
        self.t_placed: FloatArray = tab["t"]
        self.velocities: FloatArray = tab["vel"]
        self.mem_points: FloatArray = tab["mem"]
        self.mem_t: FloatArray = tab["mem_t"]
        self.state: Int8Array = tab["state"]
        self.unknown_mask: BoolArray = tab["unknown"].view(np.bool_)
        self.kept: BoolArray = tab["kept"].view(np.bool_)
        self.n_unknown = n
        self.n_placed = 0
        self._n_kept = 0
        self._nearest = math.inf
        self.memory_s = 0.0
        self.velocity_dt_max = 2.5 / max(layout.rates.prox_rate_hz, 1e-9)
        self._max_frame = max(fids, default=-1)
        self._data: Any = None
        self._frames = np.zeros((0, SE3_DOUBLES))
        self._copy_frames = False
        self._bind(kin)
        self._warm_up()

    def _warm_up(self) -> None:
        """Run every kernel once on scratch copies of the records, leaving the state alone.

        That compiles them, or loads them from numba's on-disk cache, so that no control cycle
        ever waits for numba.
        """
        n = self.n_sensors
        tab, cs, cp = self._tab.copy(), self._cand_sensor.copy(), self._cand_pts.copy()
        raw, t = np.zeros(n, dtype=np.uint16), np.zeros(n)
        pts, vel, ids = np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1, dtype=np.int64)
        no_drop = np.zeros(0, dtype=np.bool_)
        c, u, h, r, margin, own, _ = self._caps()
        fr = self._frames
        _place(raw, t, fr, tab, cs, cp, c, u, h, r, margin, own, True, 0, 0.0, 1.0)
        _drop(no_drop, 0, tab, cs, cp)
        args = (c, u, h, r, margin, own, True, 0, 0.0, 1.0, 0.0, 1.0, 1.0, pts, vel, ids, 1)
        _cycle(raw, t, fr, tab, cs, cp, *args)
        _finish(no_drop, t, tab, cs, cp, 0, 0.0, 1.0, 1.0, pts, vel, ids, 1)

    # -- the link transforms -----------------------------------------------------------------
    def _bind(self, kin: Kinematics, zero_copy: bool = True) -> None:
        """Attach to ``kin.data``: a live ``(n_frames, 12)`` view of its frame placements.

        pinocchio keeps ``data.oMf`` as one contiguous vector of SE3 (a column-major rotation,
        then the translation: 12 doubles each); when the element addresses confirm that
        layout the kernel reads the placements through one strided view, with no copy per
        cycle. Otherwise (or without ``zero_copy``) the used frames are copied into a
        buffer of the same layout at every update.
        """
        data = kin.data
        nf = len(data.oMf)
        if self._max_frame >= nf:
            raise ValueError(f"the kinematics has {nf} frames, the skin needs {self._max_frame}")
        self._data = data  # keeps the placements alive as long as the view
        view = placement_view(data.oMf) if zero_copy else None
        if view is not None:
            self._frames = view
            self._copy_frames = False
        else:
            self._frames = np.zeros((nf, SE3_DOUBLES))
            self._copy_frames = True
        self._used_frames = sorted({int(k) for k in self._tab["frame"]})

    def _sync_frames(self, kin: Kinematics) -> None:
        """Rebind to a new ``kin.data``, or copy the used placements (the fallback)."""
        if kin.data is not self._data:
            self._bind(kin, zero_copy=not self._copy_frames)
        if self._copy_frames:
            oMf = kin.data.oMf
            fr = self._frames
            for k in self._used_frames:
                pose = oMf[k]
                fr[k, :9] = np.asarray(pose.rotation).ravel(order="F")
                fr[k, 9:] = pose.translation

    def _caps(
        self,
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, float, BoolArray, bool]:
        """The kernel's self-filter arguments: capsules, margin, own mask, call Python?"""
        sf = self.self_filter
        if isinstance(sf, CapsuleSelfFilter):
            b = sf.body
            own = _NO_OWN if sf.own is None else sf.own
            return b.center, b.axis, b.half_length, b.radius, sf.margin, own, False
        return (
            _NO_CAPS_2D,
            _NO_CAPS_2D,
            _NO_CAPS_1D,
            _NO_CAPS_1D,
            0.0,
            _NO_OWN,
            sf is not None,
        )

    # -- placement ---------------------------------------------------------------------------
    def update_poses(self, kin: Kinematics) -> None:
        """Place every sensor, and re-place its current reading, at the current kinematics.

        Not part of the cycle (which places only new readings): for tests and tools that want
        every sensor's pose now. Points move to the current pose, as if every current reading
        had just been measured (with zero velocity); states and the cloud are left as they
        are until the next :meth:`update`.
        """
        if kin.data is not self._data or self._copy_frames:
            self._sync_frames(kin)
        c, u, h, r, margin, own, py = self._caps()
        floor = -math.inf if self.floor_z is None else float(self.floor_z)
        _, nc = _place(
            np.zeros(self.n_sensors, dtype=np.uint16),
            self.t_placed.copy(),
            self._frames,
            self._tab,
            self._cand_sensor,
            self._cand_pts,
            c,
            u,
            h,
            r,
            margin,
            own,
            True,
            _SCALAR_MAX,
            floor,
            float(self.velocity_dt_max),
        )
        if py and nc and self.self_filter is not None:
            drop = np.ascontiguousarray(self.self_filter(self._cand_pts[:nc]), dtype=np.bool_)
            _drop(drop, nc, self._tab, self._cand_sensor, self._cand_pts)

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
        if kin.data is not self._data or self._copy_frames:
            self._sync_frames(kin)
        sf = self.self_filter
        c, u, h, r, margin, own, py = self._caps()
        fz = self.floor_z
        # floats, whatever the caller set: another argument type would compile the kernel anew
        now = float(now)
        stale = float(self.stale_after)
        memory_s = float(self.memory_s)
        placed, nc, n, t, n_unknown, nearest = _cycle(
            raw_mm,
            t_rx,
            self._frames,
            self._tab,
            self._cand_sensor,
            self._cand_pts,
            c,
            u,
            h,
            r,
            margin,
            own,
            py,
            _SCALAR_MAX,
            -math.inf if fz is None else float(fz),
            float(self.velocity_dt_max),
            now,
            stale,
            memory_s,
            cloud.points,
            cloud.velocities,
            cloud.sensor_ids,
            cloud.capacity,
        )
        if n < 0 and sf is not None:  # the Python self filter, on the candidates only
            drop = np.ascontiguousarray(sf(self._cand_pts[:nc]), dtype=np.bool_)
            n, t, n_unknown, nearest = _finish(
                drop,
                t_rx,
                self._tab,
                self._cand_sensor,
                self._cand_pts,
                nc,
                now,
                stale,
                memory_s,
                cloud.points,
                cloud.velocities,
                cloud.sensor_ids,
                cloud.capacity,
            )
        self.n_placed = placed
        self.n_unknown = n_unknown
        self._n_kept = n
        self._nearest = nearest
        cloud.n = n
        cloud.t = t

    @property
    def nearest(self) -> float:
        """Smallest reading distance (m) over the sensors in the cloud, ``inf`` when none."""
        return self._nearest

    def unknown_count_for(self, sensors: Sequence[int] | NDArray[np.integer] | range) -> int:
        """How many of the given global sensor indices are unknown."""
        sel = np.asarray(list(sensors) if isinstance(sensors, range) else sensors, dtype=np.intp)
        return int(np.count_nonzero(self.unknown_mask[sel]))
