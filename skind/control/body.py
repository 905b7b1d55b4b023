"""The robot body as capsules: control geometry for avoidance and for the self-filter.

A capsule is the set of points within ``radius`` of a segment ``a``-``b`` fixed to a link. For an
obstacle point ``o`` the closest point of the segment is ``c = a + t (b - a)`` with
``t = clamp((o - a)·(b - a) / |b - a|^2, 0, 1)`` (algorithms.md §2), the surface distance is
``d = |o - c| - radius`` and the unit normal ``n = (o - c)/|o - c|`` points toward the obstacle.
Internally a segment is its centre ``m``, unit axis ``u`` and half-length ``h``; with
``z = (o - m)·u`` and ``zc = clamp(z, -h, h)`` the same closest point is ``c = m + zc u`` and
``|o - c|^2 = |o - m|^2 - zc (2 z - zc)``; one matrix product gives ``|o - m|^2`` and ``z`` for
every point and capsule at once.

The point Jacobian at ``c`` comes from the joint Jacobians pinocchio computed in
:meth:`Kinematics.update` (``data.J``: spatial velocities in the base frame, at its origin). A
body-fixed point ``c`` moved by joint ``i`` has velocity ``v_i + w_i x c``, so the approach speed
``n^T J_c qdot`` has the row ``[n; c x n]^T J`` restricted to the joints that move the link. By
the envelope theorem this row is exactly ``-dd/dq``. All arrays are base frame, SI units.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from skind.control.params import BodyConfig
from skind.kinematics import Kinematics
from skind.types import FloatArray, IntArray

BoolArray = NDArray[np.bool_]

#: doubles per pinocchio SE3 in ``data.oMi``: a column-major 3x3 rotation, then the translation.
_SE3_DOUBLES = 12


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

    def __post_init__(self) -> None:
        self.index = np.full((self.n_caps, self.k), -1, dtype=np.int64)
        self.distance = np.full((self.n_caps, self.k), np.inf)
        self.normal = np.zeros((self.n_caps, self.k, 3))
        self.point = np.zeros((self.n_caps, self.k, 3))
        self.valid = np.zeros((self.n_caps, self.k), dtype=bool)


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

    def __post_init__(self) -> None:
        self.distance = np.full(self.n_caps, np.inf)
        self.nearest = np.full(self.n_caps, np.inf)
        self.wrench = np.zeros((self.n_caps, 6))
        self.rate = np.zeros(self.n_caps)


#: The 6x8 matrix taking a capsule's weighted sums [S1 (3), S0, Szo (3), Sz] to its wrench
#: [S1 - S0 m - Sz u; m x S1 + u x Szo]: flat positions of its entries that depend on the
#: capsule's [m, u] (index into that six-vector, sign); the identity block is constant.
_WMAP_POS = np.array([3, 11, 19, 7, 15, 23, 25, 26, 32, 34, 40, 41, 29, 30, 36, 38, 44, 45])
_WMAP_SRC = np.array([0, 1, 2, 3, 4, 5, 2, 1, 2, 0, 1, 0, 5, 4, 5, 3, 4, 3])
_WMAP_SIGN = np.array(
    [
        -1.0,
        -1.0,
        -1.0,
        -1.0,
        -1.0,
        -1.0,
        -1.0,
        1.0,
        1.0,
        -1.0,
        -1.0,
        1.0,
        -1.0,
        1.0,
        1.0,
        -1.0,
        -1.0,
        1.0,
    ]
)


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
        # per capsule, the matrix G with [m, u] = S G for S = [R column-major, p] of its joint
        gmat = np.zeros((n, _SE3_DOUBLES, 6))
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
            m_loc = 0.5 * (a + b)
            u_loc = (b - a) / length if length > 1e-12 else np.array([0.0, 0.0, 1.0])
            self.half_length[i] = 0.5 * length
            for k in range(3):
                for r in range(3):
                    gmat[i, 3 * k + r, r] = m_loc[k]
                    gmat[i, 3 * k + r, 3 + r] = u_loc[k]
            gmat[i, 9:12, :3] = np.eye(3)
        self._gmat = gmat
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
        self._se3 = np.zeros((n, _SE3_DOUBLES))
        self._mu = np.zeros((n, 1, 6))
        self.center = self._mu[:, 0, :3]
        self.axis = self._mu[:, 0, 3:]
        # per capsule the rows [-2 m, |m|^2, 1] and [u, -m·u, 0]: times the point features
        # [o; 1; |o|^2] they give |o - m|^2 and z = (o - m)·u
        self._x = np.zeros((2, n, 5))
        self._x[0, :, 4] = 1.0
        self._xflat = self._x.reshape(2 * n, 5)
        self._xscale = np.array([[[-2.0]], [[1.0]]])
        self._xsign = np.array([[-0.5], [-1.0]])
        self._xprod = np.zeros((2, n, 3))
        self._xdot = np.zeros((2, n))
        self._h = self.half_length[:, None]
        self._neg_h = -self._h
        self._r = self.radius[:, None]
        self._buf_pts = np.zeros(5 * capacity)
        self._ones_n = -1
        self._last = (np.zeros((n, 0)), np.zeros((n, 0)))
        self._buf_sq = np.zeros(3 * capacity)
        self._buf_m = np.zeros(2 * n * capacity)
        self._buf_d2 = np.zeros(n * capacity)
        self._buf_zc = np.zeros(n * capacity)
        self._buf_w = np.zeros(2 * n * capacity)
        self._buf_v = np.zeros(4 * capacity)
        self._rows = np.arange(n)
        self._prox: dict[int, Proximity] = {}
        self.soft = SoftProximity(n)
        self._tot = np.zeros(n)
        self._rmin = np.zeros(n)
        self._keep = np.zeros(n, dtype=bool)
        self._buf_dist = np.zeros(n * capacity)
        self._wrench_k = np.zeros((n, 6))
        self._scale = np.zeros(n)
        self._sums = np.zeros((n, 2, 4))
        self._vsums = np.zeros((n, 2, 4))
        self._wrench_map = np.zeros((n, 6, 8))
        self._wrench_map[:, [0, 1, 2], [0, 1, 2]] = 1.0
        self._wmap_tmp = np.zeros((n, len(_WMAP_POS)))
        self._w = np.zeros((0, 6))
        self._key = b""
        self._bind(kin)

    # -- per cycle ---------------------------------------------------------------------------
    def _bind(self, kin: Kinematics) -> None:
        """Attach to ``kin.data``: live views of its joint placements and joint Jacobians.

        pinocchio keeps ``data.oMi`` as one contiguous vector of SE3 (12 doubles each); when the
        element addresses confirm that layout the placements are read through a single strided
        view, else one element at a time.
        """
        data = kin.data
        self._data: Any = data
        self.joint_jacobians: FloatArray = data.J
        rots = [data.oMi[j].rotation for j in range(self._njoints)]
        poss = [data.oMi[j].translation for j in range(self._njoints)]
        base = int(rots[0].__array_interface__["data"][0])
        step = _SE3_DOUBLES * 8
        contiguous = all(
            int(r.__array_interface__["data"][0]) == base + step * j
            and int(p.__array_interface__["data"][0]) == base + step * j + 72
            and r.flags.f_contiguous
            for j, (r, p) in enumerate(zip(rots, poss, strict=True))
        )
        self._views: list[tuple[FloatArray, FloatArray]] | None = None
        if contiguous:
            ptr = ctypes.cast(base, ctypes.POINTER(ctypes.c_double))
            self._placements: FloatArray = np.ctypeslib.as_array(
                ptr, shape=(self._njoints, _SE3_DOUBLES)
            )
        else:
            self._placements = np.zeros((self._njoints, _SE3_DOUBLES))
            self._views = list(zip(rots, poss, strict=True))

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
        self._placements.take(self.joint, axis=0, out=self._se3)
        np.matmul(self._se3[:, None, :], self._gmat, out=self._mu)
        x = self._x
        mu = self._mu.reshape(self.n, 2, 3).transpose(1, 0, 2)
        np.multiply(mu, self._xscale, out=x[:, :, :3])  # [-2 m; u]
        np.multiply(x[:, :, :3], self.center, out=self._xprod)
        np.add.reduce(self._xprod, axis=2, out=self._xdot)  # [-2 |m|^2; m·u]
        np.multiply(self._xdot, self._xsign, out=x[:, :, 3])

    @property
    def a(self) -> FloatArray:
        """(n, 3) first segment ends (m), base frame (a new array)."""
        return np.asarray(self.center - self.half_length[:, None] * self.axis)

    @property
    def b(self) -> FloatArray:
        """(n, 3) second segment ends (m), base frame (a new array)."""
        return np.asarray(self.center + self.half_length[:, None] * self.axis)

    # -- queries ------------------------------------------------------------------------------
    def project(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Closest-point coordinate and squared segment distance of every point and capsule.

        Args:
            points: (N, 3) points (m), base frame, N <= capacity.

        Returns:
            ``zc`` (n, N): axial coordinate of the closest point ``c = center + zc axis`` (m),
            and ``d2`` (n, N): squared distance ``|o - c|^2`` (m^2; rounding may leave -1e-17
            for a point on the axis). Views of scratch buffers, valid until the next query.

        """
        N = len(points)
        if N > self.capacity:
            raise ValueError(f"{N} points exceed the body model's capacity {self.capacity}")
        n = self.n
        pts = self._buf_pts[: 5 * N].reshape(5, N)  # features [o; 1; |o|^2], contiguous
        pts[:3] = points.T
        if N != self._ones_n:  # the row of ones survives while N stays the same
            pts[3] = 1.0
            self._ones_n = N
        sq = self._buf_sq[: 3 * N].reshape(3, N)
        np.square(pts[:3], out=sq)
        np.add.reduce(sq, axis=0, out=pts[4])
        m = self._buf_m[: 2 * n * N].reshape(2 * n, N)
        np.matmul(self._xflat, pts, out=m)  # [|o - m|^2; z]
        z = m[n:]
        zc = self._buf_zc[: n * N].reshape(n, N)
        np.minimum(z, self._h, out=zc)
        np.maximum(zc, self._neg_h, out=zc)
        d2 = self._buf_d2[: n * N].reshape(n, N)
        np.subtract(z, zc, out=d2)
        d2 += z
        d2 *= zc  # zc (2 z - zc)
        np.subtract(m[:n], d2, out=d2)
        self._last = (zc, d2)
        return zc, d2

    @property
    def last_projection(self) -> tuple[FloatArray, FloatArray]:
        """``(zc, d2)`` of the last :meth:`project` (also run by every query), until the next.

        :meth:`closest` with ``k > 1`` leaves ``+inf`` in ``d2`` at the points it picked and
        :meth:`distances` turns ``d2`` into the surface distances; the other queries keep it.
        """
        return self._last

    def feature_rows(self, N: int) -> FloatArray:
        """(5, N) point features ``[x; y; z; 1; |o|^2]`` of the last :meth:`project` of N points."""
        return self._buf_pts[: 5 * N].reshape(5, N)

    def distances(self, points: FloatArray) -> FloatArray:
        """Surface distance (m) of every point to every capsule: (n, N), negative inside.

        The result is a scratch view, valid until the next query.
        """
        _, d2 = self.project(points)
        np.maximum(d2, 0.0, out=d2)
        np.sqrt(d2, out=d2)
        d2 -= self._r
        return d2

    def nearest(self, points: FloatArray, out: FloatArray) -> FloatArray:
        """Each capsule's distance (m) to its nearest point, into ``out`` (n,); inf if none."""
        if len(points) == 0:
            out[:] = np.inf
            return out
        _, d2 = self.project(points)
        d2.min(axis=1, out=out)
        np.maximum(out, 0.0, out=out)
        np.sqrt(out, out=out)
        out -= self.radius
        return out

    def points_inside(self, points: FloatArray, margin: float = 0.0) -> BoolArray:
        """Mask (N,) of the points within ``margin`` (m) of some capsule's surface."""
        if len(points) == 0:
            return np.zeros(0, dtype=bool)
        _, d2 = self.project(points)
        lim = np.maximum(self.radius + margin, 0.0) ** 2
        return np.asarray(np.any(d2 <= lim[:, None], axis=0))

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
        zc, d2 = self.project(points)
        rows = self._rows
        dsel = prox.distance[:, :kk]
        sel = prox.index[:, :kk]
        for j in range(kk):
            idx = prox.index[:, j]
            d2.argmin(axis=1, out=idx)
            dsel[:, j] = d2[rows, idx]
            if j + 1 < kk:
                d2[rows, idx] = np.inf
        prox.valid[:, :kk] = True
        c = prox.point[:, :kk]
        np.multiply(self.axis[:, None, :], zc[rows[:, None], sel][:, :, None], out=c)
        c += self.center[:, None, :]
        diff = prox.normal[:, :kk]
        np.subtract(points.take(sel, axis=0), c, out=diff)
        # |o - c| from the squared distance; the floor keeps a point on the axis finite
        np.maximum(dsel, 1e-24, out=dsel)
        np.sqrt(dsel, out=dsel)
        diff /= dsel[:, :, None]
        dsel -= self._r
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
        soft, N = self.soft, len(points)
        if N == 0:
            soft.distance[:] = np.inf
            soft.nearest[:] = np.inf
            soft.wrench[:] = 0.0
            soft.rate[:] = 0.0
            return soft
        zc, d2 = self.project(points)
        rmin, near = self._rmin, soft.nearest
        d2.min(axis=1, out=rmin)
        np.maximum(rmin, 1e-18, out=rmin)  # the floor keeps a point on the axis finite
        np.sqrt(rmin, out=rmin)
        np.subtract(rmin, self.radius, out=near)
        # the capsules worth the work: movable, and maybe within the cutoff
        keep = self._keep
        np.less(near, cutoff + smoothing * math.log(N), out=keep)
        keep &= self.movable
        idx = np.flatnonzero(keep)
        k = len(idx)
        soft.distance[:] = np.inf
        soft.wrench[:] = 0.0
        soft.rate[:] = 0.0
        if k == 0:
            return soft
        dist = self._buf_dist[: k * N].reshape(k, N)
        np.take(d2, idx, axis=0, out=dist)
        np.maximum(dist, 1e-18, out=dist)
        np.sqrt(dist, out=dist)  # r_o = |o - c_o|
        wts = self._buf_w[: 2 * k * N].reshape(k, 2, N)  # per capsule: [w'; w' zc]
        w, wz = wts[:, 0], wts[:, 1]
        np.subtract(rmin[idx][:, None], dist, out=w)
        w *= 1.0 / smoothing
        np.maximum(w, -60.0, out=w)  # exp into denormals is ~50x slower; e^-60 weighs nothing
        np.exp(w, out=w)  # softmax numerators, 1 at the nearest point
        tot = self._tot[:k]
        w.sum(axis=1, out=tot)
        w /= dist  # w' = w / r_o turns o - c_o into the unit normal n_o
        np.take(zc, idx, axis=0, out=wz)
        wz *= w
        flat = wts.reshape(2 * k, N)
        sums = self._sums[:k]  # per capsule [sum w' o, sum w', sum w' zc o, sum w' zc]
        np.matmul(flat, self.feature_rows(N)[:4].T, out=sums.reshape(2 * k, 4))
        # wrench = [S1 - S0 m - Sz u; m x S1 + u x Szo] / sum w, one 6x8 matrix per capsule
        mu = self._mu[idx, 0]  # (k, 6): [m, u]
        gmat = self._wrench_map[:k]
        np.multiply(mu[:, _WMAP_SRC], _WMAP_SIGN, out=self._wmap_tmp[:k])
        gmat.reshape(k, 48)[:, _WMAP_POS] = self._wmap_tmp[:k]
        wk = self._wrench_k[:k]
        np.matmul(gmat, sums.reshape(k, 8, 1), out=wk[:, :, None])
        inv = self._scale[:k]
        np.reciprocal(tot, out=inv)
        wk *= inv[:, None]  # softmax normalisation
        soft.wrench[idx] = wk
        if velocities is not None:
            # sum w n·v = (sum w' o·v - m·(sum w' v) - u·(sum w' zc v)) / sum w
            vf = self._buf_v[: 4 * N].reshape(4, N)  # features [v; o·v]
            vf[:3] = velocities.T
            prod = self._buf_sq[: 3 * N].reshape(3, N)
            np.multiply(self.feature_rows(N)[:3], vf[:3], out=prod)
            np.add.reduce(prod, axis=0, out=vf[3])
            vs = self._vsums[:k]
            np.matmul(flat, vf.T, out=vs.reshape(2 * k, 4))
            rk = np.einsum("ijk,ijk->i", mu.reshape(k, 2, 3), vs[:, :, :3])
            np.subtract(vs[:, 0, 3], rk, out=rk)
            rk *= inv
            soft.rate[idx] = rk
        # soft minimum d_min - L log(sum e^{-(d - d_min)/L}), to the surface
        np.log(tot, out=tot)
        tot *= -smoothing
        tot += near[idx]
        soft.distance[idx] = tot
        return soft

    def jacobian_rows(self, wrench: FloatArray, mask: FloatArray, out: FloatArray) -> FloatArray:
        """Rows ``wrench^T J`` (m/rad) restricted by ``mask``: (M, 6) and (M, nv) -> out (M, nv).

        A wrench ``[n; c x n]`` gives the approach speed ``n^T J_c`` of the body point ``c``.
        """
        np.dot(wrench, self.joint_jacobians, out=out)
        out *= mask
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
        M = len(normal)
        if self._w.shape[0] != M:
            self._w = np.zeros((M, 6))
        w = self._w
        w[:, :3] = normal
        cx, cy, cz = point[:, 0], point[:, 1], point[:, 2]
        nx, ny, nz = normal[:, 0], normal[:, 1], normal[:, 2]
        np.multiply(cy, nz, out=w[:, 3])
        w[:, 3] -= cz * ny
        np.multiply(cz, nx, out=w[:, 4])
        w[:, 4] -= cx * nz
        np.multiply(cx, ny, out=w[:, 5])
        w[:, 5] -= cy * nx
        return self.jacobian_rows(w, mask, out)
