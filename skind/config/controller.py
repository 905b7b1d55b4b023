"""Section ``[controller]``: the controller kind and its IK, goal, box, QP and Flacco settings.

Lengths in metres, speeds in m/s or rad/s.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from skind.config.base import Model, PositiveFloat


class JointBoxConfig(Model):
    """The joint-velocity box every controller respects (algorithms.md §2).

    ``A`` in the position-limit term ``sqrt(2 A (q_max - q))`` is ``accel_fraction * ddq_max``:
    the speed from which the joint can still stop at its limit with that deceleration.
    """

    accel_fraction: float = Field(default=0.5, gt=0.0, le=1.0)


class QpConfig(Model):
    """Controller ``qp``: velocity-damper QP around the ``none`` command (proxsuite)."""

    #: influence distance d_i (m): a capsule whose soft distance is below it gets its damper row.
    d_influence: PositiveFloat = 0.30
    #: safety distance d_s (m, capsule surface to obstacle point) the damper never lets d cross.
    d_safe: PositiveFloat = 0.05
    #: keep every movable capsule above the floor or table plane the arm stands on
    #: (skind.control.floor); false: no floor (an arm mounted on a wall or a ceiling).
    floor: bool = True
    #: height (m, base frame) of that plane.
    floor_z: float = 0.0
    #: clearance (m) each movable capsule keeps from that plane: smaller than d_safe, since the
    #: plane is known, not a noisy reading.
    floor_clearance: PositiveFloat = 0.01
    #: headway (s): an obstacle approaching at v m/s is kept d_safe + headway * v away (the
    #: damper's equilibrium distance grows with the approach speed).
    headway: float = Field(default=0.06, ge=0.0, le=0.5)
    #: hold time (s) of a capsule's obstacle approach rate when the estimate drops out (it
    #: decays with this time constant); 0 uses each cycle's estimate alone.
    rate_hold_s: float = Field(default=0.4, ge=0.0, le=2.0)
    #: approach rates slower than this (m/s) are not held (range noise: 2 mm over a 20 ms
    #: reading period is 0.14 m/s before smoothing).
    rate_floor: float = Field(default=0.3, ge=0.0)
    #: the same once a capsule is more than 1 cm inside d_safe: there an obstacle that keeps
    #: closing in gives slow, noisy rate estimates, and these are held too.
    rate_floor_close: float = Field(default=0.1, ge=0.0)
    #: damper gain xi (m/s): allowed approach speed is xi (d - d_s) / (d_i - d_s).
    xi: PositiveFloat = 1.0
    #: smoothing length L (m) of the soft-minimum distance of a capsule to the cloud; the soft
    #: minimum lies at most L log(N) below the nearest point's distance.
    smoothing: float = Field(default=0.003, gt=0.0, le=0.05)
    #: weight of the end-effector task deviation ||J (qdot - qdot_nom)||^2.
    task_weight: PositiveFloat = 1.0
    #: weight of the joint deviation ||qdot - qdot_nom||^2 (regularisation, keeps H > 0).
    regularization: PositiveFloat = 1e-2
    #: proxsuite absolute tolerance (rad/s, m/s).
    eps_abs: PositiveFloat = 1e-5
    #: proxsuite outer-iteration cap per solve; reaching it counts as a failed solve.
    max_iter: int = Field(default=20, ge=1)
    #: proxsuite inner-iteration cap per outer iteration: a solve does at most
    #: ``max_iter * max_iter_in`` Newton steps.
    max_iter_in: int = Field(default=5, ge=1)
    #: Newton steps per cycle over all its solves (hard, relaxed, hold); when they are spent
    #: the cycle takes what it has or stops. Bounds the solver's time per cycle.
    iteration_budget: int = Field(default=100, ge=1)
    #: accepted damper-row violation of a returned solution (m/s) before it counts as failed.
    row_tolerance: PositiveFloat = 1e-4

    @model_validator(mode="after")
    def _check(self) -> QpConfig:
        if not self.d_safe < self.d_influence:
            raise ValueError(
                f"d_safe {self.d_safe} m must be below d_influence {self.d_influence} m"
            )
        if not self.floor_clearance <= self.d_safe:
            raise ValueError(
                f"floor_clearance {self.floor_clearance} m must not exceed d_safe {self.d_safe} m"
            )
        return self


class FlaccoConfig(Model):
    """Controller ``flacco``: depth-space repulsion on the EE, joint bounds from the body."""

    #: sigmoid shape factor alpha.
    alpha: PositiveFloat = 6.0
    #: distance rho (m) beyond which an obstacle is ignored (the sigmoid is clipped to 0).
    rho: PositiveFloat = 0.4
    #: repulsion speed scale V_max (m/s).
    v_max: PositiveFloat = 0.21
    #: links whose capsules form the end effector that gets the repulsive velocity.
    ee_links: tuple[str, ...] = ("panda_hand",)
    #: per-joint speed V_max,i of the body bounds as a fraction of the joint velocity limit.
    joint_speed_fraction: float = Field(default=1.0, gt=0.0, le=1.0)
    #: |(J_p^T n)_i| (m/rad) below which joint i counts as not moving the point.
    sign_tolerance: PositiveFloat = 1e-6


class IkConfig(Model):
    """Damped pseudoinverse IK with null-space joint-limit avoidance (controller ``none``)."""

    #: Cartesian position gain (1/s): commanded EE velocity = gain * error, capped.
    position_gain: PositiveFloat = 3.0
    orientation_gain: PositiveFloat = 3.0
    #: damping: lambda = lambda0 * (1 - w/w0)^2 when manipulability w < w0.
    damping_lambda0: float = Field(default=0.05, ge=0.0)
    damping_w0: PositiveFloat = 0.02
    #: null-space joint-centering gain k (qdot0 = -k grad H), k > 0 moves away from limits.
    null_gain: float = Field(default=1.0, ge=0.0)
    #: default and maximum end-effector speed (m/s); a goal's max_speed is capped by the latter.
    default_speed: PositiveFloat = 0.25
    max_speed: PositiveFloat = 0.5
    max_angular_speed: PositiveFloat = 1.0


class GoalConfig(Model):
    """When a goal counts as reached."""

    tolerance: PositiveFloat = 0.005
    orientation_tolerance: PositiveFloat = 0.02
    #: joint speed (rad/s) under which the arm counts as settled.
    settle_speed: PositiveFloat = 0.02


class ControllerConfig(Model):
    """Which controller computes the joint-velocity command."""

    kind: Literal["none", "qp", "flacco"] = "qp"
    ik: IkConfig = IkConfig()
    goal: GoalConfig = GoalConfig()
    qp: QpConfig = QpConfig()
    flacco: FlaccoConfig = FlaccoConfig()
    box: JointBoxConfig = JointBoxConfig()
