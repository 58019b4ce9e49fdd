"""Analytical redundancy for the load cells: each tension against what the model predicts.

Near the reference state a reel-in ds changes the tensions by dT = C^-1 ds (the control law's
compliance C: wire stretch plus the arm bending away). So while tracking, the tensions the
pulleys should have produced are

    T_pred = T_desired + C^-1 r (pulley_measured - zero - feedforward),

with the last cycle's desired tensions and feedforward. A load cell that reads far from its
prediction for `MISMATCH_S` is TENSION_MISMATCH: a forged or stuck reading while the real wire
is somewhere else (issue 17, finding 3: forged frames read 0.3 N while the wire went to 39 N).

The bound is the model's uncertainty, per cycle (`TensionBound`). In the antagonistic pair
the tensions follow the common-mode reel-in: pulling one wire bends the arm away, so the model's
C^-1 is all but singular in the differential mode and stiff in the common one, which only the
wires' compliance sets. A real wire more compliant than the model's by a ratio rho (series
compliance of load cells and routing the model has not got) needs (rho - 1) C dT more reel-in
than the feedforward gives, which the PI makes up, and the prediction then reads (rho - 1) dT
too high: the residual grows by (rho - 1) per newton of common tension change from the zero.
Routing friction between cell and arm adds a hysteresis of up to 2 (exp(mu_max phi) - 1) of the
tensions; the joint stiffness's error acts in the differential mode, where C^-1 is ~0, so it
adds nothing. So

    bound = (rho_max - 1) |mean(T) - T_pretension| + 2 (exp(mu_max phi) - 1)(|T1| + |T2|) + floor

with rho_max `model_compliance_max_ratio`, mu_max `routing_friction_max_coefficient`, phi
`routing_wrap_angle_rad` and `tension_check_floor_n` (control.yaml). Measured on the plant family
(sim/variants.py FAMILY, demo script): see docs/safety.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.control_config import ControlConfig
from controller.control_law import TensionController
from controller.control_types import ControlOutput

MISMATCH_S = 0.05  # the residual must stay beyond the bound this long (drive lag, jog steps)


@dataclass(frozen=True)
class TensionBound:
    """bound = per_common_n * |mean(T) - pretension_n| + friction * (|T1| + |T2|) + floor_n."""

    per_common_n: float
    friction: float
    floor_n: float
    pretension_n: float

    @classmethod
    def from_config(cls, control: ControlConfig, pretension_n: float) -> TensionBound:
        hysteresis = 2.0 * (math.exp(control.routing_friction_max_coefficient
                                     * control.routing_wrap_angle_rad) - 1.0)
        return cls(control.model_compliance_max_ratio - 1.0, hysteresis,
                   control.tension_check_floor_n, pretension_n)

    def of(self, tension1_n: float, tension2_n: float) -> float:
        common = abs(0.5 * (tension1_n + tension2_n) - self.pretension_n)
        return (self.per_common_n * common + self.friction * (abs(tension1_n) + abs(tension2_n))
                + self.floor_n)


class TensionCrossCheck:
    """Per-wire residual between the measured and the model-predicted tension."""

    def __init__(self, compliance_m_per_n: np.ndarray, pulley_radius_m: float,
                 bound: TensionBound) -> None:
        stiffness = np.linalg.inv(compliance_m_per_n) * pulley_radius_m  # N per pulley rad
        (self._k11, self._k12), (self._k21, self._k22) = stiffness.tolist()
        self.bound = bound
        self.bound_n = bound.floor_n  # this cycle's bound (N)
        self.max_residual_n = 0.0  # the largest |residual| seen (for benchmarks and docs)
        self.max_ratio = 0.0  # the largest |residual| / bound seen
        self.residual_n = (0.0, 0.0)
        self._beyond_since_s: float | None = None
        self._zero_rad: tuple[float, float] | None = None

    def reset(self) -> None:
        """RESET: a new zero will be taken."""
        self._beyond_since_s = None
        self._zero_rad = None

    def check(self, output: ControlOutput, controller: TensionController,
              measured_rad: tuple[float | None, float | None],
              tension_n: tuple[float | None, float | None], now: float) -> bool:
        """`mismatch` once the controller has its zero (read once per zero) and with both
        readings (the watchdog's staleness checks cover missing ones)."""
        (p1, p2), (t1, t2) = measured_rad, tension_n
        if p1 is None or p2 is None or t1 is None or t2 is None or not controller.zeroed:
            return False
        if self._zero_rad is None:
            zero = controller.pulley_zero_rad
            assert zero is not None  # zeroed
            self._zero_rad = (float(zero[0]), float(zero[1]))
        return self.mismatch(output, self._zero_rad, (p1, p2), (t1, t2), now)

    def mismatch(self, output: ControlOutput, zero_rad: tuple[float, float],
                 measured_rad: tuple[float, float], tension_n: tuple[float, float],
                 now: float) -> bool:
        """True once some load cell has been beyond the bound for `MISMATCH_S`."""
        d1 = measured_rad[0] - zero_rad[0] - output.feedforward_rad[0]
        d2 = measured_rad[1] - zero_rad[1] - output.feedforward_rad[1]
        desired1, desired2 = output.desired_tension_n
        residual1 = tension_n[0] - (desired1 + self._k11 * d1 + self._k12 * d2)
        residual2 = tension_n[1] - (desired2 + self._k21 * d1 + self._k22 * d2)
        self.residual_n = (residual1, residual2)
        worst = max(abs(residual1), abs(residual2))
        if math.isnan(residual1) or math.isnan(residual2):  # no desired tension to compare
            self._beyond_since_s = None
            return False
        self.max_residual_n = max(self.max_residual_n, worst)
        self.bound_n = bound_n = self.bound.of(tension_n[0], tension_n[1])
        self.max_ratio = max(self.max_ratio, worst / bound_n)
        if worst <= bound_n:
            self._beyond_since_s = None
            return False
        if self._beyond_since_s is None:
            self._beyond_since_s = now
        return now - self._beyond_since_s >= MISMATCH_S
