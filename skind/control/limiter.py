"""Jerk-limited joint-velocity filter with ruckig (velocity interface, one step per cycle).

Every command passes through :class:`Limiter`: the target velocity (rad/s) is clipped to the
velocity limit, and ruckig moves the commanded velocity towards it with bounded acceleration
(rad/s^2) and jerk (rad/s^3). A controlled stop is the same filter with a zero target: the arm
brakes within its limits. Every ruckig outcome is mapped, including errors and unknown codes;
on an error the limiter brakes with a second, independent ruckig instance (and, should that fail
too, with a hand-made acceleration ramp).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence

import numpy as np
import ruckig

from hal.jit import kernel
from hal.types import FloatArray


class LimiterOutcome(enum.IntEnum):
    """What one :meth:`Limiter.step` did."""

    #: still moving towards the target velocity.
    WORKING = 0
    #: the commanded velocity equals the target (with zero acceleration).
    FINISHED = 1
    #: ruckig failed (error code or exception); the fallback brake produced the command.
    ERROR = 2


_RESULT_OUTCOME = {
    ruckig.Result.Working: LimiterOutcome.WORKING,
    ruckig.Result.Finished: LimiterOutcome.FINISHED,
}


class Limiter:
    """Ruckig in the velocity interface, built once with fixed size.

    Args:
        dq_max: velocity limits (rad/s).
        ddq_max: acceleration limits (rad/s^2).
        dddq_max: jerk limits (rad/s^3).
        period: control period (s).
        margin: fraction of each limit used (0 < margin <= 1), headroom for sampling.
    """

    def __init__(
        self,
        dq_max: Sequence[float],
        ddq_max: Sequence[float],
        dddq_max: Sequence[float],
        period: float,
        margin: float = 0.95,
    ) -> None:
        if not 0.0 < margin <= 1.0:
            raise ValueError(f"limiter margin must be in (0, 1], got {margin}")
        self.n = len(dq_max)
        self.period = period
        self.v_max = np.asarray(dq_max, dtype=float) * margin
        self.a_max = np.asarray(ddq_max, dtype=float) * margin
        self.j_max = np.asarray(dddq_max, dtype=float) * margin
        self._otg, self._inp, self._out = self._velocity_filter()
        # a second, independent instance used only to brake when the first one fails
        self._brake_otg, self._brake_inp, self._brake_out = self._velocity_filter()
        #: commanded velocity (rad/s), acceleration (rad/s^2), jerk (rad/s^3) of the last step
        self.velocity = np.zeros(self.n)
        self.acceleration = np.zeros(self.n)
        self.jerk = np.zeros(self.n)
        self._target = np.zeros(self.n)
        self.errors = 0
        self.last_error: str | None = None
        self.reset(np.zeros(self.n))
        _clip_target(self._target, self.v_max, self._target)  # compile before the first cycle
        self.at_rest()

    def _velocity_filter(
        self,
    ) -> tuple[ruckig.Ruckig, ruckig.InputParameter, ruckig.OutputParameter]:
        """A ruckig instance in the velocity interface with this limiter's limits, target 0."""
        otg = ruckig.Ruckig(self.n, self.period)
        inp = ruckig.InputParameter(self.n)
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.synchronization = ruckig.Synchronization.No
        inp.max_velocity = self.v_max.tolist()
        inp.max_acceleration = self.a_max.tolist()
        inp.max_jerk = self.j_max.tolist()
        inp.target_velocity = [0.0] * self.n
        inp.target_acceleration = [0.0] * self.n
        return otg, inp, ruckig.OutputParameter(self.n)

    def reset(self, velocity: FloatArray, acceleration: FloatArray | None = None) -> None:
        """Start from a measured state (rad/s, rad/s^2), e.g. at activation or after a fault."""
        self.velocity[:] = velocity
        self.acceleration[:] = 0.0 if acceleration is None else acceleration
        self.jerk[:] = 0.0
        self._inp.current_position = [0.0] * self.n
        self._inp.current_velocity = self.velocity.tolist()
        self._inp.current_acceleration = self.acceleration.tolist()

    def step(self, target: FloatArray) -> LimiterOutcome:
        """Advance one period towards ``target`` (rad/s); the command is in ``self.velocity``."""
        tgt = self._target
        # a NaN or inf anywhere: never pass it on; brake instead (target 0)
        _clip_target(target, self.v_max, tgt)
        inp, out = self._inp, self._out
        inp.target_velocity = tgt.tolist()
        try:
            result = self._otg.update(inp, out)
        except (RuntimeError, ruckig.RuckigError) as exc:
            return self._fail(f"ruckig raised: {exc}")
        outcome = _RESULT_OUTCOME.get(result)
        if outcome is None:
            return self._fail(f"ruckig returned {result!r}")
        self.velocity[:] = out.new_velocity
        self.acceleration[:] = out.new_acceleration
        self.jerk[:] = out.new_jerk
        out.pass_to_input(inp)
        return outcome

    def stop(self) -> LimiterOutcome:
        """One step of a controlled stop (zero target); FINISHED once at rest."""
        self._target[:] = 0.0
        return self.step(self._target)

    def at_rest(self, tol: float = 1e-6) -> bool:
        """True when the commanded velocity and acceleration are zero (within ``tol``)."""
        return _at_rest(self.velocity, self.acceleration, tol)

    def _fail(self, why: str) -> LimiterOutcome:
        """Brake to zero with the independent brake instance (or, if that fails too, by hand)."""
        self.errors += 1
        self.last_error = why
        b, bo = self._brake_inp, self._brake_out
        b.current_position = [0.0] * self.n
        b.current_velocity = self.velocity.tolist()
        b.current_acceleration = self.acceleration.tolist()
        try:
            result = self._brake_otg.update(b, bo)
        except (RuntimeError, ruckig.RuckigError):
            result = ruckig.Result.Error
        if result in _RESULT_OUTCOME:
            self.velocity[:] = bo.new_velocity
            self.acceleration[:] = bo.new_acceleration
            self.jerk[:] = bo.new_jerk
        else:
            self._hand_brake()
        self._inp.current_velocity = self.velocity.tolist()
        self._inp.current_acceleration = self.acceleration.tolist()
        return LimiterOutcome.ERROR

    def _hand_brake(self) -> None:
        """Last resort: decelerate at the acceleration limit, ramped by the jerk limit."""
        T = self.period
        want = np.clip(-self.velocity / T, -self.a_max, self.a_max)
        acc = np.clip(want, self.acceleration - self.j_max * T, self.acceleration + self.j_max * T)
        new_v = self.velocity + acc * T
        crossed = new_v * self.velocity < 0.0
        new_v[crossed] = 0.0  # never brake through zero into the opposite direction
        acc[crossed] = 0.0
        self.jerk[:] = (acc - self.acceleration) / T
        self.velocity[:] = new_v
        self.acceleration[:] = acc


