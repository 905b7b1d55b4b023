"""The joint-space kernels of the ``none`` and ``flacco`` commands (numba, see :mod:`hal.jit`).

* the joint-velocity box (:class:`~skind.control.base.JointVelocityBox`), :class:`Box`;
* the damped least-squares solve and one ``none`` command (:mod:`skind.control.ik`),
  :class:`DampedLs`;
* the ``flacco`` command: bounded centring, the solve, Saturation in the Null Space.

Arrays are float64; nothing here allocates but :func:`sns`. Systems are solved by
:func:`skind.model.linalg.lu_solve`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from hal.jit import kernel
from hal.types import FloatArray
from skind.model.linalg import lu_solve

#: damping floor: keeps ``J J^T + lambda I`` invertible at an exact singularity when lambda0 = 0,
#: small enough that the null-space leakage ``|J N qdot0|`` stays far below 1e-9.
LAMBDA_FLOOR = 1e-12

#: bound violation (rad/s) the SNS loop tolerates before it saturates a joint.
SNS_TOLERANCE = 1e-9

#: :func:`flacco_command` outcomes besides 0 (a command in ``out``)
SOLVE_FAILED = 1
SINGULAR = 2
NOT_FINITE = 3


class Box(NamedTuple):
    """A :class:`~skind.control.base.JointVelocityBox` as the kernels read it."""

    #: (5, n) rows ``[q_max; q_min; 2 A; V; 1/V]``
    table: FloatArray
    #: ``1/T`` (1/s)
    inv_period: float
    #: (2, n) rows ``[lo; hi]`` (rad/s), written by :func:`box_update`
    bounds: FloatArray


class DampedLs(NamedTuple):
    """The damped least-squares parameters of :class:`~skind.control.ik.IkController`."""

    #: (n,) joint-range centres (rad)
    q_mid: FloatArray
    #: (n,) ``qdot0 = null_scale (q - q_mid)`` (1/s)
    null_scale: FloatArray
    #: damping ``lambda0``
    lambda0: float
    #: manipulability below which the damping acts
    w0: float


class Scratch(NamedTuple):
    """Buffers of one solve for a task of size m."""

    #: (n,) the null-space velocity
    q0: FloatArray
    #: (m, m) the system matrix
    A: FloatArray
    #: (m,) the right-hand side
    r: FloatArray


# -- the joint-velocity box --------------------------------------------------------------------


@kernel
def box_update(q: FloatArray, box: Box) -> None:
    """:meth:`JointVelocityBox.update` on its ``table`` and ``bounds`` (a compiled kernel).

    Per joint and side the smallest of the one-period reach ``dist/T``, the stopping bound
    ``sqrt(2 A dist)`` and ``V``, with ``dist`` the distance to the limit clamped at 0.
    """
    table, inv_period, bounds = box
    for c in range(q.shape[0]):
        for side in range(2):
            dist = table[0, c] - q[c] if side == 0 else q[c] - table[1, c]
            if dist < 0.0:  # outside a limit: 0, so the bound is 0
                dist = 0.0
            b = min(dist * inv_period, math.sqrt(dist * table[2, c]), table[3, c])
            if side == 0:
                bounds[1, c] = b
            else:
                bounds[0, c] = -b


@kernel
def box_saturate(v: FloatArray, box: Box) -> None:
    """:meth:`JointVelocityBox.saturate` on its ``table`` and ``bounds`` (a compiled kernel)."""
    table, _, bounds = box
    peak = 0.0
    for c in range(v.shape[0]):
        r = abs(v[c]) * table[4, c]
        if r > peak:
            peak = r
    if peak > 1.0:
        s = 1.0 / peak
        for c in range(v.shape[0]):
            v[c] *= s
    for c in range(v.shape[0]):
        if v[c] > bounds[1, c]:
            v[c] = bounds[1, c]
        if v[c] < bounds[0, c]:
            v[c] = bounds[0, c]


# -- damped least squares ---------------------------------------------------------------------


@kernel
def _damping(lambda0: float, w0: float, w: float) -> float:
    """Lambda for manipulability ``w``: ``lambda0 (1 - w/w0)^2`` below ``w0``, plus the floor."""
    lam = lambda0 * (1.0 - w / w0) ** 2 if w < w0 else 0.0
    return lam + LAMBDA_FLOOR


@kernel
def solve_damped(
    J: FloatArray,
    xdot: FloatArray,
    q_null: FloatArray,
    lambda0: float,
    w0: float,
    A: FloatArray,
    r: FloatArray,
    out: FloatArray,
) -> tuple[bool, float, float]:
    """``out = q_null + J^T (J J^T + lambda I)^-1 (xdot - J q_null)`` (a compiled kernel).

    ``A`` (m, m) and ``r`` (m,) are scratch. Returns (the result is finite, manipulability
    ``sqrt(det(J J^T))``, lambda). The 3x3 system (position task) is solved with the symmetric
    adjugate; larger ones by :func:`~skind.model.linalg.lu_solve`, whose pivots also give the
    determinant; an exactly singular matrix fails.
    """
    m, n = J.shape
    for i in range(m):
        acc = 0.0
        for c in range(n):
            acc += J[i, c] * q_null[c]
        r[i] = xdot[i] - acc
        for k in range(m):
            acc = 0.0
            for c in range(n):
                acc += J[i, c] * J[k, c]
            A[i, k] = acc
    if m == 3:
        a, b, c, d, e, f = A[0, 0], A[0, 1], A[0, 2], A[1, 1], A[1, 2], A[2, 2]
        det = a * (d * f - e * e) - b * (b * f - c * e) + c * (b * e - c * d)
        w = math.sqrt(det) if det > 0.0 else 0.0
        lam = _damping(lambda0, w0, w)
        a += lam
        d += lam
        f += lam
        c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
        c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
        det = a * c00 + b * c01 + c * c02
        if not det > 0.0:
            return False, w, lam
        r0, r1, r2 = r[0], r[1], r[2]
        inv = 1.0 / det
        r[0] = (c00 * r0 + c01 * r1 + c02 * r2) * inv
        r[1] = (c01 * r0 + c11 * r1 + c12 * r2) * inv
        r[2] = (c02 * r0 + c12 * r1 + c22 * r2) * inv
    else:
        R = r.reshape((m, 1))
        _, det = lu_solve(A, R[:, :0])  # det(J J^T); A is overwritten by its factors
        if det < 0.0:
            det = 0.0
        w = math.sqrt(det)
        lam = _damping(lambda0, w0, w)
        for i in range(m):
            for k in range(m):
                acc = 0.0
                for c in range(n):
                    acc += J[i, c] * J[k, c]
                A[i, k] = acc
            A[i, i] += lam
        if not lu_solve(A, R)[0]:
            return False, w, lam
    total = 0.0
    for c in range(n):
        acc = 0.0
        for i in range(m):
            acc += J[i, c] * r[i]
        out[c] = acc + q_null[c]
        total += out[c]
    return math.isfinite(total), w, lam


@kernel
def ik_command(
    J: FloatArray,
    xdot: FloatArray,
    q: FloatArray,
    ls: DampedLs,
    box: Box,
    scratch: Scratch,
    out: FloatArray,
) -> tuple[bool, float, float]:
    """One :meth:`IkController.compute` after the Jacobian: centring, solve, box, saturation."""
    q_mid, null_scale, lambda0, w0 = ls
    q0, A, r = scratch
    for c in range(q.shape[0]):
        q0[c] = (q[c] - q_mid[c]) * null_scale[c]
    ok, w, lam = solve_damped(J, xdot, q0, lambda0, w0, A, r, out)
    if ok:
        box_update(q, box)
        box_saturate(out, box)
    return ok, w, lam


# -- flacco ----------------------------------------------------------------------------------


@kernel
def flacco_start(
    q: FloatArray,
    box: Box,
    lo: FloatArray,
    hi: FloatArray,
    xdot: FloatArray,
    xd: FloatArray,
    repulsion: FloatArray,
) -> None:
    """The box at ``q`` as the first ``lo``/``hi``, the task twist into ``xd``, no repulsion."""
    box_update(q, box)
    bounds = box[2]
    for c in range(q.shape[0]):
        lo[c] = bounds[0, c]
        hi[c] = bounds[1, c]
    for i in range(xd.shape[0]):
        xd[i] = xdot[i]
    for i in range(3):
        repulsion[i] = 0.0


@kernel
def flacco_command(
    J: FloatArray,
    xd: FloatArray,
    q: FloatArray,
    ls: DampedLs,
    lo: FloatArray,
    hi: FloatArray,
    scratch: Scratch,
    out: FloatArray,
) -> tuple[int, float, float, float, int]:
    """Centring clipped to the bounds, the damped IK, then SNS if it leaves the bounds.

    Returns (0 or one of ``SOLVE_FAILED``, ``SINGULAR``, ``NOT_FINITE``, manipulability,
    lambda, task scale, saturated joints).
    """
    q_mid, null_scale, lambda0, w0 = ls
    q0, A, r = scratch
    n = q.shape[0]
    for c in range(n):
        v = (q[c] - q_mid[c]) * null_scale[c]
        if v > hi[c]:
            v = hi[c]
        if v < lo[c]:
            v = lo[c]
        q0[c] = v
    # SNS, first pass: all joints free (this is the IK with the bounded secondary task)
    ok, w, lam = solve_damped(J, xd, q0, lambda0, w0, A, r, out)
    if not ok:
        return SOLVE_FAILED, w, lam, 1.0, 0
    inside = True
    for c in range(n):
        if not (out[c] <= hi[c] + SNS_TOLERANCE and out[c] >= lo[c] - SNS_TOLERANCE):
            inside = False
    if inside:
        for c in range(n):
            out[c] = min(max(out[c], lo[c]), hi[c])
        return 0, w, lam, 1.0, 0
    status, scale, saturated = sns(J, xd, q0, lo, hi, lam, out)
    if status != 0:
        return SINGULAR, w, lam, scale, saturated
    for c in range(n):
        if not math.isfinite(out[c]):
            return NOT_FINITE, w, lam, scale, saturated
    return 0, w, lam, scale, saturated


@kernel
def sns(
    J: FloatArray,
    xd: FloatArray,
    q_null: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    damping: float,
    out: FloatArray,
) -> tuple[int, float, int]:
    """:func:`skind.control.flacco.sns`: (0, or 1 if a system is singular; scale; saturated)."""
    m, n = J.shape
    W = np.ones(n)
    qn = np.empty(n)
    for c in range(n):
        qn[c] = min(max(q_null[c], lo[c]), hi[c])
    best_s = 0.0
    best_w = W.copy()
    best_qn = qn.copy()
    a = np.empty(n)
    b = np.empty(n)
    qd = np.empty(n)
    A = np.empty((m, m))
    R = np.empty((m, 2))
    scale, saturated = 1.0, 0
    done = False
    for _ in range(n + 1):
        if not _sns_parts(J, W, xd, qn, damping, A, R, a, b):
            return 1, 0.0, 0
        leaves = False
        for c in range(n):
            qd[c] = a[c] + b[c]
            if qd[c] > hi[c] + SNS_TOLERANCE or qd[c] < lo[c] - SNS_TOLERANCE:
                leaves = True
        if not leaves:
            out[:] = qd
            done = True
            break
        s, j = _task_scale(a, b, lo, hi)
        if s > best_s:
            best_s = s
            best_w[:] = W
            best_qn[:] = qn
        W[j] = 0.0
        qn[j] = hi[j] if qd[j] > hi[j] else lo[j]
        saturated += 1
        if int(W.sum()) < m:
            scale = best_s
            if not _sns_parts(J, best_w, xd, best_qn, damping, A, R, a, b):
                return 1, 0.0, 0
            for c in range(n):
                out[c] = scale * a[c] + b[c]
            saturated = int(n - best_w.sum())
            done = True
            break
    if not done:  # pragma: no cover - n + 1 passes always end in one of the branches above
        out[:] = 0.0
        scale = 0.0
    for c in range(n):
        out[c] = min(max(out[c], lo[c]), hi[c])
    return 0, scale, saturated


@kernel
def _sns_parts(
    J: FloatArray,
    W: FloatArray,
    xd: FloatArray,
    qn: FloatArray,
    damping: float,
    A: FloatArray,
    R: FloatArray,
    a: FloatArray,
    b: FloatArray,
) -> bool:
    """``a = (JW)# xd`` and ``b = qn - (JW)# J qn`` (so ``qdot = s a + b``); False if singular.

    ``A`` (m, m) and ``R`` (m, 2) are scratch.
    """
    m, n = J.shape
    for i in range(m):
        acc = 0.0
        for c in range(n):
            acc += J[i, c] * qn[c]
        R[i, 0] = xd[i]
        R[i, 1] = acc
        for k in range(m):
            acc = 0.0
            for c in range(n):
                acc += (J[i, c] * W[c]) * (J[k, c] * W[c])
            A[i, k] = acc
        A[i, i] += damping
    if not lu_solve(A, R)[0]:
        return False
    for c in range(n):
        p0 = 0.0
        p1 = 0.0
        for i in range(m):
            jw = J[i, c] * W[c]
            p0 += jw * R[i, 0]
            p1 += jw * R[i, 1]
        a[c] = p0
        b[c] = qn[c] - p1
    return True


@kernel
def _task_scale(a: FloatArray, b: FloatArray, lo: FloatArray, hi: FloatArray) -> tuple[float, int]:
    """Largest ``s`` in [0, 1] with ``lo <= s a + b <= hi``, and the most critical joint."""
    n = a.shape[0]
    j = 0
    s_max = math.inf
    s_min = -math.inf
    for c in range(n):
        if a[c] > 1e-12:
            up = (hi[c] - b[c]) / a[c]
            down = (lo[c] - b[c]) / a[c]
        elif a[c] < -1e-12:
            up = (lo[c] - b[c]) / a[c]
            down = (hi[c] - b[c]) / a[c]
        else:
            up = math.inf
            down = -math.inf
        if up < s_max:
            s_max = up
            j = c
        if down > s_min:
            s_min = down
    if s_min > s_max or s_max < 0.0 or s_min > 1.0:
        # no scale fits: saturate the joint that violates most
        worst = 0
        peak = -math.inf
        for c in range(n):
            v = max(b[c] + a[c] - hi[c], lo[c] - b[c] - a[c])
            if v > peak:
                worst = c
                peak = v
        return 0.0, worst
    return min(s_max, 1.0), j
