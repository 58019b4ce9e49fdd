"""Analytical redundancy for the load cells: each tension against what the model predicts.

Near the reference state a reel-in ds changes the tensions by dT = C^-1 ds (the control law's
compliance C: wire stretch plus the arm bending away). So while tracking, the tensions the
pulleys should have produced are

    T_pred = T_desired + C^-1 r (pulley_measured - zero - feedforward),

with the last cycle's desired tensions and feedforward. A load cell that reads far from its
prediction for `MISMATCH_S` is TENSION_MISMATCH: a forged or stuck reading while the real wire
is somewhere else (issue 17, finding 3: forged frames read 0.3 N while the wire went to 39 N).

The bound is the model's uncertainty, generously: the model's error on a real arm (friction,
stiffness, series compliance, an unknown tip weight) is exactly what the PI correction makes up,
so the residual of a healthy arm is the correction's tension equivalent, which the correction
bound (`TensionController`, at most what lifts the predicted tension to max_tension_n) keeps
below max_tension_n - min_tension_n. `bound_n` defaults to that span: a sensor that reads
more than the whole allowed tension range away from its wire. Measured on the plant family
(sim/variants.py FAMILY, demo script): see docs/safety.md.
"""

from __future__ import annotations

import math

import numpy as np

from controller.control_law import TensionController
from controller.control_types import ControlOutput

MISMATCH_S = 0.05  # the residual must stay beyond the bound this long (drive lag, jog steps)


class TensionCrossCheck:
    """Per-wire residual between the measured and the model-predicted tension."""

    def __init__(self, compliance_m_per_n: np.ndarray, pulley_radius_m: float,
                 bound_n: float) -> None:
        stiffness = np.linalg.inv(compliance_m_per_n) * pulley_radius_m  # N per pulley rad
        (self._k11, self._k12), (self._k21, self._k22) = stiffness.tolist()
        self.bound_n = bound_n
        self.max_residual_n = 0.0  # the largest |residual| seen (for benchmarks and docs)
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
        if worst <= self.bound_n:
            self._beyond_since_s = None
            return False
        if self._beyond_since_s is None:
            self._beyond_since_s = now
        return now - self._beyond_since_s >= MISMATCH_S
