"""The robot body as capsules: control geometry for avoidance and for the self-filter.

A capsule is the set of points within ``radius`` of a segment ``a``-``b`` fixed to a link. For an
obstacle point ``o`` the closest point of the segment is ``c = a + t (b - a)`` with
``t = clamp((o - a)·(b - a) / |b - a|^2, 0, 1)`` (algorithms.md §2), the surface distance is
``d = |o - c| - radius`` and the unit normal ``n = (o - c)/|o - c|`` points toward the obstacle.
Internally a segment is its centre ``m``, unit axis ``u`` and half-length ``h``; with
``z = (o - m)·u`` and ``zc = clamp(z, -h, h)`` the same closest point is ``c = m + zc u``
(:func:`skind.model.geometry.closest_on_segment`, the one projection).

Every query is one compiled kernel (:func:`hal.jit.kernel`): a loop over capsules and points
that projects each point (``zc`` and ``|o - c|^2`` into preallocated buffers, see
:attr:`BodyModel.last_projection`) and reduces on the fly (nearest point, soft minimum and its
wrench, the self-filter mask), instead of dozens of small numpy calls per cycle.

The point Jacobian at ``c`` comes from the joint Jacobians pinocchio computed in
:meth:`Kinematics.update` (``data.J``: spatial velocities in the base frame, at its origin). A
body-fixed point ``c`` moved by joint ``i`` has velocity ``v_i + w_i x c``, so the approach speed
``n^T J_c qdot`` has the row ``[n; c x n]^T J`` restricted to the joints that move the link. By
the envelope theorem this row is exactly ``-dd/dq``. All arrays are base frame, SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hal.jit import fields, kernel
from hal.types import BoolArray, FloatArray, IntArray
from skind.config.robot import BodyConfig
from skind.model.geometry import (
    Capsules,
    Projection,
    approach_wrench,
    closest_on_segment,
    wrench_dot,
)
from skind.model.kinematics import SE3_DOUBLES, Kinematics, placement_view

#: :class:`Proximity`'s arrays in field order
ProximityArrays = tuple[IntArray, FloatArray, FloatArray, FloatArray, BoolArray]
#: :class:`SoftProximity`'s arrays in field order
SoftArrays = tuple[FloatArray, FloatArray, FloatArray, FloatArray]


@dataclass
class Proximity:
    """The ``k`` nearest obstacle points of every capsule, filled in place by ``closest``.

    Attributes:
        index: (n_caps, k) row of the point in the cloud (-1 where there is none).
        distance: (n_caps, k) surface distance (m), ``+inf`` where there is no point.
        normal: (n_caps, k, 3) unit vector from the segment toward the point (undefined if the
            point lies on the segment itself, deep inside the capsule).
        point: (n_caps, k, 3) closest point ``c`` on the segment (m).
        valid: (n_caps, k) True where a point was found.

    """

    n_caps: int
    k: int
    index: IntArray = field(init=False)
    distance: FloatArray = field(init=False)
    normal: FloatArray = field(init=False)
    point: FloatArray = field(init=False)
    valid: BoolArray = field(init=False)
    #: ``(index, distance, normal, point, valid)``, as the kernels take them
    arrays: ProximityArrays = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.index = np.full((self.n_caps, self.k), -1, dtype=np.int64)
        self.distance = np.full((self.n_caps, self.k), np.inf)
        self.normal = np.zeros((self.n_caps, self.k, 3))
        self.point = np.zeros((self.n_caps, self.k, 3))
        self.valid = np.zeros((self.n_caps, self.k), dtype=bool)
        self.arrays = (self.index, self.distance, self.normal, self.point, self.valid)


@dataclass
class SoftProximity:
    """Smoothed distance of every capsule to a whole cloud, filled in place by ``soft_closest``.

    ``distance`` is the soft minimum ``d_min - L log(sum_o exp(-(d_o - d_min)/L))`` of the
    capsule's surface distances ``d_o`` to the points (smoothing length ``L``): smooth in the
    configuration (it does not jump when another point becomes the nearest), never above the
    true minimum and at most ``L log(N)`` below it. Its gradient is the softmax-weighted sum of
    the per-point ones, ``dd/dq = -wrench^T J`` with ``wrench = sum_o w_o [n_o; c_o x n_o]``.

    Attributes:
        distance: (n_caps,) soft-minimum surface distance (m); ``+inf`` without points, for
            capsules fixed to the base and for those skipped by the cutoff.
        nearest: (n_caps,) true minimum surface distance (m), ``+inf`` without points.
        wrench: (n_caps, 6) ``sum_o w_o [n_o; c_o x n_o]`` (unit normals toward the points,
            ``c_o`` the segment's closest point to ``o``, m), base frame.
        rate: (n_caps,) ``sum_o w_o n_o^T v_o``: how fast the obstacle points themselves
            change the distance (m/s, negative when they approach).

    """

    n_caps: int
    distance: FloatArray = field(init=False)
    nearest: FloatArray = field(init=False)
    wrench: FloatArray = field(init=False)
    rate: FloatArray = field(init=False)
    #: ``(distance, nearest, wrench, rate)``, as the kernels take them
    arrays: SoftArrays = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.distance = np.full(self.n_caps, np.inf)
        self.nearest = np.full(self.n_caps, np.inf)
        self.wrench = np.zeros((self.n_caps, 6))
        self.rate = np.zeros(self.n_caps)
        self.arrays = (self.distance, self.nearest, self.wrench, self.rate)


# -- compiled kernels --------------------------------------------------------------------------
# ``caps`` is the body's :class:`~skind.model.geometry.Capsules` and ``proj`` its
# :class:`~skind.model.geometry.Projection` scratch, both as plain tuples (:func:`hal.jit.fields`).


@kernel
def _place(placements: FloatArray, joint: IntArray, local: FloatArray, mu: FloatArray) -> None:
    """``m = R m_loc + p``, ``u = R u_loc`` per capsule from its joint's SE3 (R column-major)."""
    for i in range(joint.shape[0]):
        s = placements[joint[i]]
        for r in range(3):
            m = 0.0
            u = 0.0
            for k in range(3):
                rk = s[3 * k + r]
                m += rk * local[i, k]
                u += rk * local[i, 3 + k]
            mu[i, r] = m + s[9 + r]
            mu[i, 3 + r] = u


@kernel
def _project(points: FloatArray, N: int, caps: Capsules, proj: Projection) -> None:
    """Point features, then ``zc`` and ``d2`` of every point and capsule (one projection)."""
    center, axis, half_length, _ = caps
    feat, zc, d2 = proj
    for j in range(N):
        x = points[j, 0]
        y = points[j, 1]
        z = points[j, 2]
        feat[j] = x
        feat[N + j] = y
        feat[2 * N + j] = z
        feat[3 * N + j] = 1.0
        feat[4 * N + j] = x * x + y * y + z * z
    for i in range(center.shape[0]):
        mx, my, mz = center[i, 0], center[i, 1], center[i, 2]
        ux, uy, uz = axis[i, 0], axis[i, 1], axis[i, 2]
        h = half_length[i]
        b = i * N
        for j in range(N):
            c, e2 = closest_on_segment(
                feat[j] - mx, feat[N + j] - my, feat[2 * N + j] - mz, ux, uy, uz, h
            )
            zc[b + j] = c
            d2[b + j] = e2


@kernel
def _distances(points: FloatArray, N: int, caps: Capsules, proj: Projection) -> None:
    """Project, then turn ``d2`` into surface distances ``sqrt(max(d2, 0)) - radius``."""
    _project(points, N, caps, proj)
    radius = caps[3]
    d2 = proj[2]
    for i in range(radius.shape[0]):
        b = i * N
        r = radius[i]
        for j in range(N):
            d2[b + j] = math.sqrt(max(d2[b + j], 0.0)) - r


@kernel
def _nearest(points: FloatArray, N: int, caps: Capsules, proj: Projection, out: FloatArray) -> None:
    """Project, then each capsule's surface distance to its nearest point into ``out``."""
    _project(points, N, caps, proj)
    radius = caps[3]
    d2 = proj[2]
    for i in range(radius.shape[0]):
        b = i * N
        lo = d2[b]
        for j in range(1, N):
            v = d2[b + j]
            if v < lo:
                lo = v
        out[i] = math.sqrt(max(lo, 0.0)) - radius[i]


@kernel
def _inside(
    points: FloatArray, N: int, caps: Capsules, margin: float, proj: Projection
) -> BoolArray:
    """Project, then the mask of points with ``d2 <= max(radius + margin, 0)^2`` somewhere."""
    _project(points, N, caps, proj)
    radius = caps[3]
    d2 = proj[2]
    mask = np.zeros(N, dtype=np.bool_)
    for i in range(radius.shape[0]):
        b = i * N
        g = max(radius[i] + margin, 0.0)
        lim = g * g
        for j in range(N):
            if d2[b + j] <= lim:
                mask[j] = True
    return mask


@kernel
def _closest(
    points: FloatArray, N: int, kk: int, caps: Capsules, proj: Projection, prox: ProximityArrays
) -> None:
    """Project, then the ``kk`` nearest points of each capsule (first minimum wins, as argmin).

    A picked point's ``d2`` becomes ``+inf`` so that the next pick skips it (not after the last).
    """
    _project(points, N, caps, proj)
    center, axis, _, radius = caps
    _, zc, d2 = proj
    index, distance, normal, point, valid = prox
    for i in range(center.shape[0]):
        b = i * N
        for jj in range(kk):
            best = 0
            lo = d2[b]
            if lo == lo:  # a NaN is the minimum, as for argmin
                for j in range(1, N):
                    v = d2[b + j]
                    if v != v:
                        best = j
                        lo = v
                        break
                    if v < lo:
                        best = j
                        lo = v
            index[i, jj] = best
            if jj + 1 < kk:
                d2[b + best] = math.inf
            valid[i, jj] = True
            c = zc[b + best]
            r = math.sqrt(max(lo, 1e-24))  # the floor keeps a point on the axis finite
            for e in range(3):
                ce = axis[i, e] * c + center[i, e]
                point[i, jj, e] = ce
                normal[i, jj, e] = (points[best, e] - ce) / r
            distance[i, jj] = r - radius[i]


@kernel
def _soft(
    points: FloatArray,
    velocities: FloatArray,
    has_velocities: bool,
    N: int,
    smoothing: float,
    cutoff: float,
    caps: Capsules,
    movable: BoolArray,
    proj: Projection,
    soft: SoftArrays,
) -> None:
    """Project, then the soft minimum, its wrench and rate per capsule (see ``soft_closest``).

    Per kept capsule one pass accumulates, with softmax numerators ``w`` (1 at the nearest
    point) and ``w' = w / r_o``: ``sum w``, ``S0 = sum w'``, ``S1 = sum w' o``,
    ``Sz = sum w' zc``, ``Szo = sum w' zc o`` (and with velocities ``sum w' o·v``,
    ``sum w' v``, ``sum w' zc v``); the wrench is ``[S1 - S0 m - Sz u; m x S1 + u x Szo]``
    over ``sum w``, the rate ``(sum w' o·v - m·sum w' v - u·sum w' zc v)`` over ``sum w``.
    """
    _project(points, N, caps, proj)
    center, axis, _, radius = caps
    feat, zc, d2 = proj
    distance, nearest, wrench, rate = soft
    limit = cutoff + smoothing * math.log(N)
    inv_len = 1.0 / smoothing
    for i in range(center.shape[0]):
        b = i * N
        lo = d2[b]
        for j in range(1, N):
            v = d2[b + j]
            if v < lo:
                lo = v
        rmin = math.sqrt(max(lo, 1e-18))  # the floor keeps a point on the axis finite
        near = rmin - radius[i]
        nearest[i] = near
        distance[i] = math.inf
        rate[i] = 0.0
        for e in range(6):
            wrench[i, e] = 0.0
        if not (movable[i] and near < limit):
            continue
        tot = 0.0
        s0 = 0.0
        s1x = 0.0
        s1y = 0.0
        s1z = 0.0
        sz = 0.0
        szx = 0.0
        szy = 0.0
        szz = 0.0
        sov = 0.0
        svx = 0.0
        svy = 0.0
        svz = 0.0
        szvx = 0.0
        szvy = 0.0
        szvz = 0.0
        # a point beyond rmin + 60 L weighs at most e^-60 against the nearest point's 1: below
        # the rounding of every sum, so it is left out (exp into denormals is slow, too)
        far = rmin + 60.0 * smoothing
        far2 = far * far
        for j in range(N):
            if d2[b + j] > far2:
                continue
            r = math.sqrt(max(d2[b + j], 1e-18))
            a = (rmin - r) * inv_len
            if a < -60.0:
                a = -60.0
            w = math.exp(a)
            tot += w
            w /= r  # w' turns o - c_o into the unit normal n_o
            wz = w * zc[b + j]
            x = feat[j]
            y = feat[N + j]
            z = feat[2 * N + j]
            s0 += w
            s1x += w * x
            s1y += w * y
            s1z += w * z
            sz += wz
            szx += wz * x
            szy += wz * y
            szz += wz * z
            if has_velocities:
                vx = velocities[j, 0]
                vy = velocities[j, 1]
                vz = velocities[j, 2]
                sov += w * (x * vx + y * vy + z * vz)
                svx += w * vx
                svy += w * vy
                svz += w * vz
                szvx += wz * vx
                szvy += wz * vy
                szvz += wz * vz
        mx, my, mz = center[i, 0], center[i, 1], center[i, 2]
        ux, uy, uz = axis[i, 0], axis[i, 1], axis[i, 2]
        inv = 1.0 / tot  # softmax normalisation
        wrench[i, 0] = (s1x - s0 * mx - sz * ux) * inv
        wrench[i, 1] = (s1y - s0 * my - sz * uy) * inv
        wrench[i, 2] = (s1z - s0 * mz - sz * uz) * inv
        wrench[i, 3] = (my * s1z - mz * s1y + uy * szz - uz * szy) * inv
        wrench[i, 4] = (mz * s1x - mx * s1z + uz * szx - ux * szz) * inv
        wrench[i, 5] = (mx * s1y - my * s1x + ux * szy - uy * szx) * inv
        if has_velocities:
            mv = mx * svx + my * svy + mz * svz + ux * szvx + uy * szvy + uz * szvz
            rate[i] = (sov - mv) * inv
        # soft minimum d_min - L log(sum e^{-(d - d_min)/L}), to the surface
        distance[i] = near - smoothing * math.log(tot)


@kernel
def _jacobian_rows(wrench: FloatArray, jac: FloatArray, mask: FloatArray, out: FloatArray) -> None:
    """``out = (wrench @ jac) * mask``."""
    for i in range(out.shape[0]):
        w = (wrench[i, 0], wrench[i, 1], wrench[i, 2], wrench[i, 3], wrench[i, 4], wrench[i, 5])
        for c in range(out.shape[1]):
            out[i, c] = wrench_dot(w, jac, c) * mask[i, c]


@kernel
def _approach_rows(
    normal: FloatArray, point: FloatArray, jac: FloatArray, mask: FloatArray, out: FloatArray
) -> None:
    """``out = ([n; c x n] @ jac) * mask`` row by row."""
    for i in range(out.shape[0]):
        w = approach_wrench(
            normal[i, 0], normal[i, 1], normal[i, 2], point[i, 0], point[i, 1], point[i, 2]
        )
        for c in range(out.shape[1]):
            out[i, c] = wrench_dot(w, jac, c) * mask[i, c]


class BodyModel:
    """Capsules on the links of ``kin``'s model; call :meth:`update` once per cycle.

    Args:
        kin: the kinematics whose links carry the capsules (its data is read, never changed).
        config: capsule list, in link frames.
        capacity: the largest point cloud a query accepts.

    Raises:
        ValueError: a capsule's link is not a frame of the model (the message lists them).

    Attributes:
        n: number of capsules.
        links: link name of each capsule.
        joint: (n,) pinocchio joint that moves each capsule (0: fixed to the base).
        movable: (n,) True for capsules some joint moves (only those get avoidance rows).
        fixed: (n,) the complement of ``movable`` (capsules on the base).
        radius: (n,) capsule radii (m).
        half_length: (n,) segment half-lengths (m).
        column_mask: (n, nv) 1.0 where joint ``j`` moves capsule ``i``, else 0.0.
        center: (n, 3) segment centres (m), base frame, valid after :meth:`update`.
        axis: (n, 3) unit segment axes (from ``a`` to ``b``), base frame.
        capsules: ``(center, axis, half_length, radius)``
            (:class:`~skind.model.geometry.Capsules`) as the kernels take them.
        joint_jacobians: (6, nv) live view of pinocchio's joint Jacobians (base frame, spatial
            velocity at the base origin: linear rows first).

    """

    def __init__(
        self, kin: Kinematics, config: BodyConfig | None = None, capacity: int = 512
    ) -> None:
        cfg = config or BodyConfig()
        model = kin.model
        n = len(cfg.capsules)
        self.n = n
        self.capacity = capacity
        self.nv = int(model.nv)
        self.links = tuple(c.link for c in cfg.capsules)
        joints: list[int] = []
        # per capsule [m, u] in its joint's frame
        self._local = np.zeros((n, 6))
        self.half_length = np.zeros(n)
        for i, cap in enumerate(cfg.capsules):
            if not model.existFrame(cap.link):
                raise ValueError(
                    f"body capsule {i}: link {cap.link!r} is not in the model; known frames: "
                    f"{sorted({f.name for f in model.frames})}"
                )
            frame = model.frames[model.getFrameId(cap.link)]
            joints.append(int(frame.parentJoint))
            rot = np.asarray(frame.placement.rotation)
            pos = np.asarray(frame.placement.translation)
            a = rot @ np.asarray(cap.a) + pos
            b = rot @ np.asarray(cap.b) + pos
            length = float(np.linalg.norm(b - a))
            self._local[i, :3] = 0.5 * (a + b)
            self._local[i, 3:] = (b - a) / length if length > 1e-12 else (0.0, 0.0, 1.0)
            self.half_length[i] = 0.5 * length
        self.joint = np.array(joints, dtype=np.int64)
        self.movable = self.joint != 0
        self.fixed = ~self.movable
        self.radius = np.array([c.radius for c in cfg.capsules], dtype=float)
        self.column_mask = np.zeros((n, self.nv))
        for i, j in enumerate(joints):
            for sj in model.supports[j]:
                if sj > 0:
                    idx = int(model.joints[sj].idx_v)
                    self.column_mask[i, idx : idx + int(model.joints[sj].nv)] = 1.0
        self._njoints = int(model.njoints)
        self._mu = np.zeros((n, 6))  # [m, u] per capsule, base frame
        self.center = self._mu[:, :3]
        self.axis = self._mu[:, 3:]
        self._feat = np.zeros(5 * capacity)  # features [o; 1; |o|^2] of the last projection
        self._zc = np.zeros(n * capacity)
        self._d2 = np.zeros(n * capacity)
        #: the capsules and the projection scratch as the kernels take them
        self.capsules = fields(Capsules(self.center, self.axis, self.half_length, self.radius))
        self._proj = fields(Projection(self._feat, self._zc, self._d2))
        self._last_n = 0  # points in the last projection
        self._prox: dict[int, Proximity] = {}
        self.soft = SoftProximity(n)
        self._key = b""
        self._bind(kin)
        self._warm_up()

    def _warm_up(self) -> None:
        """Run every kernel once (compiles, or loads the on-disk cache), then reset the state.

        So that the first control cycle never waits for numba.
        """
        pts = np.zeros((1, 3))
        rows = np.zeros((self.n, self.nv))
        _place(self._placements, self.joint, self._local, self._mu)
        self.project(pts)
        self.distances(pts)
        self.nearest(pts, np.zeros(self.n))
        self.points_inside(pts)
        self.soft_closest(pts, 1.0, pts)
        self.soft_closest(pts, 1.0)
        prox = self.closest(pts, 1)
        self.jacobian_rows(self.soft.wrench, self.column_mask, rows)
        self.approach_rows(prox.normal[:, 0], prox.point[:, 0], self.column_mask, rows)
        self.approach_rows(np.zeros((self.n, 3)), np.zeros((self.n, 3)), self.column_mask, rows)
        self._mu[:] = 0.0
        self._last_n = 0
        self._prox.clear()
        self.soft = SoftProximity(self.n)

    # -- per cycle ---------------------------------------------------------------------------
    def _bind(self, kin: Kinematics) -> None:
        """Attach to ``kin.data``: live views of its joint placements and joint Jacobians.

        The placements are read through :func:`~skind.model.kinematics.placement_view`, or
        copied one element at a time where pinocchio's layout is not confirmed.
        """
        data = kin.data
        self._data: Any = data
        self.joint_jacobians: FloatArray = data.J
        view = placement_view(data.oMi)
        self._views: list[tuple[FloatArray, FloatArray]] | None = None
        if view is not None:
            self._placements: FloatArray = view
        else:
            self._placements = np.zeros((self._njoints, SE3_DOUBLES))
            self._views = [
                (data.oMi[j].rotation, data.oMi[j].translation) for j in range(self._njoints)
            ]

    def update(self, kin: Kinematics) -> None:
        """Recompute the capsules in the base frame from ``kin`` (after ``kin.update``).

        A no-op when ``kin`` still holds the joint positions of the previous call, so the loop
        (for the self-filter) and the controller can both call it in one cycle.
        """
        key = kin.q.tobytes()
        if key == self._key and kin.data is self._data:
            return
        self._key = key
        if kin.data is not self._data:
            self._bind(kin)
        if self._views is not None:
            for j, (rot, pos) in enumerate(self._views):
                self._placements[j, :9] = rot.ravel(order="F")
                self._placements[j, 9:] = pos
        _place(self._placements, self.joint, self._local, self._mu)

    @property
    def a(self) -> FloatArray:
        """(n, 3) first segment ends (m), base frame (a new array)."""
        return np.asarray(self.center - self.half_length[:, None] * self.axis)

    @property
    def b(self) -> FloatArray:
        """(n, 3) second segment ends (m), base frame (a new array)."""
        return np.asarray(self.center + self.half_length[:, None] * self.axis)

    # -- queries ------------------------------------------------------------------------------
    def _points(self, points: FloatArray) -> tuple[FloatArray, int]:
        """``points`` as the kernels take them (C-contiguous float64), and how many."""
        N = len(points)
        if N > self.capacity:
            raise ValueError(f"{N} points exceed the body model's capacity {self.capacity}")
        if points.dtype != np.float64 or not points.flags.c_contiguous:
            points = np.ascontiguousarray(points, dtype=np.float64)
        self._last_n = N
        return points, N

    def project(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Closest-point coordinate and squared segment distance of every point and capsule.

        Args:
            points: (N, 3) points (m), base frame, N <= capacity.

        Returns:
            ``zc`` (n, N): axial coordinate of the closest point ``c = center + zc axis`` (m),
            and ``d2`` (n, N): squared distance ``|o - c|^2`` (m^2). Views of scratch buffers,
            valid until the next query.

        """
        pts, N = self._points(points)
        _project(pts, N, self.capsules, self._proj)
        return self.last_projection

    @property
    def last_projection(self) -> tuple[FloatArray, FloatArray]:
        """``(zc, d2)`` of the last :meth:`project` (also run by every query), until the next.

        :meth:`closest` with ``k > 1`` leaves ``+inf`` in ``d2`` at the points it picked and
        :meth:`distances` turns ``d2`` into the surface distances; the other queries keep it.
        """
        size = self.n * self._last_n
        return (
            self._zc[:size].reshape(self.n, self._last_n),
            self._d2[:size].reshape(self.n, self._last_n),
        )

    def feature_rows(self, N: int) -> FloatArray:
        """(5, N) point features ``[x; y; z; 1; |o|^2]`` of the last :meth:`project` of N points."""
        return self._feat[: 5 * N].reshape(5, N)

    def distances(self, points: FloatArray) -> FloatArray:
        """Surface distance (m) of every point to every capsule: (n, N), negative inside.

        The result is a scratch view, valid until the next query.
        """
        pts, N = self._points(points)
        _distances(pts, N, self.capsules, self._proj)
        return self.last_projection[1]

    def nearest(self, points: FloatArray, out: FloatArray) -> FloatArray:
        """Each capsule's distance (m) to its nearest point, into ``out`` (n,); inf if none."""
        if len(points) == 0:
            out[:] = np.inf
            return out
        pts, N = self._points(points)
        _nearest(pts, N, self.capsules, self._proj, out)
        return out

    def points_inside(self, points: FloatArray, margin: float = 0.0) -> BoolArray:
        """Mask (N,) of the points within ``margin`` (m) of some capsule's surface."""
        if len(points) == 0:
            return np.zeros(0, dtype=bool)
        pts, N = self._points(points)
        return _inside(pts, N, self.capsules, float(margin), self._proj)

    def closest(self, points: FloatArray, k: int = 1) -> Proximity:
        """Find the ``k`` nearest points of every capsule, nearest first.

        Args:
            points: (N, 3) obstacle points (m), base frame.
            k: how many points per capsule.

        Returns:
            A :class:`Proximity` owned by the model, overwritten by the next call with this ``k``.

        """
        prox = self._prox.get(k)
        if prox is None:
            prox = self._prox[k] = Proximity(self.n, k)
        N = len(points)
        kk = min(k, N)
        if kk < k:
            prox.index[:, kk:] = -1
            prox.valid[:, kk:] = False
            prox.distance[:, kk:] = np.inf
        if kk == 0:
            return prox
        pts, N = self._points(points)
        _closest(pts, N, kk, self.capsules, self._proj, prox.arrays)
        return prox

    def soft_closest(
        self,
        points: FloatArray,
        smoothing: float,
        velocities: FloatArray | None = None,
        cutoff: float = np.inf,
    ) -> SoftProximity:
        """Soft-minimum distance of every capsule to the points, with its gradient wrench.

        Args:
            points: (N, 3) obstacle points (m), base frame.
            smoothing: smoothing length ``L`` (m) of the soft minimum.
            velocities: (N, 3) point velocities (m/s); None when they are all zero.
            cutoff: capsules whose soft distance is certainly at least this (nearest point at
                least ``cutoff + L log N`` away) are skipped: ``distance`` ``+inf``, ``wrench``
                and ``rate`` 0 (for callers that ignore capsules beyond ``cutoff``). Capsules
                fixed to the base are always skipped so (no joint moves them); ``nearest`` is
                computed for every capsule.

        Returns:
            :attr:`soft` (see :class:`SoftProximity`), overwritten by the next call.

        """
        soft = self.soft
        if len(points) == 0:
            soft.distance[:] = np.inf
            soft.nearest[:] = np.inf
            soft.wrench[:] = 0.0
            soft.rate[:] = 0.0
            return soft
        pts, N = self._points(points)
        if velocities is None:
            vel, has_vel = pts, False
        else:
            vel, has_vel = velocities, True
            if vel.dtype != np.float64 or not vel.flags.c_contiguous:
                vel = np.ascontiguousarray(vel, dtype=np.float64)
        _soft(
            pts,
            vel,
            has_vel,
            N,
            float(smoothing),
            float(cutoff),
            self.capsules,
            self.movable,
            self._proj,
            soft.arrays,
        )
        return soft

    def jacobian_rows(self, wrench: FloatArray, mask: FloatArray, out: FloatArray) -> FloatArray:
        """Rows ``wrench^T J`` (m/rad) restricted by ``mask``: (M, 6) and (M, nv) -> out (M, nv).

        A wrench ``[n; c x n]`` gives the approach speed ``n^T J_c`` of the body point ``c``.
        """
        _jacobian_rows(wrench, self.joint_jacobians, mask, out)
        return out

    def approach_rows(
        self, normal: FloatArray, point: FloatArray, mask: FloatArray, out: FloatArray
    ) -> FloatArray:
        """Rows ``n^T J_c`` (m/rad) of the approach speed of body points along ``normal``.

        Args:
            normal: (M, 3) unit directions (toward the obstacle), base frame.
            point: (M, 3) body-fixed points ``c`` (m), base frame.
            mask: (M, nv) column mask of the capsule each point belongs to.
            out: (M, nv) rows, written in place.

        Returns:
            ``out``.

        """
        _approach_rows(normal, point, self.joint_jacobians, mask, out)
        return out
