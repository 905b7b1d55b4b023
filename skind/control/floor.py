"""The known floor (or table) plane as control points for the ``qp`` controller.

The skin does not report the floor (the localizer drops readings below the layout's
``floor_z``), yet an avoidance motion must not push a link into it. The plane ``z = z_f`` (base
frame) is known exactly, so it is given to the damper rows as points rather than perceived: for
every movable capsule whose lowest surface point is within ``reach`` of it, one point straight
under the capsule's lower segment end at ``z_f - depth``. That point is the capsule's nearest
point of the plane below it (no point of the segment is lower than that end), so its distance is
the capsule's height above the floor plus ``depth``. A controller that keeps every point at
least ``d_s`` away therefore keeps each capsule ``d_s - depth`` above the floor: the floor's own
clearance, smaller than ``d_s`` because the plane is not a noisy reading. A segment end below
the points' level (a link deep in the floor) gets its point just under it instead, so that it
is pushed up, never down. Points are static (zero velocity). Capsules fixed to the base (it
stands on the floor) get none, nor do capsules that can never come within ``clearance`` of the
floor: those moved only by joints whose axes keep their joint's origin fixed (the Panda's
links 1 and 2 turn about the shoulder), whose lowest possible point is the origin's height less
the capsule's reach around it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hal.jit import fields, kernel
from hal.types import FloatArray, IntArray
from skind.model.body import BodyModel
from skind.model.geometry import Capsules, lowest_end
from skind.model.kinematics import Kinematics
from skind.types import ObstacleCloud

#: sensor id of a floor point in :attr:`FloorPoints.cloud` (no sensor saw it).
FLOOR_ID = -1

#: an :class:`~skind.types.ObstacleCloud`'s ``(points, velocities, sensor_ids)``
CloudArrays = tuple[FloatArray, FloatArray, IntArray]


@kernel
def _with_floor(
    caps: Capsules,
    guarded: IntArray,
    point_z: float,
    reach: float,
    src_pts: FloatArray,
    src_vel: FloatArray,
    src_ids: IntArray,
    n_src: int,
    dst: CloudArrays,
) -> int:
    """Rows of ``src`` then one floor point per guarded capsule within ``reach``; -1 if none is.

    ``dst`` is the augmented cloud's ``(points, velocities, sensor_ids)``. Nothing is copied
    when no capsule is within ``reach`` of ``point_z``.
    """
    pts, vel, ids = dst
    radius = caps[3]
    n_floor = 0
    for i in range(radius.shape[0]):
        if guarded[i] == 0:
            continue
        _, end_z = lowest_end(caps, i)
        if end_z - radius[i] - point_z < reach:
            n_floor += 1
    if n_floor == 0:
        return -1
    if n_src + n_floor > pts.shape[0]:
        raise ValueError("floor points: the perceived cloud exceeds the buffer's capacity")
    for k in range(n_src):
        for c in range(3):
            pts[k, c] = src_pts[k, c]
            vel[k, c] = src_vel[k, c]
        ids[k] = src_ids[k]
    center, axis = caps[0], caps[1]
    k = n_src
    for i in range(radius.shape[0]):
        if guarded[i] == 0:
            continue
        s, end_z = lowest_end(caps, i)
        if end_z - radius[i] - point_z >= reach:
            continue
        pts[k, 0] = center[i, 0] + s * axis[i, 0]
        pts[k, 1] = center[i, 1] + s * axis[i, 1]
        # a segment end below the points' level (the link deep in the floor) gets its point
        # just under it, so that the damper still pushes it up, never down
        pts[k, 2] = min(point_z, end_z - 1e-3)
        vel[k, 0] = 0.0
        vel[k, 1] = 0.0
        vel[k, 2] = 0.0
        ids[k] = FLOOR_ID
        k += 1
    return k


def _may_come_near(body: BodyModel, kin: Kinematics, height: float) -> NDArray[np.bool_]:
    """Per capsule: False only if it stays above ``height`` (m) in every configuration.

    That is, its joint's origin stays put over five joint positions (the current one and four
    random ones; a moving origin moves at almost every sample), after which ``kin`` is
    restored, and the capsule cannot reach below ``height`` around that origin.
    """
    model = kin.model
    q_saved = np.array(kin.q)
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(model.lowerPositionLimit), np.asarray(model.upperPositionLimit)
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    origins = []
    for q in (q_saved, *rng.uniform(lo, hi, (4, len(q_saved)))):
        kin.update(q)
        origins.append([np.array(kin.data.oMi[int(j)].translation) for j in body.joint])
    body.update(kin)  # the last sample: capsule ends around their (possibly fixed) origins
    ends = (body.a, body.b)
    near = np.ones(body.n, dtype=bool)
    for i in range(body.n):
        o = origins[0][i]
        if all(np.allclose(sample[i], o, atol=1e-9) for sample in origins):
            extent = max(float(np.linalg.norm(e[i] - o)) for e in ends) + body.radius[i]
            near[i] = o[2] - extent < height
    kin.update(q_saved)
    body.update(kin)
    return near


class FloorPoints:
    """Augments a perceived cloud with the floor's control points (see the module docstring).

    Args:
        body: the body model (read after its :meth:`~BodyModel.update` for this cycle).
        kin: its kinematics (sampled at construction to find the capsules that cannot reach
            the floor, then restored to its joint positions).
        z: height (m, base frame) of the floor or table plane.
        clearance: the distance (m) the capsules must keep from the plane.
        depth: how far (m) below the plane the points lie (the controller's ``d_s`` minus
            ``clearance``); ``0 <= depth``.
        reach: capsules whose lowest surface point is this far (m) or more above the points
            get none (the controller's influence distance).
        capacity: the largest perceived cloud.

    Attributes:
        guarded: (n,) the capsules that get floor points.
        cloud: the augmented cloud of the last :meth:`apply` that added points (the
            perceived rows with their sensor ids, then the floor rows, :data:`FLOOR_ID`).
        added: floor points added by the last :meth:`apply`.

    """

    def __init__(
        self,
        body: BodyModel,
        kin: Kinematics,
        z: float,
        clearance: float,
        depth: float,
        reach: float,
        capacity: int,
    ) -> None:
        if depth < 0.0 or not reach > 0.0:
            raise ValueError(f"floor points: depth {depth} must be >= 0 and reach {reach} > 0")
        self.body = body
        self.point_z = float(z - depth)
        self.reach = float(reach)
        self.cloud = ObstacleCloud(capacity=capacity + body.n)
        self.guarded = body.movable & _may_come_near(body, kin, z + clearance)
        self._guarded = self.guarded.astype(np.int64)
        c = self.cloud
        self._dst: CloudArrays = fields((c.points, c.velocities, c.sensor_ids))
        self.added = 0
        self.apply(ObstacleCloud(capacity=1))  # compile (or load) the kernel now
        self.added = 0

    def apply(self, perceived: ObstacleCloud) -> ObstacleCloud:
        """``perceived`` itself if no capsule is near the floor, else :attr:`cloud` with it."""
        b = self.body
        n = _with_floor(
            b.capsules,
            self._guarded,
            self.point_z,
            self.reach,
            perceived.points,
            perceived.velocities,
            perceived.sensor_ids,
            perceived.n,
            self._dst,
        )
        if n < 0:
            self.added = 0
            return perceived
        self.added = n - perceived.n
        self.cloud.n = n
        self.cloud.t = perceived.t
        return self.cloud
