"""The compiled localizer against a straightforward per-sensor reference, on random cycles.

The reference restates the module docstring of :mod:`skind.perception.localizer` row by row, in
plain
Python and numpy 4x4 transforms: a reading is placed once, through the pose of the cycle it is
first seen in; the floor and self filters run on that placement only; states follow from the
current time; the cloud holds the kept points, then the remembered ones, up to its capacity.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import numpy as np
import pytest

from hal.skin import DIST_FAULT, DIST_FREE
from skind.config import load_config
from skind.config.skin import SensorParams, SkinConfig
from skind.model.body import BodyModel
from skind.model.kinematics import Kinematics
from skind.perception.layout import ResolvedLayout, resolve_layout
from skind.perception.localizer import (
    FREE,
    POINT,
    UNKNOWN,
    VELOCITY_ALPHA,
    VELOCITY_DEADBAND,
    VELOCITY_MAX,
    Localizer,
)
from skind.perception.self_filter import CapsuleSelfFilter, SphereSelfFilter
from skind.types import ObstacleCloud
from tests.support import Q_HOME

Filter = Callable[[np.ndarray], np.ndarray]
BATCH = 24  # more new readings than this in one update are a batch (no velocity)


class Reference:
    """The localizer's semantics, one sensor at a time."""

    def __init__(
        self,
        lay: ResolvedLayout,
        kin: Kinematics,
        self_filter: Filter | None,
        floor_z: float | None,
        memory_s: float,
    ) -> None:
        n = lay.n_sensors
        self.lay, self.kin, self.n = lay, kin, n
        self.self_filter, self.floor_z, self.memory_s = self_filter, floor_z, memory_s
        self.dt_max = 2.5 / lay.rates.prox_rate_hz
        self.fids = [kin.frame_id(link) for link in lay.sensor_link]
        self.raw = [0] * n
        self.t = [math.nan] * n
        self.point = np.full((n, 3), np.nan)
        self.code = [UNKNOWN] * n
        self.pub = [False] * n
        self.vr = [0.0] * n
        self.vel = np.zeros((n, 3))
        self.mem = np.zeros((n, 3))
        self.mem_t = [-math.inf] * n

    def _code(self, i: int, c: int) -> int:
        if c == DIST_FAULT:
            return UNKNOWN
        if c == DIST_FREE or c / 1000.0 > self.lay.max_range[i] + 1e-9:
            return FREE
        return POINT if c / 1000.0 >= self.lay.min_range[i] - 1e-9 else UNKNOWN

    def _place(self, rows: list[int], raw: list[int], t: list[float], stream: bool) -> list[int]:
        """Place ``rows`` at the current pose; return the candidates for the self filter."""
        cands = []
        for i in rows:
            T = self.kin.frame_transform(self.fids[i]) @ self.lay.sensor_mount[i]
            beam = T[:3, :3] @ self.lay.sensor_axis[i]
            beam /= np.linalg.norm(beam) if np.all(np.isfinite(beam)) else 1.0
            p = T[:3, 3] + raw[i] / 1000.0 * beam
            code = self._code(i, raw[i])
            ok = (
                code == POINT
                and bool(np.all(np.isfinite(p)))
                and (self.floor_z is None or p[2] >= self.floor_z)
            )
            vr = 0.0
            dt = t[i] - self.t[i]
            if stream and ok and self.pub[i] and 0.0 < dt <= self.dt_max:
                v = float((p - self.point[i]) @ beam) / dt
                if -VELOCITY_MAX < v < -VELOCITY_DEADBAND:
                    vr = VELOCITY_ALPHA * v + (1.0 - VELOCITY_ALPHA) * self.vr[i]
            self.vr[i] = vr
            self.vel[i] = vr * beam if stream else 0.0
            self.point[i], self.code[i], self.pub[i] = p, code, ok
            self.raw[i], self.t[i] = raw[i], t[i]
            if ok:
                cands.append(i)
        if cands and self.self_filter is not None:
            drop = self.self_filter(self.point[cands].copy())
            for i, out in zip(cands, drop, strict=True):
                self.pub[i] = self.pub[i] and not out
        return cands

    def update_poses(self) -> None:
        self._place(list(range(self.n)), self.raw, self.t, stream=False)

    def update(
        self, raw: list[int], t_rx: list[float], now: float, capacity: int
    ) -> tuple[list[int], list[int], list[int], np.ndarray, np.ndarray, float, float]:
        """Return states, kept rows, cloud ids, cloud points, cloud velocities, t, nearest."""
        new = [i for i in range(self.n) if not (t_rx[i] == self.t[i] and raw[i] == self.raw[i])]
        self.n_placed = len(new)
        cands = self._place(new, raw, t_rx, stream=len(new) <= BATCH)
        if self.memory_s > 0.0:
            for i in cands:
                if self.pub[i]:
                    self.mem[i], self.mem_t[i] = self.point[i], t_rx[i]
        fresh = [now - t_rx[i] <= self.lay.stale_after for i in range(self.n)]
        states = [self.code[i] if fresh[i] else UNKNOWN for i in range(self.n)]
        kept = [i for i in range(self.n) if fresh[i] and self.pub[i]]
        ids = kept[:capacity]
        pts, vel = [self.point[i] for i in ids], [self.vel[i] for i in ids]
        t = max(t_rx[i] for i in ids) if ids else now
        if self.memory_s > 0.0:
            for i in range(self.n):
                if len(ids) < capacity and self.mem_t[i] >= now - self.memory_s and i not in kept:
                    ids.append(i)
                    pts.append(self.mem[i])
                    vel.append(np.zeros(3))
        nearest = min(raw[i] / 1000.0 for i in kept) if ids and kept else math.inf
        return (
            states,
            kept,
            ids,
            np.array(pts).reshape(-1, 3),
            np.array(vel).reshape(-1, 3),
            t,
            nearest,
        )


