"""The routing's real friction coefficient, from what the tip-load observer cannot absorb.

The law compensates the routing friction with a configured mu (datasheet; the bench family
spans 0.03-0.08 against 0.04). A wrong mu is two errors at once:
- the arm tensions the statics predict from the cells are off by T_j ln(r_j) eps, with
  eps = mu_real / mu - 1 and r_j the law's capstan ratio of wire j;
- the zero pose, the statics at the zero's arm tensions, is off by the same law at the zero:
  the wire-kinematic tip estimate, relative to it, carries a constant offset (0.04-0.05 rad
  over the family: the largest error left, issue 14).
With g = sum_j dA/dT_j T_j ln(r_j) (rad per unit eps, now) and h the same at the zero, the
observer's residual is res = eps_err (g - h) + dA/dF dF. The observer's force takes up
everything slower than its bandwidth, whatever its cause; what it cannot take up is the fast
part of (g - h): every reversal flips the friction within a few presliding lengths, a step of
g the force then needs ~1/w_o to absorb. So eps is identified by regressing the residual on
the regressor's fast part q~ = (g - h) - lowpass_{w_o}(g - h) (scalar recursive least squares
with forgetting), and the law then uses mu (1 + eps) for the compensation, the statics'
arm tensions and the estimate's zero offset eps h. Holds and steady moves carry no q~ and
leave eps alone. A weight hung at once is a step of dF, which the observer absorbs in the
same ~1/w_o as a friction step: if it coincides with a reversal the two look alike. It is
told apart by its size: the friction can explain a residual of at most |eps_err| |q~| (the
eps range spans 1.5), a hung weight leaves 0.1-0.8 rad; a residual beyond
1.5 |q~| + EVENT_NOISE_MULTIPLE x the estimate's noise is a load event, and learning stops
for LOAD_EVENT_HOLD_S (the observer's transient after it).
"""

from __future__ import annotations

import math

from controller.control_types import Pair

SCALE_LIMITS = (-0.5, 1.0)  # eps: the real mu within x0.5-x2 of the configured one
FORGET_S = 5.0  # memory of the regression
STEP_FRACTION = 0.5  # of the least-squares correction taken at once (a margin on the model)
EVENT_NOISE_MULTIPLE = 5.0
# A residual this many noise sigmas beyond friction is a load step large enough to hold the
# tension integrator for (a hung weight leaves 0.1-0.8 rad; move starts and reversals with
# the arm's dynamics up to ~0.03 rad, which must not hold it).
STEP_NOISE_MULTIPLE = 25.0
LOAD_EVENT_HOLD_S = 0.3


class FrictionScaleEstimate:
    """eps = mu_real / mu_configured - 1 from the observer's residual (dimensionless).

    observer_rate_per_s: w_o, the tip-load observer's bandwidth (rad/s); noise_rad: the
    tip estimate's noise (rad); period_s: the loop period. The regressor energy below which
    nothing is learnt is one second of that noise (noise^2 / period).
    """

    def __init__(self, observer_rate_per_s: float, noise_rad: float, period_s: float) -> None:
        self.observer_rate_per_s = observer_rate_per_s
        self.floor_rad2 = noise_rad * noise_rad / period_s
        self.event_rad = EVENT_NOISE_MULTIPLE * noise_rad
        self.step_rad = STEP_NOISE_MULTIPLE * noise_rad
        self.zero_regressor_rad = 0.0  # h
        self.reset()

    def reset(self) -> None:
        self.scale = 0.0
        self._slow_rad = math.nan
        self._energy_rad2 = 0.0
        self._dt = math.nan
        self._alpha = 0.0
        self._forget = 1.0
        self._frozen_s = 0.0
        self.load_event = False  # this cycle's residual is a load step beyond friction

    @property
    def zero_offset_rad(self) -> float:
        """What the estimate's zero is off by with the friction as now estimated (rad)."""
        return self.scale * self.zero_regressor_rad

    def exponent(self) -> float:
        """The power the configured capstan ratio is raised to: ln r scales with mu."""
        return 1.0 + self.scale

    def update(self, residual_rad: float, tip_per_tension: Pair, arm_tension_n: Pair,
               ratio: Pair, dt: float) -> None:
        """One step from the observer's residual and the law's friction state."""
        if not math.isfinite(residual_rad):
            return
        if dt != self._dt:
            self._dt = dt
            self._alpha = 1.0 - math.exp(-self.observer_rate_per_s * dt)
            self._forget = math.exp(-dt / FORGET_S)
        regressor = regressor_rad(tip_per_tension, arm_tension_n, ratio) \
            - self.zero_regressor_rad
        if self._slow_rad != self._slow_rad:  # NaN: the first cycle
            self._slow_rad = regressor
        self._slow_rad += self._alpha * (regressor - self._slow_rad)
        fast = regressor - self._slow_rad
        span = SCALE_LIMITS[1] - SCALE_LIMITS[0]
        beyond_friction = abs(residual_rad) - span * abs(fast)
        self.load_event = beyond_friction > self.step_rad
        if beyond_friction > self.event_rad:
            self._frozen_s = LOAD_EVENT_HOLD_S  # not friction: a load event
        if self._frozen_s > 0.0:
            self._frozen_s -= dt
            return
        self._energy_rad2 = self._forget * self._energy_rad2 + fast * fast
        step = STEP_FRACTION * residual_rad * fast / (self._energy_rad2 + self.floor_rad2)
        low, high = SCALE_LIMITS
        self.scale = max(low, min(high, self.scale + step))


def regressor_rad(tip_per_tension: Pair, arm_tension_n: Pair, ratio: Pair) -> float:
    """g = sum_j dA/dT_j T_j ln(r_j): the tip angle the statics move by per unit eps (rad)."""
    return (tip_per_tension[0] * arm_tension_n[0] * math.log(ratio[0])
            + tip_per_tension[1] * arm_tension_n[1] * math.log(ratio[1]))
