"""The simulation world: floor contacts, motion bound, the sensing world and its robot proxy."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pybullet as pb
import pytest

from hal.sim.world import SensingWorld, SimWorld
from skind.config import PANDA_Q_READY, BodyConfig
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics, resolve_urdf
from skind.runtime.simulation import sensing_proxy

URDF = "pybullet_data:franka_panda/panda.urdf"
JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
Q0 = np.array(PANDA_Q_READY)


@pytest.fixture
def world(kin: Kinematics) -> Iterator[SimWorld]:
    w = SimWorld(resolve_urdf(URDF), JOINTS, Q0.tolist())
    try:
        yield w
    finally:
        w.close()


def _random_q(rng: np.random.Generator) -> np.ndarray:
    return Q0 + rng.uniform(-0.8, 0.8, 7)


def test_floor_contacts_off_only_for_links_that_cannot_reach_it() -> None:
    """The fixed base and the two links whose frames sit on the shoulder lose their floor pair;
    the dynamics are unchanged (no contact was ever possible there): a commanded motion gives
    bit-identical joint states with the pairs left on."""
    worlds = [SimWorld(resolve_urdf(URDF), JOINTS, Q0.tolist()) for _ in range(2)]
    try:
        on, off = worlds
        assert off.floor_pairs_off == [-1, 0, 1]  # base, panda_link1, panda_link2
        assert on.floor_body is not None
        for link in on.floor_pairs_off:
            pb.setCollisionFilterPair(
                on.robot, on.floor_body, link, -1, 1, physicsClientId=on.client
            )
        cmd = [0.8, 1.0, -0.6, 0.9, -1.2, 0.8, 1.5]  # shoulder forward: the arm goes down
        states = []
        for w in worlds:
            q, dq, tau = np.zeros(7), np.zeros(7), np.zeros(7)
            for _ in range(600):
                w.command_velocity(cmd, [87.0] * 7)
                w.step()
            w.joint_states(q, dq, tau)
            states.append((q, dq, tau))
        for a, b in zip(*states, strict=True):
            np.testing.assert_array_equal(a, b)
    finally:
        for w in worlds:
            w.close()


def test_floor_clearance_leaves_out_the_base_and_finds_a_wrist_on_the_floor() -> None:
    low = [0.461, 1.42, 0.268, -1.24, 2.266, 0.153, 1.053]  # link 6 into the floor
    world = SimWorld(resolve_urdf(URDF), JOINTS, Q0.tolist())
    bare = SimWorld(resolve_urdf(URDF), JOINTS, Q0.tolist(), floor=False)
    try:
        # the ready pose: the base stands on the floor, the lowest other link is well above
        assert world.floor_clearance() > 0.1
        world.set_joints(low)
        assert world.floor_clearance() <= 0.0
        names = {i: pb.getJointInfo(world.robot, i)[12].decode() for i in range(9)}
        pts = pb.getClosestPoints(world.robot, world.floor_body, 0.0)
        assert "panda_link6" in {names.get(p[3]) for p in pts}
        assert bare.floor_clearance() == np.inf
    finally:
        world.close()
        bare.close()


def test_motion_bound_holds_for_every_point_of_the_geometry(world: SimWorld) -> None:
    """No corner of any link's AABB (fixed in the link frame, so it bounds the geometry) moves
    farther than sum_j r_j |dq_j| between random configurations (fingers included)."""
    c = world.client
    ids, r = world.motion_bound()
    assert len(ids) == 9 and np.all(r > 0)  # 7 arm joints and the 2 fingers
    links = list(range(pb.getNumJoints(world.robot, physicsClientId=c)))

    def corners_in_links() -> dict[int, np.ndarray]:
        out = {}
        for link in links:
            lo, hi = pb.getAABB(world.robot, link, physicsClientId=c)
            pts = np.array(
                [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
            )
            p, o = world.link_frame(link)
            R = np.array(pb.getMatrixFromQuaternion(o)).reshape(3, 3)
            out[link] = (pts - np.array(p)) @ R  # in the link frame
        return out

    local = corners_in_links()

    def world_points(q: np.ndarray) -> np.ndarray:
        for j, v in zip(ids, q, strict=True):
            pb.resetJointState(world.robot, j, float(v), physicsClientId=c)
        pts = []
        for link in links:
            p, o = world.link_frame(link)
            R = np.array(pb.getMatrixFromQuaternion(o)).reshape(3, 3)
            pts.append(local[link] @ R.T + np.array(p))
        return np.concatenate(pts)

    rng = np.random.default_rng(4)
    worst = 0.0
    for _ in range(60):
        qa = np.concatenate([_random_q(rng), rng.uniform(0.0, 0.04, 2)])
        qb = qa + np.concatenate([rng.normal(0.0, 0.3, 7), rng.uniform(-0.02, 0.02, 2)])
        moved = np.linalg.norm(world_points(qb) - world_points(qa), axis=1).max()
        bound = float(r @ np.abs(qb - qa))
        assert moved <= bound + 1e-6
        worst = max(worst, moved / bound)
    assert worst > 0.3  # a bound, but not a vacuous one


def test_sensing_world_mirrors_the_obstacles(world: SimWorld, kin: Kinematics) -> None:
    """Obstacles added before and after it, and moved: the sensing world's rays see them where
    and as large as the real world's (Bullet's ray test on the same shapes), by the same ids."""
    before = world.add_sphere(0.1, (0.5, 0.0, 0.4))
    sw = world.enable_sensing(sensing_proxy(BodyConfig(), kin, world.link_index))
    after = world.add_box((0.1, 0.2, 0.05), (0.0, 0.5, 0.3))
    world.move_obstacle(before, (0.4, -0.3, 0.5))
    world.move_obstacle(after, (0.1, 0.6, 0.2))
    np.testing.assert_array_equal(sw.sphere_centre[before.sensing_index], before.position)
    np.testing.assert_array_equal(sw.box_centre[after.sensing_index], after.position)
    assert list(sw.sphere_body) == [before.body] and list(sw.box_body) == [after.body]
    assert sw.floor == world.floor_body and sw.robot == world.robot
    with pytest.raises(ValueError, match="already"):
        world.enable_sensing([])
    # rays from a shell around the scene towards it: compare with Bullet wherever Bullet's ray
    # does not meet the robot (the proxy is not its meshes)
    rng = np.random.default_rng(3)
    n = 4000
    d = rng.normal(size=(n, 3))
    starts = np.array([0.2, 0.1, 0.4]) + 1.2 * d / np.linalg.norm(d, axis=1, keepdims=True)
    ends = rng.uniform([-0.3, -0.6, -0.2], [0.7, 0.9, 0.8], (n, 3))
    ends = starts + 1.6 * (ends - starts)
    world.sense_poses()
    bodies, frac = np.zeros(n, dtype=np.int64), np.zeros(n)
    sw.ray_test(starts, ends, bodies, frac)
    hits = pb.rayTestBatch(starts.tolist(), ends.tolist(), physicsClientId=world.client)
    ref = np.array([h[0] for h in hits])
    ref_frac = np.array([h[2] for h in hits])
    keep = (ref != world.robot) & (bodies != world.robot)
    assert keep.sum() > 0.5 * n
    for body in (before.body, after.body, world.floor_body, -1):
        assert np.sum(keep & (ref == body)) > 50  # every kind of outcome is tested
    same = keep & (bodies == ref)
    assert same.sum() >= keep.sum() - 5  # a few grazing rays: Bullet hits within about 1 mm
    length = np.linalg.norm(ends - starts, axis=1)
    diff = np.abs(frac[same] - ref_frac[same]) * length[same]
    # Bullet's convex cast stops within about a millimetre of a surface (more along a grazing
    # ray); the closed forms are exact
    assert np.median(diff) < 2e-4 and np.mean(diff < 2e-3) > 0.99 and diff.max() < 0.02


def test_proxy_follows_the_links_as_the_body_model_places_its_capsules(
    world: SimWorld, kin: Kinematics
) -> None:
    cfg = BodyConfig()
    sw = world.enable_sensing(sensing_proxy(cfg, kin, world.link_index))
    body = BodyModel(kin, cfg)
    np.testing.assert_allclose(sw.radius, body.radius)
    rng = np.random.default_rng(2)
    n = sw.n_capsules
    for _ in range(5):
        q = _random_q(rng)
        world.set_joints(q.tolist())
        poses = world.sense_poses(8)
        kin.update(q)
        body.update(kin)
        a, b = sw.segments[:n], sw.segments[n:]
        np.testing.assert_allclose(0.5 * (a + b), body.center, atol=1e-6)
        u = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
        np.testing.assert_allclose(u, body.axis, atol=1e-6)
        for link in range(-1, 9):
            p, o = world.link_frame(link)
            np.testing.assert_allclose(poses[link + 1, :3], p, atol=1e-12)
            np.testing.assert_allclose(np.abs(poses[link + 1, 3:] @ np.array(o)), 1.0, atol=1e-6)


def test_closed_form_capsule_hits_match_bullet_capsules() -> None:
    """The proxy's analytic ray casts against pybullet's own GEOM_CAPSULE bodies: same hits,
    same fractions (Bullet's convex cast is iterative, hence the tolerance), no hit for rays
    that start inside a capsule."""
    rng = np.random.default_rng(7)
    n_caps = 6
    a = rng.uniform(-0.3, 0.3, (n_caps, 3))
    b = a + rng.normal(0.0, 0.15, (n_caps, 3))
    b[0] = a[0] + np.array([0.0, 0.0, 0.2])  # one along z
    radius = rng.uniform(0.03, 0.09, n_caps)
    ref = pb.connect(pb.DIRECT)
    robot = 7
    sw = SensingWorld(floor=None, robot=robot, rows=[0] * n_caps, a=a, b=b, radius=radius.tolist())
    try:
        sw.place_robot(np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]]))
        np.testing.assert_allclose(sw.segments, np.concatenate([a, b]))
        ids = []
        for k in range(n_caps):
            length = float(np.linalg.norm(b[k] - a[k]))
            u = (b[k] - a[k]) / length
            axis = np.cross([0.0, 0.0, 1.0], u)
            angle = np.arccos(np.clip(u[2], -1.0, 1.0))
            s = np.linalg.norm(axis)
            orn = (
                [0.0, 0.0, 0.0, 1.0]
                if s < 1e-12
                else [*(np.sin(angle / 2) * axis / s), np.cos(angle / 2)]
            )
            shape = pb.createCollisionShape(
                pb.GEOM_CAPSULE, radius=float(radius[k]), height=length, physicsClientId=ref
            )
            ids.append(
                pb.createMultiBody(
                    0,
                    shape,
                    basePosition=(0.5 * (a[k] + b[k])).tolist(),
                    baseOrientation=orn,
                    physicsClientId=ref,
                )
            )
        n = 3000
        starts = rng.uniform(-0.6, 0.6, (n, 3))
        # aim most rays at a capsule point, some along a capsule's axis, some at random
        target = a[rng.integers(n_caps, size=n)] + rng.normal(0.0, 0.08, (n, 3))
        ends = starts + 1.5 * (target - starts)
        ends[:200] = rng.uniform(-0.6, 0.6, (200, 3))
        k0 = rng.integers(n_caps, size=100)
        starts[200:300] = a[k0] - 0.5 * (b[k0] - a[k0])
        ends[200:300] = a[k0] + 2.0 * (b[k0] - a[k0])
        bodies = np.full(n, -1, dtype=np.int64)
        frac = np.ones(n)
        sw.ray_test(starts, ends, bodies, frac)  # no scene: the proxy only
        hits = pb.rayTestBatch(starts.tolist(), ends.tolist(), physicsClientId=ref)
        got = bodies == robot
        want = np.array([h[0] >= 0 for h in hits])
        length = np.linalg.norm(ends - starts, axis=1)
        ref_frac = np.array([h[2] for h in hits])

        def distances(p: np.ndarray) -> np.ndarray:  # (m, 3) -> (m, k): to each surface
            u = b - a
            s = np.clip(np.einsum("mkj,kj->mk", p[:, None] - a, u) / np.sum(u * u, axis=1), 0, 1)
            d = p[:, None] - a - s[..., None] * u
            return np.asarray(np.linalg.norm(d, axis=2) - radius)

        def surface_distance(p: np.ndarray) -> np.ndarray:  # signed, to the union of capsules
            return np.asarray(np.min(distances(p), axis=1))

        inside = surface_distance(starts) < 0.0
        assert 50 < inside.sum() and got.sum() > 1000
        # from inside a capsule, no hit from that capsule (Bullet sometimes reports one at the
        # start point): compare everything else
        assert np.all(frac[got] > 1e-9)
        out = ~(inside & want & (ref_frac < 1e-9))
        ours = np.where(got, frac, 1.0)
        theirs = np.where(want, ref_frac, 1.0)
        differ = out & (np.abs(ours - theirs) * length > 1e-3)
        assert differ.sum() < 0.1 * n
        theirs_at = starts[want & out] + ref_frac[want & out, None] * (ends - starts)[want & out]
        assert np.all(np.min(np.abs(distances(theirs_at)), axis=1) < 1.5e-3)  # Bullet: a mm
        for i in np.flatnonzero(differ):
            # Bullet's convex cast hits within about a millimetre of the surface: the ray grazes
            # a capsule before the later of the two hits
            t = np.linspace(0.0, max(ours[i], theirs[i]), 4001)[:, None]
            graze = surface_distance(starts[i] + t * (ends[i] - starts[i])).min()
            assert graze < 1.5e-3
        same = out & ~differ & got
        assert np.median(np.abs(ours - theirs)[same] * length[same]) < 5e-4
        hit_points = starts[got] + frac[got, None] * (ends[got] - starts[got])
        on_surface = np.min(np.abs(distances(hit_points)), axis=1)
        np.testing.assert_allclose(on_surface, 0.0, atol=1e-9)  # exact
        # starting inside a capsule: no hit from it
        inside = a[1] + 0.3 * (b[1] - a[1])
        one_b, one_f = np.full(1, -1, dtype=np.int64), np.ones(1)
        sw.ray_test(inside[None], (inside + np.array([0.0, 0.0, 0.01]))[None], one_b, one_f)
        assert one_b[0] == -1 and one_f[0] == 1.0
    finally:
        pb.disconnect(physicsClientId=ref)


def test_ray_test_keeps_the_nearer_of_scene_and_proxy(world: SimWorld, kin: Kinematics) -> None:
    sw = world.enable_sensing(sensing_proxy(BodyConfig(), kin, world.link_index))
    world.set_joints(Q0.tolist())
    world.sense_poses()
    n = sw.n_capsules
    hand = 0.5 * (sw.segments[n - 2] + sw.segments[2 * n - 2])  # the hand capsule's centre
    sphere = world.add_sphere(0.05, (hand + np.array([0.0, 0.0, 0.5])).tolist())
    above = hand + np.array([0.0, 0.0, 0.3])
    starts = np.array([above, above, hand + np.array([0.0, 0.0, 1.0])])
    ends = np.array([hand, above + np.array([0.0, 0.0, 0.5]), hand])
    bodies, frac = np.full(3, -1, dtype=np.int64), np.ones(3)
    sw.ray_test(starts, ends, bodies, frac)
    assert bodies[0] == world.robot and frac[0] < 1.0  # down onto the wrist or hand
    assert bodies[1] == sphere.body  # up into the sphere
    assert bodies[2] == sphere.body  # the sphere is in front of the hand
    assert frac[2] == pytest.approx((1.0 - 0.5 - 0.05) / 1.0, abs=1e-4)