@functools.cache
def _body(kin: Kinematics) -> tuple[BodyModel, float]:
    body_cfg = load_config().robot.body
    return BodyModel(kin, body_cfg), body_cfg.self_filter_margin


def _layout(uniform: bool) -> ResolvedLayout:
    cfg = SkinConfig()
    if not uniform:  # one unit with other range limits: the per-sensor classification
        unit = cfg.units[0].model_copy(
            update={"sensor": SensorParams(min_range=0.1, max_range=0.9)}
        )
        cfg = cfg.model_copy(update={"units": (unit, *cfg.units[1:])})
    return resolve_layout(cfg)


def _filters(kin: Kinematics, kind: str) -> tuple[Filter | None, Filter | None]:
    """(the localizer's filter, the reference's filter) of a kind."""
    if kind == "none":
        return None, None
    if kind == "sphere":
        spheres = SphereSelfFilter(
            kin, [("panda_link5", (0.0, 0.0, -0.1), 0.2), ("panda_link3", (0.0, 0.0, 0.0), 0.15)]
        )
        return spheres, spheres
    body, margin = _body(kin)

    def python(points: np.ndarray) -> np.ndarray:
        return body.points_inside(points, margin)

    # "capsule": evaluated inside the kernel; the reference calls the body model itself
    return (CapsuleSelfFilter(body, margin) if kind == "capsule" else python), python


