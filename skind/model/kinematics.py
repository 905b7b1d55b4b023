"""Forward kinematics and Jacobians with pinocchio, from the robot's kinematic URDF.

Frames: everything is expressed in the robot's base frame (``panda_link0``). Jacobians are
``LOCAL_WORLD_ALIGNED``: linear rows give the velocity (m/s) of the frame's origin (or of the given
point) in base-frame axes, angular rows the angular velocity (rad/s) in base-frame axes.

Call :meth:`Kinematics.update` once per cycle with the measured joints; every query after it
reuses the computed placements and joint Jacobians (no second pass over the tree). Kernels read
the placements in place through :func:`placement_view`, one zero-copy array per vector of SE3.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.lib.stride_tricks import as_strided

from hal.types import FloatArray
from skind.model.robots import urdf_path

_WORLD_ALIGNED = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

#: doubles per pinocchio SE3 in a placement vector: a column-major 3x3 rotation, then the
#: translation (a row of :func:`placement_view`).
SE3_DOUBLES = 12


def resolve_urdf(urdf: str) -> str:
    """Turn a URDF reference into an absolute path.

    ``skind:NAME`` is robot NAME's kinematic model shipped with skind (no meshes; see
    :mod:`skind.model.robots`), ``pybullet_data:REL`` is REL inside the pybullet_data package
    (needs pybullet, the ``sim`` extra); other paths are returned as they are, made absolute.
    """
    if urdf.startswith("skind:"):
        return str(urdf_path(urdf.split(":", 1)[1]))
    if urdf.startswith("pybullet_data:"):
        import pybullet_data

        return os.path.join(pybullet_data.getDataPath(), urdf.split(":", 1)[1])
    return os.path.abspath(os.path.expanduser(urdf))


def placement_view(placements: Any) -> FloatArray | None:
    """A zero-copy (n, 12) view of a pinocchio vector of SE3 (``data.oMi``, ``data.oMf``).

    Row k is placement k: its rotation column-major (``R[r, c]`` at ``3 c + r``), then its
    translation (m). pinocchio keeps such a vector as one contiguous block of SE3 that never
    moves, so the view follows every later update. None when the element addresses do not
    confirm that layout; then read the elements one by one.
    """
    n = len(placements)
    if n == 0:
        return None
    rots = [placements[k].rotation for k in range(n)]
    poss = [placements[k].translation for k in range(n)]
    base = int(rots[0].__array_interface__["data"][0])
    step = SE3_DOUBLES * 8
    contiguous = all(
        r.dtype == np.float64
        and r.flags.f_contiguous
        and int(r.__array_interface__["data"][0]) == base + step * k
        and int(p.__array_interface__["data"][0]) == base + step * k + 72
        for k, (r, p) in enumerate(zip(rots, poss, strict=True))
    )
    if not contiguous:
        return None
    return np.asarray(as_strided(rots[0], shape=(n, SE3_DOUBLES), strides=(step, 8)))


def rpy_matrix(rpy: Sequence[float]) -> FloatArray:
    """Rotation matrix of URDF roll-pitch-yaw angles (rad): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return np.asarray(pin.rpy.rpyToMatrix(float(rpy[0]), float(rpy[1]), float(rpy[2])))


