"""Builds a controller by name."""

from __future__ import annotations

from skind.config import (
    PANDA_CAPSULES,
    BodyConfig,
    CapsuleConfig,
    FlaccoConfig,
    IkConfig,
    JointBoxConfig,
    JointLimits,
    QpConfig,
)
from skind.control.base import Controller, ControlStatus, JointVelocityBox
from skind.control.flacco import FlaccoController, flacco_magnitude
from skind.control.ik import IkController
from skind.control.qp import QpController
from skind.control.task import TaskRef
from skind.model.body import BodyModel, Proximity
from skind.model.kinematics import Kinematics

__all__ = [
    "CONTROLLER_KINDS",
    "PANDA_CAPSULES",
    "BodyConfig",
    "BodyModel",
    "CapsuleConfig",
    "ControlStatus",
    "Controller",
    "FlaccoConfig",
    "FlaccoController",
    "IkController",
    "JointBoxConfig",
    "JointVelocityBox",
    "Proximity",
    "QpConfig",
    "QpController",
    "TaskRef",
    "flacco_magnitude",
    "make_controller",
]

#: the controller kinds :func:`make_controller` builds.
CONTROLLER_KINDS = ("none", "qp", "flacco")


def make_controller(
    kind: str,
    kin: Kinematics,
    limits: JointLimits,
    ik: IkConfig,
    period: float,
    *,
    qp: QpConfig | None = None,
    flacco: FlaccoConfig | None = None,
    body: BodyModel | BodyConfig | None = None,
    box: JointBoxConfig | None = None,
) -> Controller:
    """Build the controller ``kind``.

    Args:
        kind: ``none``, ``qp`` or ``flacco``.
        kin: the kinematics the controller will be called with.
        limits: joint limits.
        ik: IK parameters (all three use the same nominal IK).
        period: control period (s).
        qp: parameters of ``qp``.
        flacco: parameters of ``flacco``.
        body: a shared body model (e.g. the one the self-filter uses) or its configuration;
            ``none`` uses it only to report ``min_distance``.
        box: the joint-velocity box's acceleration fraction.

    Raises:
        ValueError: unknown ``kind`` (the message lists the valid ones) or invalid parameters.

    """
    if kind == "none":
        shared = body if isinstance(body, BodyModel) else BodyModel(kin, body)
        return IkController(limits, ik, period, box=box, body=shared)
    if kind == "qp":
        return QpController(kin, limits, ik, period, qp, body, box=box)
    if kind == "flacco":
        return FlaccoController(kin, limits, ik, period, flacco, body, box=box)
    raise ValueError(f"unknown controller {kind!r}; expected one of {list(CONTROLLER_KINDS)}")
