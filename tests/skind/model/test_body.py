"""The capsule body model: geometry, closest points, damper rows and mesh containment."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from hal.types import FloatArray
from skind.config import PANDA_CAPSULES, BodyConfig, CapsuleConfig, JointLimits
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics, resolve_urdf, rpy_matrix
from tests.support import SIM_URDF, random_q, sphere_points


def segment_closest(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """algorithms.md §2: t = clamp((p - a)·(b - a)/|b - a|^2, 0, 1), c = a + t (b - a)."""
    ab = b - a
    t = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.asarray(a + t * ab)


def brute_distance(p: FloatArray, a: FloatArray, b: FloatArray) -> float:
    """Distance from p to the segment by dense sampling (independent of any formula)."""
    s = np.linspace(0.0, 1.0, 20001)[:, None]
    return float(np.min(np.linalg.norm(a + s * (b - a) - p, axis=1)))


def single_capsule_body(
    kin: Kinematics, a: tuple[float, float, float], b: tuple[float, float, float], radius: float
) -> BodyModel:
    """A body of one capsule on the base link (identity placement), for geometry tests."""
    cfg = BodyConfig(capsules=(CapsuleConfig(link="panda_link0", a=a, b=b, radius=radius),))
    body = BodyModel(kin, cfg)
    body.update(kin)
    return body


def test_capsule_ends_follow_the_link_frames(kin: Kinematics, limits: JointLimits) -> None:
    rng = np.random.default_rng(1)
    body = BodyModel(kin)
    for _ in range(5):
        kin.update(random_q(rng, limits))
        body.update(kin)
        for i, cap in enumerate(PANDA_CAPSULES):
            p, R = kin.frame_pose(kin.frame_id(cap.link))
            np.testing.assert_allclose(body.a[i], R @ np.array(cap.a) + p, atol=1e-12)
            np.testing.assert_allclose(body.b[i], R @ np.array(cap.b) + p, atol=1e-12)


def test_closest_point_is_a_plus_t_b_minus_a_not_a_plus_t_b(kin: Kinematics) -> None:
    """Regression (algorithms.md §9 #4): the Flacco C++ port used A + tB."""
    a, b = (0.3, -0.2, 0.5), (0.5, 0.1, 0.4)
    body = single_capsule_body(kin, a, b, 0.05)
    A, B = np.array(a), np.array(b)
    p = np.array([[0.45, 0.2, 0.7]])
    prox = body.closest(p, 1)
    c = prox.point[0, 0]
    np.testing.assert_allclose(c, segment_closest(p[0], A, B), atol=1e-12)
    t = (p[0] - A) @ (B - A) / ((B - A) @ (B - A))
    assert np.linalg.norm(c - (A + t * B)) > 0.1  # the defect gives a point far off the segment
    assert prox.distance[0, 0] == pytest.approx(brute_distance(p[0], A, B) - 0.05, abs=1e-6)
    n = prox.normal[0, 0]
    np.testing.assert_allclose(n, (p[0] - c) / np.linalg.norm(p[0] - c), atol=1e-12)


def test_distances_match_the_segment_formula_including_the_ends(
    kin: Kinematics, limits: JointLimits
) -> None:
    rng = np.random.default_rng(2)
    body = BodyModel(kin)
    for _ in range(3):
        kin.update(random_q(rng, limits))
        body.update(kin)
        pts = rng.normal([0.3, 0.0, 0.5], 0.4, size=(200, 3))
        d = body.distances(pts).copy()
        A, B = body.a, body.b
        for i in range(body.n):
            ref = [np.linalg.norm(p - segment_closest(p, A[i], B[i])) for p in pts]
            np.testing.assert_allclose(d[i], np.array(ref) - body.radius[i], atol=1e-9)
        prox = body.closest(pts, 2)
        order = np.argsort(d, axis=1)
        np.testing.assert_array_equal(prox.index[:, 0], order[:, 0])
        np.testing.assert_allclose(
            prox.distance[:, 0], d[np.arange(body.n), order[:, 0]], atol=1e-9
        )
        np.testing.assert_allclose(
            prox.distance[:, 1], d[np.arange(body.n), order[:, 1]], atol=1e-9
        )
        for i in range(body.n):
            for j in range(2):
                o = pts[prox.index[i, j]]
                c = segment_closest(o, A[i], B[i])
                np.testing.assert_allclose(prox.point[i, j], c, atol=1e-9)
                np.testing.assert_allclose(np.linalg.norm(prox.normal[i, j]), 1.0, atol=1e-9)


def test_closest_with_fewer_points_than_k_and_with_none(kin: Kinematics) -> None:
    body = BodyModel(kin)
    body.update(kin)
    prox = body.closest(np.array([[0.5, 0.0, 0.5]]), 2)
    assert prox.valid[:, 0].all() and not prox.valid[:, 1].any()
    assert np.isinf(prox.distance[:, 1]).all() and (prox.index[:, 1] == -1).all()
    prox = body.closest(np.zeros((0, 3)), 2)
    assert not prox.valid.any() and np.isinf(prox.distance).all()


def test_points_inside_is_the_self_filter(kin: Kinematics) -> None:
    body = BodyModel(kin)
    body.update(kin)
    centers = body.center.copy()
    far = np.array([[2.0, 2.0, 2.0]])
    mask = body.points_inside(np.vstack([centers, far]))
    assert mask[:-1].all() and not mask[-1]
    # a point 1 cm outside the hand capsule's surface: outside, but inside with a 2 cm margin
    i = PANDA_CAPSULES.index(next(c for c in PANDA_CAPSULES if c.link == "panda_hand"))
    side = np.cross(body.axis[i], [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    p = body.center[i] + side * (body.radius[i] + 0.01)
    d = body.distances(p[None])[:, 0]
    if d.min() > 0.0:  # no other capsule happens to cover it
        assert not body.points_inside(p[None])[0]
    assert body.points_inside(p[None], margin=0.02)[0]


def test_damper_rows_are_minus_the_distance_gradient(kin: Kinematics, limits: JointLimits) -> None:
    """Row n^T J_c against central differences of the true capsule-to-point distance."""
    rng = np.random.default_rng(3)
    body = BodyModel(kin)
    h = 1e-6
    for _ in range(4):
        q = random_q(rng, limits, inset=0.2)
        kin.update(q)
        body.update(kin)
        pts = rng.normal([0.3, 0.0, 0.5], 0.3, size=(50, 3))
        prox = body.closest(pts, 1)
        rows = np.zeros((body.n, 7))
        body.approach_rows(prox.normal[:, 0], prox.point[:, 0], body.column_mask, rows)
        grad = np.zeros((body.n, 7))
        sel = pts[prox.index[:, 0]]
        for j in range(7):
            dp = []
            for sign in (1.0, -1.0):
                qq = q.copy()
                qq[j] += sign * h
                kin.update(qq)
                body.update(kin)
                d = body.distances(sel)  # (caps, caps): capsule i against its own point i
                dp.append(np.diagonal(d).copy())
            grad[:, j] = (dp[0] - dp[1]) / (2 * h)
        kin.update(q)
        movable = body.movable
        np.testing.assert_allclose(rows[movable], -grad[movable], atol=2e-6)
        assert np.all(rows[~movable] == 0.0)


def test_approach_rows_match_kinematics_point_jacobian(kin: Kinematics) -> None:
    body = BodyModel(kin)
    body.update(kin)
    rng = np.random.default_rng(4)
    pts = rng.normal([0.3, 0.0, 0.5], 0.3, size=(30, 3))
    prox = body.closest(pts, 1)
    rows = np.zeros((body.n, 7))
    body.approach_rows(prox.normal[:, 0], prox.point[:, 0], body.column_mask, rows)
    for i, link in enumerate(body.links):
        Jp = kin.point_jacobian(kin.frame_id(link), prox.point[i, 0])
        np.testing.assert_allclose(rows[i], prox.normal[i, 0] @ Jp, atol=1e-12)


def brute_soft(
    body: BodyModel, pts: FloatArray, vel: FloatArray, length: float, i: int
) -> tuple[float, float, FloatArray, float]:
    """Soft minimum, nearest distance, wrench and rate of capsule i, point by point."""
    a, b = body.a[i], body.b[i]
    cs = np.array([segment_closest(p, a, b) for p in pts])
    diff = pts - cs
    dist = np.linalg.norm(diff, axis=1)
    n = diff / dist[:, None]
    d = dist - body.radius[i]
    e = np.exp(-(d - d.min()) / length)
    w = e / e.sum()
    soft = d.min() - length * np.log(e.sum())
    wrench = np.r_[w @ n, w @ np.cross(cs, n)]
    return float(soft), float(d.min()), wrench, float(w @ np.sum(n * vel, axis=1))


def test_soft_minimum_matches_its_definition(kin: Kinematics, limits: JointLimits) -> None:
    rng = np.random.default_rng(7)
    body = BodyModel(kin)
    length = 0.003
    for _ in range(3):
        kin.update(random_q(rng, limits))
        body.update(kin)
        pts = rng.normal([0.3, 0.0, 0.5], 0.3, size=(120, 3))
        vel = rng.normal(0.0, 0.2, size=pts.shape)
        soft = body.soft_closest(pts, length, vel)
        for i in range(body.n):
            ds, dn, wrench, rate = brute_soft(body, pts, vel, length, i)
            assert soft.nearest[i] == pytest.approx(dn, abs=1e-10)
            if not body.movable[i]:  # no joint moves it: skipped
                assert soft.distance[i] == np.inf and np.all(soft.wrench[i] == 0.0)
                continue
            assert soft.distance[i] == pytest.approx(ds, abs=1e-10)
            assert soft.nearest[i] == pytest.approx(dn, abs=1e-10)
            np.testing.assert_allclose(soft.wrench[i], wrench, atol=1e-10)
            assert soft.rate[i] == pytest.approx(rate, abs=1e-10)
            assert dn - length * np.log(len(pts)) <= soft.distance[i] <= dn + 1e-12  # conservative
        assert np.all(body.soft_closest(pts, length).rate == 0.0)


def test_soft_rows_are_minus_the_soft_distance_gradient(
    kin: Kinematics, limits: JointLimits
) -> None:
    rng = np.random.default_rng(8)
    body = BodyModel(kin)
    h, length = 1e-6, 0.003
    for _ in range(3):
        q = random_q(rng, limits, inset=0.2)
        kin.update(q)
        body.update(kin)
        pts = rng.normal([0.3, 0.0, 0.5], 0.3, size=(120, 3))
        rows = np.zeros((body.n, 7))
        body.jacobian_rows(body.soft_closest(pts, length).wrench, body.column_mask, rows)
        mov = body.movable
        grad = np.zeros((int(mov.sum()), 7))
        for j in range(7):
            vals = []
            for sign in (1.0, -1.0):
                qq = q.copy()
                qq[j] += sign * h
                kin.update(qq)
                body.update(kin)
                vals.append(body.soft_closest(pts, length).distance[mov].copy())
            grad[:, j] = (vals[0] - vals[1]) / (2 * h)
        kin.update(q)
        np.testing.assert_allclose(rows[mov], -grad, atol=1e-6)


def test_soft_cutoff_skips_only_capsules_certainly_beyond_it(kin: Kinematics) -> None:
    body = BodyModel(kin)
    body.update(kin)
    pts = sphere_points(body.center[8] + np.array([0.0, 0.0, 0.25]), 0.05)
    full = body.soft_closest(pts, 0.003)
    dist, near = full.distance.copy(), full.nearest.copy()
    cut = body.soft_closest(pts, 0.003, cutoff=0.3)
    skipped = np.isinf(cut.distance)
    assert skipped.any() and not skipped[body.movable].all()
    assert np.all(dist[skipped] >= 0.3)  # nothing within the cutoff was dropped
    np.testing.assert_allclose(cut.distance[~skipped], dist[~skipped], atol=1e-12)
    np.testing.assert_allclose(cut.nearest, near, atol=1e-12)


def test_soft_minimum_of_one_point_is_the_true_distance(kin: Kinematics) -> None:
    body = BodyModel(kin)
    body.update(kin)
    p = np.array([[0.5, 0.2, 0.6]])
    soft = body.soft_closest(p, 0.003)
    prox = body.closest(p, 1)
    mov = body.movable
    np.testing.assert_allclose(soft.distance[mov], prox.distance[mov, 0], atol=1e-12)
    rows_soft, rows_hard = np.zeros((body.n, 7)), np.zeros((body.n, 7))
    body.jacobian_rows(soft.wrench, body.column_mask, rows_soft)
    body.approach_rows(prox.normal[:, 0], prox.point[:, 0], body.column_mask, rows_hard)
    np.testing.assert_allclose(rows_soft, rows_hard, atol=1e-12)


def test_soft_normal_does_not_jump_when_the_nearest_point_changes(kin: Kinematics) -> None:
    """Two points equally near a segment: the nearest-point normal flips, the soft one not."""
    body = single_capsule_body(kin, (0.0, 0.0, 0.0), (0.0, 0.0, 0.4), 0.05)
    pts = np.array([[0.1, 0.02, 0.2], [0.1, -0.02, 0.2]])
    normals = []
    for shift in (-1e-5, 1e-5):  # move the points across the bisector y = 0
        moved = pts + np.array([0.0, shift, 0.0])
        hard = body.closest(moved, 1).normal[0, 0].copy()
        soft = body.soft_closest(moved, 0.003).wrench[0, :3].copy()
        normals.append((hard, soft))
    (h0, s0), (h1, s1) = normals
    assert np.linalg.norm(h1 - h0) > 0.3
    assert np.linalg.norm(s1 - s0) < 1e-3


def test_unknown_capsule_link_names_the_known_ones(kin: Kinematics) -> None:
    cfg = BodyConfig(capsules=(CapsuleConfig(link="nope", a=(0, 0, 0), b=(0, 0, 1), radius=0.1),))
    with pytest.raises(ValueError, match=r"'nope'.*panda_link3"):
        BodyModel(kin, cfg)


# -- the capsules contain pybullet's collision geometry ------------------------------------------


def _obj_vertices(path: str) -> FloatArray:
    with open(path, encoding="utf-8") as fh:
        rows = [line.split()[1:4] for line in fh if line.startswith("v ")]
    return np.array(rows, dtype=float)


def _collision_pieces(urdf: str) -> list[tuple[str, FloatArray]]:
    """Each convex collision piece as (link it rides on, vertices in that link's frame).

    pybullet collides with the convex hull of each .obj; a convex capsule containing every
    vertex of a piece contains its hull. The fingers ride on ``panda_hand`` at openings 0 and
    0.04 m (every opening in between is a convex combination of those two).
    """
    root = ET.parse(urdf).getroot()
    base = os.path.dirname(urdf)
    pieces: list[tuple[str, FloatArray]] = []
    meshes: dict[str, tuple[FloatArray, FloatArray]] = {}
    for link in root.iter("link"):
        col = link.find("collision")
        if col is None:
            continue
        mesh = col.find("geometry/mesh")
        assert mesh is not None
        fname = mesh.attrib["filename"].replace("package://", "")
        origin = col.find("origin")
        attrs = {} if origin is None else origin.attrib
        rpy = [float(v) for v in attrs.get("rpy", "0 0 0").split()]
        xyz = [float(v) for v in attrs.get("xyz", "0 0 0").split()]
        verts = _obj_vertices(os.path.join(base, fname)) @ rpy_matrix(rpy).T + np.array(xyz)
        meshes[link.attrib["name"]] = (verts, np.zeros(3))
    for name, (verts, _) in meshes.items():
        if "finger" not in name:
            pieces.append((name, verts))
    for joint in root.iter("joint"):
        child = joint.find("child")
        assert child is not None
        if "finger" not in child.attrib["link"]:
            continue
        origin = joint.find("origin")
        axis = joint.find("axis")
        limit = joint.find("limit")
        assert origin is not None and axis is not None and limit is not None
        offset = np.array([float(v) for v in origin.attrib["xyz"].split()])
        rot = rpy_matrix([float(v) for v in origin.attrib["rpy"].split()])
        ax = np.array([float(v) for v in axis.attrib["xyz"].split()])
        verts = meshes[child.attrib["link"]][0]
        for s in (float(limit.attrib["lower"]), float(limit.attrib["upper"])):
            pieces.append(("panda_hand", verts @ rot.T + offset + s * ax))
    return pieces


def test_capsules_contain_every_collision_mesh(kin: Kinematics, limits: JointLimits) -> None:
    """Every collision piece, at random configurations, lies inside one capsule of its link."""
    pieces = _collision_pieces(resolve_urdf(SIM_URDF))
    assert len(pieces) == 9 + 4  # links 0..7 and the hand, two fingers at two openings
    body = BodyModel(kin, capacity=max(len(v) for _, v in pieces))
    rng = np.random.default_rng(5)
    margin = 0.002
    for _ in range(3):
        kin.update(random_q(rng, limits, inset=0.0))
        body.update(kin)
        for link, verts in pieces:
            p, R = kin.frame_pose(kin.frame_id(link))
            world = verts @ R.T + p
            d = body.distances(world)
            own = [i for i, name in enumerate(body.links) if name == link]
            worst = d[own].max(axis=1)  # per capsule: the vertex farthest out
            assert worst.min() <= -margin, (link, worst)


def test_capsule_distance_never_exceeds_pybullet_distance(
    kin: Kinematics, limits: JointLimits
) -> None:
    """Ground truth cross-check: pybullet's closest distance to the arm >= capsule distance."""
    pb = pytest.importorskip("pybullet")
    client = pb.connect(pb.DIRECT)
    try:
        robot = pb.loadURDF(resolve_urdf(SIM_URDF), useFixedBase=True, physicsClientId=client)
        names = {
            pb.getJointInfo(robot, j, physicsClientId=client)[1].decode(): j
            for j in range(pb.getNumJoints(robot, physicsClientId=client))
        }
        ids = [names[n] for n in kin.joint_names]
        shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=1e-4, physicsClientId=client)
        probe = pb.createMultiBody(0, shape, physicsClientId=client)
        body = BodyModel(kin)
        rng = np.random.default_rng(6)
        checked = 0
        for _ in range(3):
            q = random_q(rng, limits, inset=0.05)
            for jid, v in zip(ids, q, strict=True):
                pb.resetJointState(robot, jid, float(v), physicsClientId=client)
            kin.update(q)
            body.update(kin)
            pts = np.vstack(
                [body.center + rng.normal(0.0, 0.12, size=(body.n, 3)) for _ in range(12)]
            )
            caps = body.distances(pts).min(axis=0).copy()
            for p, dc in zip(pts, caps, strict=True):
                pb.resetBasePositionAndOrientation(
                    probe, p.tolist(), [0, 0, 0, 1], physicsClientId=client
                )
                res = pb.getClosestPoints(robot, probe, 1.0, physicsClientId=client)
                if not res:
                    continue
                dpb = min(r[8] for r in res) + 1e-4
                assert dc <= dpb + 1e-4, (p, dc, dpb)
                checked += 1
        assert checked > 100
    finally:
        pb.disconnect(physicsClientId=client)


def test_update_follows_the_kinematics_and_skips_repeats(
    kin: Kinematics, limits: JointLimits
) -> None:
    body = BodyModel(kin)
    body.update(kin)
    a0 = body.a.copy()
    body.update(kin)  # same joints: nothing changes
    np.testing.assert_array_equal(body.a, a0)
    q = random_q(np.random.default_rng(9), limits)
    kin.update(q)
    body.update(kin)
    p, R = kin.frame_pose(kin.frame_id(PANDA_CAPSULES[5].link))
    np.testing.assert_allclose(body.a[5], R @ np.array(PANDA_CAPSULES[5].a) + p, atol=1e-12)
    other = Kinematics(kin.urdf_path, kin.joint_names)  # another data object: rebinds
    other.update(q * 0.5)
    body.update(other)
    p, R = other.frame_pose(other.frame_id(PANDA_CAPSULES[5].link))
    np.testing.assert_allclose(body.a[5], R @ np.array(PANDA_CAPSULES[5].a) + p, atol=1e-12)