class Kinematics:
    """Pinocchio model of the arm reduced to its controlled joints, plus a tool frame.

    Args:
        urdf: URDF path (``skind:`` and ``pybullet_data:`` prefixes allowed).
        joints: controlled joint names, in command order; every other joint is locked at 0.
        tool_link: link the tool frame hangs from.
        tool_xyz: tool origin in ``tool_link`` (m).
        tool_rpy: tool orientation in ``tool_link`` (rad).
    """

    TOOL_FRAME = "skind_tool"

    def __init__(
        self,
        urdf: str,
        joints: Sequence[str],
        tool_link: str = "panda_link8",
        tool_xyz: Sequence[float] = (0.0, 0.0, 0.1034),
        tool_rpy: Sequence[float] = (0.0, 0.0, -np.pi / 4),
    ) -> None:
        path = resolve_urdf(urdf)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"URDF not found: {path}")
        full = pin.buildModelFromUrdf(path)
        missing = [j for j in joints if not full.existJointName(j)]
        if missing:
            raise ValueError(f"{path}: joints {missing} not in the URDF")
        lock = [jid for jid in range(1, full.njoints) if full.names[jid] not in joints]
        model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
        if [model.names[i] for i in range(1, model.njoints)] != list(joints):
            raise ValueError(
                f"{path}: joints {list(joints)} must be the URDF's chain order "
                f"{[model.names[i] for i in range(1, model.njoints)]}"
            )
        if not model.existFrame(tool_link):
            raise ValueError(f"{path}: tool link {tool_link!r} not in the URDF")
        parent_frame = model.getFrameId(tool_link)
        parent = model.frames[parent_frame]
        placement = parent.placement * pin.SE3(rpy_matrix(tool_rpy), np.asarray(tool_xyz, float))
        frame = pin.Frame(
            self.TOOL_FRAME, parent.parentJoint, parent_frame, placement, pin.FrameType.OP_FRAME
        )
        model.addFrame(frame)
        self.model = model
        self.data = model.createData()
        self.nq = model.nq
        self.urdf_path = path
        self.joint_names = tuple(joints)
        self.tool_id = model.getFrameId(self.TOOL_FRAME)
        self.q = np.zeros(self.nq)
        self._J6 = np.zeros((6, self.nq))
        self._tool_pose: tuple[FloatArray, FloatArray] | None = None
        self._tool_pose_of: object = None  # the data object _tool_pose was made for
        self.update(self.q)

    # -- per-cycle -------------------------------------------------------------------------
    def update(self, q: FloatArray) -> None:
        """Compute placements of every joint and frame and the joint Jacobians at ``q`` (rad)."""
        self.q[:] = q
        pin.computeJointJacobians(self.model, self.data, self.q)
        pin.updateFramePlacements(self.model, self.data)

    # -- queries (valid after update) ------------------------------------------------------
    def frame_id(self, name: str) -> int:
        """Index of a frame (link or joint name); ValueError if unknown."""
        if not self.model.existFrame(name):
            raise ValueError(f"frame {name!r} not in the model")
        return int(self.model.getFrameId(name))

    def link_joint(self, link: str) -> int:
        """Index of the joint that moves ``link`` (0 = the fixed base)."""
        return int(self.model.frames[self.frame_id(link)].parentJoint)

    def frame_pose(self, frame_id: int) -> tuple[FloatArray, FloatArray]:
        """Position (3,) m and rotation (3, 3) of a frame in the base frame."""
        oMf = self.data.oMf[frame_id]
        return oMf.translation, oMf.rotation

    def frame_transform(self, frame_id: int) -> FloatArray:
        """Homogeneous 4x4 transform base <- frame."""
        return np.asarray(self.data.oMf[frame_id].homogeneous)

    def tool_pose(self) -> tuple[FloatArray, FloatArray]:
        """Tool (end-effector) position (3,) m and rotation (3, 3) in the base frame.

        Live views of ``data.oMf`` (:func:`placement_view`), made once per data object; where
        pinocchio's layout is not confirmed, fetched anew as :meth:`frame_pose`.
        """
        if self._tool_pose_of is not self.data:
            self._tool_pose_of = self.data
            frames = placement_view(self.data.oMf)
            self._tool_pose = None
            if frames is not None:
                row = frames[self.tool_id]
                self._tool_pose = (row[9:], row[:9].reshape((3, 3), order="F"))
        if self._tool_pose is not None:
            return self._tool_pose
        return self.frame_pose(self.tool_id)

    def frame_jacobian(self, frame_id: int, out: FloatArray | None = None) -> FloatArray:
        """6 x nq Jacobian of a frame (linear rows first), base-frame axes."""
        J = pin.getFrameJacobian(self.model, self.data, frame_id, _WORLD_ALIGNED)
        if out is None:
            return np.asarray(J)
        out[:] = J
        return out

    def tool_jacobian(self) -> FloatArray:
        """6 x nq Jacobian of the tool frame."""
        return self.frame_jacobian(self.tool_id)

    def point_jacobian(
        self, frame_id: int, point: FloatArray, out: FloatArray | None = None
    ) -> FloatArray:
        """3 x nq Jacobian of a point rigidly attached to a frame's body, given in the base frame.

        ``J_p = J_v(frame) - [p - o_frame]_x J_w(frame)``: the velocity of any point on the link,
        not only of the frame origin.
        """
        J6 = pin.getFrameJacobian(self.model, self.data, frame_id, _WORLD_ALIGNED)
        r = point - self.data.oMf[frame_id].translation
        res = out if out is not None else np.empty((3, self.nq))
        res[:] = J6[:3] - _skew_times(r, J6[3:])
        return res

    def manipulability(self, J: FloatArray | None = None) -> float:
        """Yoshikawa manipulability ``sqrt(det(J J^T))`` of the tool Jacobian, or of ``J``."""
        if J is None:
            J = self.tool_jacobian()
        return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))


def _skew_times(r: FloatArray, M: FloatArray) -> FloatArray:
    """Return ``[r]_x M`` for a (3,) vector and a (3, n) matrix."""
    out = np.empty_like(M)
    out[0] = r[1] * M[2] - r[2] * M[1]
    out[1] = r[2] * M[0] - r[0] * M[2]
    out[2] = r[0] * M[1] - r[1] * M[0]
    return out
