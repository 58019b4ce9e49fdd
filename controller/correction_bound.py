"""The tension loop's correction, bounded by what the model says it would pull.

The PI reels each pulley in by a correction c beyond the feedforward (the model's reel-in for
the desired tensions). Near the working point the model's tensions from that are

    T_model = T_desired + K c,   K = r C^-1 (N/rad),

and the model's wire is the stiffest the real one can be (its compliance, the free wire's
l/(E A), is the lower bound of the real one: load cells and routing only add), so the real
tensions are at most T_model, friction aside. So a correction whose T_model stays under the
fault limit cannot pull a real wire past it, whatever the load cells read: a forged, stuck or
mis-scaled reading can make the PI reel in, but not beyond this (issue 17, finding 3: a cell
read 0.3 N while the PI pulled the real wire to 39 N).

The bound moves both corrections by the same amount (the common mode). In the antagonistic
pair K is all but rank one: the tensions follow the common reel-in, the differential one bends
the arm. Clamping one wire alone would push the other one out through the coupled PI (a
per-wire clamp was tried and broke pretension); a common shift leaves the differential
correction, which steers the arm, as it is. Scalar Python: a few products per cycle.
"""

from __future__ import annotations

import numpy as np


class CorrectionBound:
    """Keeps T_desired + K c <= limit_n on both wires by a common shift of c."""

    def __init__(self, limit_n: float) -> None:
        self.limit_n = limit_n
        self._k11 = self._k12 = self._k21 = self._k22 = 0.0
        self._row1 = self._row2 = 0.0  # K's row sums: N per rad of common reel-in
        self.shifts = 0  # cycles the bound moved the correction (for tests and benchmarks)

    def set_compliance(self, compliance_m_per_n: np.ndarray, pulley_radius_m: float) -> None:
        """The model's C (2, 2) m/N at the working point; r in m."""
        # The 2x2 inverse by hand: called whenever the gains are rescheduled.
        (c11, c12), (c21, c22) = compliance_m_per_n.tolist()
        scale = pulley_radius_m / (c11 * c22 - c12 * c21)
        self._k11, self._k12, self._k21, self._k22 = (c22 * scale, -c12 * scale,
                                                      -c21 * scale, c11 * scale)
        self._row1, self._row2 = self._k11 + self._k12, self._k21 + self._k22

    def shift_rad(self, desired_n: tuple[float, float], correction1: float,
                  correction2: float) -> float:
        """The common shift (<= 0 rad, 0 almost always) that brings T_model under the limit."""
        shift = 0.0
        model1 = desired_n[0] + self._k11 * correction1 + self._k12 * correction2
        model2 = desired_n[1] + self._k21 * correction1 + self._k22 * correction2
        if model1 > self.limit_n and self._row1 > 0.0:
            shift = (self.limit_n - model1) / self._row1
        if model2 > self.limit_n and self._row2 > 0.0:
            shift = min(shift, (self.limit_n - model2) / self._row2)
        if shift < 0.0:
            self.shifts += 1
        return shift
