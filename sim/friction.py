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
        self.ratio = _read_only(np.ones(2))  # no motion history yet: no friction force
        self._pair = (1.0, 1.0)  # the same, as Python floats
        self._reel_in_pair = (float(self.reel_in_ratio[0]), float(self.reel_in_ratio[1]))
        self._pay_out_pair = (float(self.pay_out_ratio[0]), float(self.pay_out_ratio[1]))

    def update(self, reel_in_step_m: FloatArray) -> FloatArray:
        """Advance by the pulleys' reel-in increments ds (2,) m; returns the new ratio (2,)."""
        step1, step2 = (float(step) for step in np.asarray(reel_in_step_m).reshape(2))
        self.update_pair(step1, step2)
        return self.ratio

    def update_pair(self, step1_m: float, step2_m: float) -> tuple[float, float]:
        """`update` on Python floats (the plant's tick): the new ratio (r_1, r_2). A wire
        that did not move keeps its ratio exactly (stiction), so a still plant's problem is
        bit-for-bit the previous one."""
        if not self.enabled or (step1_m == 0.0 and step2_m == 0.0):
            return self._pair
        ratio1, ratio2 = self._pair
        self._pair = (self._towards(0, step1_m, ratio1), self._towards(1, step2_m, ratio2))
        self.ratio = _read_only(np.array(self._pair))
        return self._pair

    def _towards(self, wire: int, step_m: float, ratio: float) -> float:
        if step_m == 0.0:
            return ratio
        end = self._reel_in_pair[wire] if step_m > 0.0 else self._pay_out_pair[wire]
        return end + (ratio - end) * math.exp(-abs(step_m) / self.presliding_m)

    @property
    def max_ratio(self) -> float:
        return float(np.max(self.pay_out_ratio)) if self.enabled else 1.0


def _read_only(ratio: FloatArray) -> FloatArray:
    ratio.flags.writeable = False  # handed out (truth snapshots share it): never changed
    return ratio
