"""Routing friction as the controller sees it: which tension the arm feels, from pulley motion.

The load cells sit at the motor end of each wire's routing. A wire sliding towards the motor
(reel-in) drags friction along with the arm's pull, so the cell reads more than the arm feels:
T_arm = T_cell exp(-mu phi); paying out reverses it, T_arm = T_cell exp(+mu phi) (the capstan
law). At a reversal the friction does not turn round at once: over a presliding travel of a few
tens of micrometres the wire's contact shears elastically before it slides (Dahl). So the
ratio r_j = T_arm / T_cell follows

    r <- r_end + (r - r_end) exp(-|ds| / x_presliding),  r_end = exp(-+mu phi) by sign(ds),

driven by the reel-in increments ds of the commanded pulley angle (the drive follows its
command within its ~40 Hz bandwidth; the command is free of encoder quantisation, whose single
counts would otherwise flip the estimated direction at a hold). Standing still keeps r: that is
the stiction a held wire keeps.

Only controller configuration enters: mu, phi and the presliding travel are keys of
`configs/control.yaml` (datasheet values; calibration can fit them), never the plant's.
"""

from __future__ import annotations

import math

from controller.control_types import Pair


class RoutingFrictionEstimate:
    """Per-wire estimate of r_j = T_arm / T_cell (dimensionless), scalar float state.

    coefficient: capstan mu; wrap_angle_rad: phi; presliding_m: travel (m) over which the
    friction turns round. A coefficient of 0 makes r = 1 always (compensation off).
    """

    def __init__(self, coefficient: float, wrap_angle_rad: float, presliding_m: float) -> None:
        capstan = math.exp(coefficient * wrap_angle_rad)
        self.reel_in_ratio = 1.0 / capstan   # wire moving towards the motor
        self.pay_out_ratio = capstan         # wire moving towards the arm
        self.presliding_m = presliding_m
        self.enabled = coefficient > 0.0
        self.ratio: Pair = (1.0, 1.0)

    def reset(self, ratio: Pair = (1.0, 1.0)) -> None:
        self.ratio = ratio

    def update(self, reel_in_step_m: Pair) -> Pair:
        """Advance by each wire's reel-in increment (m); returns the new (r1, r2)."""
        if not self.enabled:
            return self.ratio
        ratio1, ratio2 = self.ratio
        self.ratio = (self._advance(ratio1, reel_in_step_m[0]),
                      self._advance(ratio2, reel_in_step_m[1]))
        return self.ratio

    def _advance(self, ratio: float, step_m: float) -> float:
        if step_m == 0.0:
            return ratio
        end = self.reel_in_ratio if step_m > 0.0 else self.pay_out_ratio
        return end + (ratio - end) * math.exp(-abs(step_m) / self.presliding_m)