def _random_cycles(
    kin: Kinematics,
    lay: ResolvedLayout,
    loc: Localizer,
    ref: Reference,
    rng: np.random.Generator,
    capacity: int,
    cycles: int = 120,
) -> dict[str, int]:
    """Drive both through random cycles; compare everything after each. Returns coverage."""
    n = lay.n_sensors
    cloud = ObstacleCloud(capacity)
    raw = np.full(n, DIST_FAULT, dtype=np.uint16)
    t_rx = np.full(n, -np.inf)
    body = _body(kin)[0]
    seen = dict.fromkeys(("nan_pose", "batch", "kept", "memory", "dropped", "velocity"), 0)
    clock = 0.0
    for k in range(cycles):
        # 1.1 ms, not 1 ms: with whole-mm drifts, 1 ms steps put approach speeds exactly on
        # VELOCITY_MAX (2 mm / 1 ms), where rounding alone decides between the two paths
        clock += float(rng.choice([0.0011, 0.0011, 0.0011, 0.0, 0.02, 0.08]))
        now = clock if rng.random() > 0.03 else math.nan
        q = Q_HOME + rng.uniform(-0.4, 0.4, 7) * (k % 30 < 20)
        if rng.random() < 0.05:
            q[:] = np.nan
            seen["nan_pose"] += 1
        kin.update(q)
        body.update(kin)
        m = min(n, int(rng.choice([0, 1, 3, 8, 8, 8, 12, 30])))
        new = rng.choice(n, m, replace=False)
        # mostly a target drifting closer (an approach velocity), sometimes anything
        drift = np.clip(raw[new].astype(np.int64) + rng.integers(-6, 2, m), 0, 2100)
        drift[raw[new] > 2100] = 400
        codes = rng.choice([10, 50, 150, 300, 700, 1200, 2100, 2500, DIST_FREE, DIST_FAULT], m)
        raw[new] = np.where(rng.random(m) < 0.7, drift, codes)
        t_rx[new] = now if rng.random() > 0.03 else clock - 0.5
        if k % 37 == 5:  # a new code at the same receive time is a new reading too
            raw[int(rng.integers(n))] ^= 1
        loc.update(kin, raw, t_rx, now, cloud)
        states, kept, ids, pts, vel, t, nearest = ref.update(
            raw.tolist(), t_rx.tolist(), now, capacity
        )
        assert loc.n_placed == ref.n_placed
        assert loc.state.tolist() == states
        assert loc.unknown_mask.tolist() == [s == UNKNOWN for s in states]
        assert loc.n_unknown == states.count(UNKNOWN)
        assert np.flatnonzero(loc.kept).tolist() == kept
        assert cloud.sensor_ids[: cloud.n].tolist() == ids
        np.testing.assert_allclose(cloud.valid_points, pts, atol=1e-9, rtol=0)
        np.testing.assert_allclose(cloud.velocities[: cloud.n], vel, atol=1e-9, rtol=0)
        assert cloud.t == t or (math.isnan(t) and math.isnan(cloud.t))
        assert loc.nearest == pytest.approx(nearest, abs=1e-12)
        assert np.all(np.isfinite(cloud.valid_points))
        placed = np.isfinite(ref.point).all(axis=1)
        np.testing.assert_allclose(loc.points[placed], ref.point[placed], atol=1e-9, rtol=0)
        assert np.all(np.isnan(loc.points[~placed]).any(axis=1))
        if k == cycles // 2:  # every reading re-placed at the current pose
            loc.update_poses(kin)
            ref.update_poses()
            np.testing.assert_allclose(loc.points[placed], ref.point[placed], atol=1e-9, rtol=0)
        seen["batch"] += ref.n_placed > BATCH
        seen["kept"] += len(kept)
        seen["memory"] += len(ids) - min(len(kept), capacity)
        seen["dropped"] += sum(s == POINT for s in states) - len(kept)
        seen["velocity"] += int(np.count_nonzero(vel.any(axis=1)))
    return seen


@pytest.mark.parametrize(
    ("seed", "uniform", "kind", "floor_z", "memory_s", "capacity"),
    [
        (1, True, "none", None, 0.0, 256),
        (2, True, "sphere", 0.3, 0.0, 256),
        (3, True, "python", 0.04, 0.5, 512),
        (4, True, "capsule", 0.04, 0.5, 512),
        (5, False, "sphere", 0.3, 0.5, 256),
        (6, False, "capsule", None, 0.5, 12),  # the cloud's capacity cuts kept and remembered
        (7, True, "python", 0.3, 0.2, 20),
    ],
)
def test_compiled_localizer_matches_the_reference_on_random_cycles(
    kin: Kinematics,
    seed: int,
    uniform: bool,
    kind: str,
    floor_z: float | None,
    memory_s: float,
    capacity: int,
) -> None:
    lay = _layout(uniform)
    kin.update(Q_HOME)
    sf, ref_sf = _filters(kin, kind)
    loc = Localizer(lay, kin, self_filter=sf, floor_z=floor_z)
    loc.memory_s = memory_s
    ref = Reference(lay, kin, ref_sf, floor_z, memory_s)
    try:
        seen = _random_cycles(kin, lay, loc, ref, np.random.default_rng(seed), capacity)
    finally:
        kin.update(Q_HOME)
    # the random cycles did exercise what they are meant to
    assert seen["nan_pose"] and seen["batch"] and seen["kept"] and seen["velocity"]
    if kind != "none" or floor_z is not None:
        assert seen["dropped"]
    if memory_s:
        assert seen["memory"]


