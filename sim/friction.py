"""Capstan friction along the wire routing, with Dahl-style stiction around reversals.

The load cell sits at the motor end of the routing. When the pulley reels in, the wire slides
towards the motor and friction adds to the arm's pull: T_cell = T_arm exp(mu phi), so the arm
feels T_arm = r T_cell with r = exp(-mu phi). Paying out reverses it (r = exp(+mu phi)).

At a reversal the friction does not flip at once: the ratio moves towards its new end value
exponentially in the wire travel, r <- r_end + (r - r_end) exp(-|ds| / x_presliding). Standing
still (ds = 0) keeps r where it was, which is the stiction: a held wire keeps whatever ratio
its last motion left, so tension-vs-position curves show hysteresis.
"""

from __future__ import annotations

import math

import numpy as np

from controller.kinematics import FloatArray
from sim.config import FrictionSimConfig


class RoutingFriction:
    """Per-wire friction ratio r_j = T_arm / T_cell, shape (2,), dimensionless."""

    def __init__(self, config: FrictionSimConfig) -> None:
        self.enabled = config.enabled and config.coefficient > 0.0
        wrap = np.asarray(config.wrap_angle_rad, dtype=np.float64)
        capstan = np.exp(config.coefficient * wrap) if self.enabled else np.ones(2)
        self.reel_in_ratio = 1.0 / capstan  # wire moving towards the motor
        self.pay_out_ratio = capstan  # wire moving towards the arm
        self.presliding_m = config.presliding_m
        self.ratio = np.ones(2)  # no motion history yet: no friction force

    def update(self, reel_in_step_m: FloatArray) -> FloatArray:
        """Advance by the pulleys' reel-in increments ds (2,) m; returns the new ratio (2,)."""
        if not self.enabled:
            return self.ratio
        end = np.where(reel_in_step_m > 0.0, self.reel_in_ratio, self.pay_out_ratio)
        decay = np.exp(-np.abs(reel_in_step_m) / self.presliding_m)
        self.ratio = end + (self.ratio - end) * decay
        return self.ratio

    @property
    def max_ratio(self) -> float:
        return float(np.max(self.pay_out_ratio)) if self.enabled else 1.0


def capstan_ratio(coefficient: float, wrap_angle_rad: float) -> float:
    """exp(mu phi): tension ratio across a wrap at full sliding."""
    return math.exp(coefficient * wrap_angle_rad)