class CommandMonitor:
    """Largest |velocity|, |acceleration| and |jerk| of the commanded stream, as limit ratios.

    Acceleration and jerk are backward differences of the commanded velocity over one period,
    as the robot's controller sees them (libfranka differentiates commands the same way).
    """

    def __init__(
        self,
        dq_max: Sequence[float],
        ddq_max: Sequence[float],
        dddq_max: Sequence[float],
        period: float,
    ) -> None:
        self.inv_v = 1.0 / np.asarray(dq_max, dtype=float)
        self.inv_a = 1.0 / (np.asarray(ddq_max, dtype=float) * period)
        self.inv_j = 1.0 / (np.asarray(dddq_max, dtype=float) * period * period)
        n = len(dq_max)
        self._inv = np.stack([self.inv_v, self.inv_a, self.inv_j])
        # rows: last velocity, its first and second backward differences (per period)
        self._hist = np.zeros((3, n))
        self._max = np.zeros(3)
        self.samples = 0
        _observe(self._hist[0], self._hist, self._inv, 0, self._max)  # compile now
        self._hist[:] = 0.0
        self._max[:] = 0.0

    @property
    def max_velocity_ratio(self) -> float:
        """Largest ``|v| / dq_max`` so far."""
        return float(self._max[0])

    @property
    def max_acceleration_ratio(self) -> float:
        """Largest ``|dv / T| / ddq_max`` so far."""
        return float(self._max[1])

    @property
    def max_jerk_ratio(self) -> float:
        """Largest ``|d2v / T^2| / dddq_max`` so far."""
        return float(self._max[2])

    def reset(self, velocity: FloatArray) -> None:
        """Restart differencing from ``velocity`` (rad/s), e.g. after a fault; keeps the maxima."""
        self._hist[0] = velocity
        self._hist[1] = 0.0
        self.samples = 0

    def observe(self, v: FloatArray) -> None:
        """Account for the next commanded velocity (rad/s)."""
        _observe(v, self._hist, self._inv, self.samples, self._max)
        self.samples += 1

    def as_dict(self) -> dict[str, float]:
        """The three ratios."""
        return {
            "max_velocity_ratio": self.max_velocity_ratio,
            "max_acceleration_ratio": self.max_acceleration_ratio,
            "max_jerk_ratio": self.max_jerk_ratio,
        }


@kernel
def _clip_target(target: FloatArray, v_max: FloatArray, out: FloatArray) -> None:
    """``out = clip(target, -v_max, v_max)``, or zeros if ``target`` holds a NaN or inf."""
    total = 0.0
    for c in range(target.shape[0]):
        total += target[c]
    if not math.isfinite(total):
        out[:] = 0.0
        return
    for c in range(target.shape[0]):
        out[c] = min(max(target[c], -v_max[c]), v_max[c])


@kernel
def _at_rest(velocity: FloatArray, acceleration: FloatArray, tol: float) -> bool:
    """``|velocity| <= tol`` and ``|acceleration| <= tol`` everywhere."""
    for c in range(velocity.shape[0]):
        if not (abs(velocity[c]) <= tol and abs(acceleration[c]) <= tol):
            return False
    return True


@kernel
def _observe(
    v: FloatArray, hist: FloatArray, inv: FloatArray, samples: int, maxima: FloatArray
) -> None:
    """One :meth:`CommandMonitor.observe`: differences into ``hist``, ratios into ``maxima``.

    ``hist`` rows: previous velocity, first difference, second difference; ``inv`` rows: the
    reciprocal velocity, per-period acceleration and per-period^2 jerk limits.
    """
    n = v.shape[0]
    for c in range(n):
        dv = v[c] - hist[0, c]  # rad/s per period
        hist[2, c] = dv - hist[1, c]
        hist[1, c] = dv
        hist[0, c] = v[c]
    for row in range(3):
        if row > samples:  # a difference needs that many earlier samples
            break
        peak = abs(hist[row, 0]) * inv[row, 0]
        for c in range(1, n):
            r = abs(hist[row, c]) * inv[row, c]
            if r > peak:
                peak = r
        if peak > maxima[row]:
            maxima[row] = peak
