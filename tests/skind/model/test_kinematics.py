"""Kinematics: FK against the seed's DH table 3.1, Jacobians against finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from skind.config import PANDA_Q_MAX, PANDA_Q_MIN, RobotConfig
from skind.model.kinematics import Kinematics

# Seed table 3.1 (Craig's modified DH): a (m), d (m), alpha (rad) per joint, then the flange.
DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
]
FLANGE_D = 0.107


def _mdh(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """T = Rx(alpha) Tx(a) Rz(theta) Tz(d)."""
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -d * sa],
            [st * sa, ct * sa, ca, d * ca],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def dh_flange(q: np.ndarray) -> np.ndarray:
    T: np.ndarray = np.eye(4)
    for (a, d, alpha), theta in zip(DH, q, strict=True):
        T = T @ _mdh(a, d, alpha, theta)
    T = T @ _mdh(0.0, FLANGE_D, 0.0, 0.0)
    return T


def random_q(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(np.array(PANDA_Q_MIN), np.array(PANDA_Q_MAX))


def test_flange_matches_dh_table(kin: Kinematics) -> None:
    rng = np.random.default_rng(1)
    flange = kin.frame_id("panda_link8")
    for _ in range(50):
        q = random_q(rng)
        kin.update(q)
        T = kin.frame_transform(flange)
        np.testing.assert_allclose(T, dh_flange(q), atol=1e-9)


def test_tool_is_0_1034_beyond_flange_along_its_z(kin: Kinematics) -> None:
    rng = np.random.default_rng(2)
    flange = kin.frame_id("panda_link8")
    for _ in range(10):
        kin.update(random_q(rng))
        p_f, R_f = kin.frame_pose(flange)
        p, _ = kin.tool_pose()
        np.testing.assert_allclose(p, p_f + 0.1034 * R_f[:, 2], atol=1e-12)


def test_ready_pose_matches_franka(kin: Kinematics) -> None:
    kin.update(np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]))
    p, _ = kin.tool_pose()
    np.testing.assert_allclose(p, [0.307, 0.0, 0.487], atol=2e-3)


def _fd_position(
    kin: Kinematics, fid: int, q: np.ndarray, point_local: np.ndarray | None, h: float = 1e-6
) -> np.ndarray:
    J = np.zeros((3, kin.nq))
    for i in range(kin.nq):
        pts = []
        for s in (+1, -1):
            dq = q.copy()
            dq[i] += s * h
            kin.update(dq)
            p, R = kin.frame_pose(fid)
            pts.append(p + (R @ point_local if point_local is not None else 0.0))
        J[:, i] = (pts[0] - pts[1]) / (2 * h)
    kin.update(q)
    return J


def test_tool_jacobian_matches_finite_differences(kin: Kinematics) -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = random_q(rng)
        kin.update(q)
        J = kin.tool_jacobian().copy()
        np.testing.assert_allclose(J[:3], _fd_position(kin, kin.tool_id, q, None), atol=1e-6)
        # angular part: R(q + h e_i) R(q)^T ~ I + [w]x h
        _, R0 = kin.tool_pose()
        R0 = R0.copy()
        for i in range(kin.nq):
            dq = q.copy()
            dq[i] += 1e-7
            kin.update(dq)
            _, R1 = kin.tool_pose()
            W = (R1 @ R0.T - np.eye(3)) / 1e-7
            np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], J[3:, i], atol=1e-5)
        kin.update(q)


@pytest.mark.parametrize("link", ["panda_link3", "panda_link5", "panda_link7"])
def test_point_jacobian_any_point_on_any_link(kin: Kinematics, link: str) -> None:
    rng = np.random.default_rng(4)
    fid = kin.frame_id(link)
    for _ in range(10):
        q = random_q(rng)
        kin.update(q)
        local = rng.uniform(-0.1, 0.1, 3)
        p_f, R_f = kin.frame_pose(fid)
        point = p_f + R_f @ local
        Jp = kin.point_jacobian(fid, point)
        np.testing.assert_allclose(Jp, _fd_position(kin, fid, q, local), atol=1e-6)


def test_manipulability_is_sqrt_det_jjt(kin: Kinematics) -> None:
    rng = np.random.default_rng(5)
    kin.update(random_q(rng))
    J = kin.tool_jacobian()
    assert kin.manipulability(J) == pytest.approx(np.sqrt(np.linalg.det(J @ J.T)))
    # at a singular configuration (arm stretched straight up) the 6D manipulability vanishes
    kin.update(np.zeros(7))
    assert kin.manipulability() < 1e-6


def test_unknown_joint_or_link_is_named() -> None:
    r = RobotConfig()
    with pytest.raises(ValueError, match="panda_joint9"):
        Kinematics(r.urdf, (*r.joints[:6], "panda_joint9"))
    with pytest.raises(ValueError, match="no_such_link"):
        Kinematics(r.urdf, r.joints, tool_link="no_such_link")


def test_placement_view_is_a_live_view_of_every_se3(kin: Kinematics) -> None:
    from skind.model.kinematics import SE3_DOUBLES, placement_view

    joints, frames = placement_view(kin.data.oMi), placement_view(kin.data.oMf)
    assert joints is not None and frames is not None
    assert joints.shape == (kin.model.njoints, SE3_DOUBLES)
    assert frames.shape == (kin.model.nframes, SE3_DOUBLES)
    rng = np.random.default_rng(7)
    for _ in range(3):
        kin.update(rng.uniform(PANDA_Q_MIN, PANDA_Q_MAX))  # the views follow, never rebuilt
        for view, placements in ((joints, kin.data.oMi), (frames, kin.data.oMf)):
            for k, se3 in enumerate(placements):
                np.testing.assert_array_equal(view[k, :9].reshape(3, 3, order="F"), se3.rotation)
                np.testing.assert_array_equal(view[k, 9:], se3.translation)


def test_placement_view_refuses_what_is_not_one_block(kin: Kinematics) -> None:
    from skind.model.kinematics import placement_view

    copies = [kin.data.oMf[k].copy() for k in range(3)]  # separate objects, no common block
    assert placement_view(copies) is None
    assert placement_view([]) is None
