"""The self filter: other links' capsules drop points, the sensor's own link's do not."""

from __future__ import annotations

import numpy as np

from skind.config import BodyConfig, CapsuleConfig
from skind.config.skin import SkinConfig
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics
from skind.perception.layout import ResolvedLayout, resolve_layout
from skind.perception.localizer import POINT, Localizer
from skind.perception.self_filter import CapsuleSelfFilter, own_capsules
from skind.types import ObstacleCloud


def test_own_capsules_are_on_the_sensor_link_and_contain_its_origin() -> None:
    body = BodyConfig(
        capsules=(
            CapsuleConfig(link="L", a=(0.0, 0.0, 0.0), b=(0.0, 0.0, 0.1), radius=0.05),
            CapsuleConfig(link="M", a=(0.0, 0.0, 0.0), b=(0.0, 0.0, 0.1), radius=0.05),
        )
    )
    origins = np.array([[0.04, 0.0, 0.05], [0.2, 0.0, 0.0], [0.04, 0.0, 0.05], [0.0, 0.0, 0.154]])
    own = own_capsules(body, ("L", "L", "M", "L"), origins, margin=0.005)
    assert own.tolist() == [[True, False], [False, False], [False, True], [True, False]]
    # the margin counts: 5.4 cm past the end cap is outside with 3 mm, inside with 5 mm
    assert not own_capsules(body, ("L",), origins[3:], margin=0.003).any()


def _inside_own_capsule(
    kin: Kinematics, body: BodyModel, lay: ResolvedLayout, own: np.ndarray, s: int
) -> np.ndarray:
    """A point 2 mm inside sensor s's own capsule, on the sensor's side of its axis."""
    c = int(np.flatnonzero(own[s])[0])
    M = kin.data.oMf[kin.frame_id(lay.sensor_link[s])]
    origin = M.rotation @ lay.sensor_mount[s, :3, 3] + M.translation
    z = np.clip((origin - body.center[c]) @ body.axis[c], -body.half_length[c], body.half_length[c])
    foot = body.center[c] + z * body.axis[c]
    out = (origin - foot) / np.linalg.norm(origin - foot)
    return np.asarray(foot + out * (body.radius[c] - 0.002))


def _rig(
    kin: Kinematics,
) -> tuple[BodyModel, ResolvedLayout, float, np.ndarray, CapsuleSelfFilter]:
    """The default body and layout at the current pose, and their link-aware filter."""
    cfg = BodyConfig()
    body = BodyModel(kin, cfg)
    body.update(kin)
    lay = resolve_layout(SkinConfig(), links=[f.name for f in kin.model.frames])
    margin = cfg.self_filter_margin
    own = own_capsules(cfg, lay.sensor_link, lay.sensor_mount[:, :3, 3], margin)
    return body, lay, margin, own, CapsuleSelfFilter(body, margin, own=own)


def test_a_point_inside_the_sensors_own_capsule_is_an_obstacle(kin: Kinematics) -> None:
    body, lay, _, own, f = _rig(kin)
    hand = next(
        i for i, link in enumerate(lay.sensor_link) if link == "panda_hand" and own[i].any()
    )
    arm = next(i for i, link in enumerate(lay.sensor_link) if link == "panda_link2")
    point = _inside_own_capsule(kin, body, lay, own, hand)
    pts = point[None]
    assert not f.drops(pts, np.array([hand]))[0]  # seen by the hand's own sensor: an obstacle
    assert f.drops(pts, np.array([arm]))[0]  # seen from link 2: the robot's own hand
    assert f(pts)[0]  # a plain call knows no sensor and tests every capsule
    far = np.array([[1.5, 1.5, 1.5]])
    assert not f.drops(far, np.array([hand]))[0]
    assert f.drops(np.zeros((0, 3)), np.zeros(0, dtype=np.intp)).shape == (0,)


def test_the_localizer_keeps_an_own_capsule_reading_and_drops_a_self_hit(
    kin: Kinematics,
) -> None:
    """Through the compiled cycle: a reading inside the sensor's own capsule reaches the cloud;
    a reading that ends inside another link's capsule (a self hit) is dropped as the robot."""
    body, lay, margin, own, f = _rig(kin)
    plain = CapsuleSelfFilter(body, margin)
    loc = Localizer(lay, kin, f, floor_z=None)
    cloud = ObstacleCloud(lay.n_sensors)
    n = lay.n_sensors
    raw = np.full(n, 0xFFFF, dtype=np.uint16)  # every sensor reads free
    t_rx = np.zeros(n)
    loc.update(kin, raw, t_rx, 0.0, cloud)
    loc.update_poses(kin)

    def point(i: int, mm: int) -> np.ndarray:
        return np.asarray(loc.origins[i] + mm / 1000.0 * loc.beams[i])[None]

    # a sensor whose reading of 20+ mm still lies inside its own link's capsule
    near = [
        (i, mm)
        for i in np.flatnonzero(own.any(axis=1)).tolist()
        for mm in range(20, 40, 2)
        if plain.drops(point(i, mm), np.array([i]))[0]
    ]
    assert near, "no sensor can read inside its own capsule"
    s1, mm1 = near[0]
    assert not f.drops(point(s1, mm1), np.array([s1]))[0]
    # a sensor whose beam ends inside a capsule that is not its own
    hits = (
        (i, mm)
        for i in range(n)
        for mm in range(60, 800, 10)
        if f.drops(point(i, mm), np.array([i]))[0]
    )
    s2, mm2 = next(hits)
    assert s2 != s1
    raw2, t2 = raw.copy(), t_rx.copy()
    raw2[s1], raw2[s2] = mm1, mm2
    t2[[s1, s2]] = 0.01
    loc.update(kin, raw2, t2, 0.01, cloud)
    assert loc.state[s1] == POINT and loc.state[s2] == POINT
    ids = set(cloud.sensor_ids[: cloud.n].tolist())
    assert s1 in ids  # the obstacle inside its own capsule is kept
    assert s2 not in ids  # the hit on another link's capsule is the robot
    # without the own mask the first would be dropped too
    loc2 = Localizer(lay, kin, plain, floor_z=None)
    loc2.update(kin, raw, t_rx, 0.0, cloud)
    loc2.update(kin, raw2, t2, 0.01, cloud)
    assert s1 not in set(cloud.sensor_ids[: cloud.n].tolist())
