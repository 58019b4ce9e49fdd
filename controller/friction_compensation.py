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


class PreslidingStiffness:
    """The routing's presliding spring, per wire, from the whole commanded pulley travel.

    Until a wire that reversed has travelled a few presliding lengths the routing has not slid
    yet: its contact shear is a spring, and the cell tension moves by T |dr/ds| =
    T |r_end - r| / x_p per metre, where r follows the same Dahl law as the compensation's
    estimate but driven by every command increment (feedback included: this is the wire's
    real motion, and nothing here moves a setpoint). On the paper's arm that is 6-20 kN/m
    against ~0.3 kN/m of the arm bending away, so a loop designed on the sliding compliance
    has 20-60x its gain inside the band and rings at the drive's phase crossover (the
    telemetry's 30-36 Hz bursts at the ends of moves and at holds).
    """

    def __init__(self, coefficient: float, wrap_angle_rad: float, presliding_m: float) -> None:
        self.state = RoutingFrictionEstimate(coefficient, wrap_angle_rad, presliding_m)
        self.enabled = self.state.enabled
        self._end: list[float] = [1.0, 1.0]

    def reset(self) -> None:
        self.state.reset()
        self._end = [1.0, 1.0]

    def update(self, reel_in_step_m: Pair) -> None:
        """The commanded reel-in moved by these steps (m) this cycle."""
        if not self.enabled:
            return
        for wire in (0, 1):
            step = reel_in_step_m[wire]
            if step != 0.0:
                self._end[wire] = (self.state.reel_in_ratio if step > 0.0
                                   else self.state.pay_out_ratio)
        self.state.update(reel_in_step_m)

    def stiffness_n_per_m(self, tension_n: Pair) -> Pair:
        """k_p of each wire at its cell tension (N/m): 0 once the wire slides."""
        if not self.enabled:
            return (0.0, 0.0)
        ratio1, ratio2 = self.state.ratio
        presliding = self.state.presliding_m
        return (max(tension_n[0], 0.0) * abs(self._end[0] - ratio1) / presliding,
                max(tension_n[1], 0.0) * abs(self._end[1] - ratio2) / presliding)
