"""Capsule geometry for the compiled kernels: the one closest-point projection and approach row.

A capsule is the set of points within ``radius`` of a segment given by its centre ``m``, unit
axis ``u`` and half-length ``h`` (base frame, m). For a point ``o`` with offset ``d = o - m``,
the closest point of the segment is ``c = m + zc u`` with ``zc = clamp(d·u, -h, h)``, the
squared distance to the segment ``d2 = |d - zc u|^2`` and the surface distance
``sqrt(d2) - radius`` (negative inside). Every capsule query of the body model, the floor points
and the localizer's self filter is this projection.

The approach speed of a body-fixed point ``c`` along a unit direction ``n`` is ``w^T J qdot``
with the wrench ``w = [n; c x n]`` and ``J`` pinocchio's joint Jacobians (spatial velocities in
the base frame, at its origin): a point moved by joint ``i`` has velocity ``v_i + w_i x c``.
"""

from __future__ import annotations

from typing import NamedTuple

from hal.jit import kernel
from hal.types import FloatArray

__all__ = [
    "Capsules",
    "Projection",
    "approach_wrench",
    "closest_on_segment",
    "lowest_end",
    "wrench_dot",
]


class Capsules(NamedTuple):
    """The capsules in the base frame, as the kernels read them (views, updated in place)."""

    #: (n, 3) segment centres ``m`` (m)
    center: FloatArray
    #: (n, 3) unit segment axes ``u``
    axis: FloatArray
    #: (n,) segment half-lengths ``h`` (m)
    half_length: FloatArray
    #: (n,) radii (m)
    radius: FloatArray


class Projection(NamedTuple):
    """Scratch of one projection of N points onto n capsules (flat, capsule-major)."""

    #: (5 capacity,) point features ``[x; y; z; 1; |o|^2]``, rows of N
    feat: FloatArray
    #: (n capacity,) axial coordinates ``zc`` of the closest points (m)
    zc: FloatArray
    #: (n capacity,) squared distances ``d2`` to the segments (m^2)
    d2: FloatArray


@kernel
def closest_on_segment(
    dx: float, dy: float, dz: float, ux: float, uy: float, uz: float, h: float
) -> tuple[float, float]:
    """``(zc, d2)`` of the offset ``d = o - m`` from a segment with unit axis ``u``, half ``h``."""
    zc = min(max(dx * ux + dy * uy + dz * uz, -h), h)
    ex = dx - zc * ux
    ey = dy - zc * uy
    ez = dz - zc * uz
    return zc, ex * ex + ey * ey + ez * ez


@kernel
def lowest_end(caps: Capsules, i: int) -> tuple[float, float]:
    """Capsule ``i``'s lowest segment end: its ``zc`` and its height ``z`` (m, base frame).

    No point of a segment is lower than the end its axis points away from; the capsule's lowest
    surface point is ``radius`` below it.
    """
    center, axis, half_length, _ = caps
    s = -half_length[i] if axis[i, 2] >= 0.0 else half_length[i]
    return s, center[i, 2] + s * axis[i, 2]


@kernel
def approach_wrench(
    nx: float, ny: float, nz: float, cx: float, cy: float, cz: float
) -> tuple[float, float, float, float, float, float]:
    """The wrench ``[n; c x n]`` of the body point ``c`` (m) and direction ``n``, base frame."""
    return nx, ny, nz, cy * nz - cz * ny, cz * nx - cx * nz, cx * ny - cy * nx


@kernel
def wrench_dot(
    w: tuple[float, float, float, float, float, float], jac: FloatArray, c: int
) -> float:
    """``w^T J[:, c]``: the rate (m/rad) joint ``c`` gives the wrench's approach speed."""
    acc: float = (
        w[0] * jac[0, c]
        + w[1] * jac[1, c]
        + w[2] * jac[2, c]
        + w[3] * jac[3, c]
        + w[4] * jac[4, c]
        + w[5] * jac[5, c]
    )
    return acc
