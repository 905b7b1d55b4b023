"""The shared capsule primitives against brute force and the kinematics' point Jacobian."""

from __future__ import annotations

import numpy as np
import pytest

from hal.jit import fields
from skind.model.geometry import (
    Capsules,
    approach_wrench,
    closest_on_segment,
    lowest_end,
    wrench_dot,
)
from skind.model.kinematics import Kinematics


def test_closest_on_segment_is_the_nearest_sampled_point() -> None:
    rng = np.random.default_rng(3)
    t = np.linspace(-1.0, 1.0, 20001)
    for _ in range(200):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        h = rng.uniform(0.0, 0.3)
        d = rng.normal(0.0, 0.3, 3)  # offset of the point from the segment's centre
        zc, d2 = closest_on_segment(d[0], d[1], d[2], u[0], u[1], u[2], h)
        samples = (t * h)[:, None] * u  # points of the segment
        dist2 = ((d - samples) ** 2).sum(axis=1)
        k = int(np.argmin(dist2))
        assert abs(zc) <= h
        assert zc == pytest.approx(t[k] * h, abs=2 * h / 20000 + 1e-15)
        assert d2 == pytest.approx(dist2[k], abs=1e-7)
        assert d2 <= dist2.min() + 1e-15  # never above any sampled point


def test_lowest_end_is_the_lowest_point_of_the_segment() -> None:
    rng = np.random.default_rng(4)
    n = 50
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    axis[0] = (0.0, 0.0, 1.0)  # vertical, either way
    axis[1] = (0.0, 0.0, -1.0)
    axis[2] = (1.0, 0.0, 0.0)  # horizontal: both ends are lowest
    center = rng.normal(0.0, 0.5, (n, 3))
    half = rng.uniform(0.0, 0.2, n)
    caps = fields(Capsules(center, axis, half, rng.uniform(0.01, 0.1, n)))
    t = np.linspace(-1.0, 1.0, 101)
    for i in range(n):
        s, z = lowest_end(caps, i)
        assert abs(s) == half[i]
        assert z == pytest.approx(center[i, 2] + s * axis[i, 2], abs=0.0)
        assert z <= (center[i, 2] + t * half[i] * axis[i, 2]).min() + 1e-15


def test_the_approach_row_is_the_point_jacobian_along_the_normal(kin: Kinematics) -> None:
    rng = np.random.default_rng(5)
    jac = np.asarray(kin.data.J)
    for link in ("panda_link3", "panda_link5", "panda_link7"):
        fid = kin.frame_id(link)
        p_f, R_f = kin.frame_pose(fid)
        c = p_f + R_f @ rng.normal(0.0, 0.05, 3)  # a point on the link
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        w = approach_wrench(n[0], n[1], n[2], c[0], c[1], c[2])
        np.testing.assert_array_equal(w[:3], n)
        np.testing.assert_allclose(w[3:], np.cross(c, n), rtol=0, atol=1e-15)
        row = np.array([wrench_dot(w, jac, col) for col in range(kin.nq)])
        # joints beyond the link do not move it: the body model masks them out
        moving = [kin.link_joint(link) > j for j in range(kin.nq)]
        want = n @ kin.point_jacobian(fid, c)
        np.testing.assert_allclose(row[moving], want[moving], rtol=1e-10, atol=1e-12)