def test_capsule_filter_in_the_kernel_is_body_points_inside(kin: Kinematics) -> None:
    """The in-kernel capsule test drops exactly the points BodyModel.points_inside drops."""
    body, margin = _body(kin)
    rng = np.random.default_rng(11)
    lay = resolve_layout(SkinConfig())
    n = lay.n_sensors
    n_inside = 0
    try:
        for _ in range(20):
            kin.update(Q_HOME + rng.uniform(-0.5, 0.5, 7))
            body.update(kin)
            loc = Localizer(lay, kin, self_filter=CapsuleSelfFilter(body, margin), floor_z=None)
            raw = rng.integers(20, 400, n).astype(np.uint16)  # many points near the arm
            loc.update(kin, raw, np.full(n, 1.0), 1.0, ObstacleCloud(256))
            inside = body.points_inside(loc.points.copy(), margin)
            n_inside += int(np.count_nonzero(inside))
            assert loc.kept.tolist() == (~inside).tolist()
            assert CapsuleSelfFilter(body, margin)(loc.points.copy()).tolist() == inside.tolist()
    finally:
        kin.update(Q_HOME)
    assert 0 < n_inside < 20 * n


def test_copied_link_transforms_give_the_same_result(kin: Kinematics) -> None:
    """Without the zero-copy view of pinocchio's placements (copied every update instead)."""
    lay = resolve_layout(SkinConfig())
    n = lay.n_sensors
    view, copy = Localizer(lay, kin, floor_z=None), Localizer(lay, kin, floor_z=None)
    assert not view._copy_frames
    copy._bind(kin, zero_copy=False)
    assert copy._copy_frames
    c1, c2 = ObstacleCloud(256), ObstacleCloud(256)
    rng = np.random.default_rng(5)
    raw = np.full(n, 500, dtype=np.uint16)
    t_rx = np.full(n, -np.inf)
    try:
        for k in range(10):
            kin.update(Q_HOME + rng.uniform(-0.5, 0.5, 7))
            new = rng.choice(n, 8, replace=False)
            t_rx[new] = 0.001 * k
            view.update(kin, raw, t_rx, 0.001 * k, c1)
            copy.update(kin, raw, t_rx, 0.001 * k, c2)
            np.testing.assert_array_equal(view.points, copy.points)
            assert c1.n == c2.n == np.count_nonzero(np.isfinite(t_rx))
    finally:
        kin.update(Q_HOME)


def test_a_self_filter_must_answer_every_point(kin: Kinematics) -> None:
    lay = resolve_layout(SkinConfig())
    n = lay.n_sensors
    loc = Localizer(lay, kin, self_filter=lambda p: np.zeros(len(p) + 1, dtype=bool))
    with pytest.raises(ValueError, match="one flag per point"):
        loc.update(kin, np.full(n, 500, dtype=np.uint16), np.ones(n), 1.0, ObstacleCloud(256))
    with pytest.raises(ValueError, match="one entry per sensor"):
        loc.update(kin, np.full(n - 1, 500, dtype=np.uint16), np.ones(n), 1.0, ObstacleCloud(8))


def test_nearest_is_inf_when_the_cloud_holds_only_remembered_points(kin: Kinematics) -> None:
    lay = resolve_layout(SkinConfig())
    n = lay.n_sensors
    kin.update(Q_HOME)
    loc = Localizer(lay, kin, floor_z=None)
    loc.memory_s = 0.5
    cloud = ObstacleCloud(256)
    raw = np.full(n, DIST_FREE, dtype=np.uint16)
    raw[3] = 400
    loc.update(kin, raw, np.zeros(n), 0.0, cloud)
    assert cloud.n == 1 and loc.nearest == pytest.approx(0.4)
    raw[3] = DIST_FREE  # turned away: remembered, but no reading in the cloud any more
    loc.update(kin, raw, np.full(n, 0.02), 0.02, cloud)
    assert cloud.n == 1 and not loc.kept.any() and loc.nearest == math.inf
