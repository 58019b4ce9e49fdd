"""The wires' series compliance the model lacks, estimated online from the rig's own sensors.

The model's wire is the free wire's l/(E A) = c_w. A real wire has more in series with it
(load cell, the pulley-to-arm run through the routing): c_w + c_x, with c_x unknown (the plant
family: 1e-5 to 4e-5 m/N against c_w = 1.27e-5). Every newton of tension change then needs c_x
more reel-in than the feedforward gives. In the antagonistic pair that is a common-mode error
(the arm does not bend away in common mode, so nothing but the wires answers it): the PI, on
the model's common-mode compliance c_w, runs at c_w / (c_w + c_x) of its designed bandwidth
(0.24-0.56 of 3 Hz), and during a tension ramp the missing reel-in leaves a tension error
c_x dT/dt / (w c_w), 0.1-0.15 N on the stretchy plants (measured: the error was common mode,
the differential part 0.00-0.02 N). In the differential mode it is c_x (T1 - T2) of path
difference the wire-kinematic tip estimate reads as bending (up to 0.02 rad at 5 N).

It is observable while running, as calibration's equal sweep measures it offline: the
measured reel-ins s_j (pulley angle from the zero, times the radius, plus the zero's reel-in)
against the model's reel-ins of the current solution, corrected to the measured tensions,

    y = sum_j [s_j - s_model,j - c_w (T_j - T_model,j)] = c_x sum_j (T_j - T_zero,j) + e,

the common-mode path error e of the model's shape being second order in the shape's error (the
h0 cos(theta/2) part of the chords is common, the d sin(theta/2) part cancels in the sum).
Recursive least squares through the origin, with forgetting, on cycles whose common tension
change |x| is at least `MIN_EXCITATION_N` (the zero's own offset is then a small share), gives
c_x, clipped to [0, `series_compliance_max_m_per_n`]. It is a static relation of the wires,
whatever the loads, the friction on the arm side or the controller: the controller only sets
how much excitation there is.
"""

from __future__ import annotations

import math

from controller.control_config import ControlConfig
from controller.control_types import Pair
from controller.kinematics import FloatArray

MIN_EXCITATION_N = 0.5  # |sum of tension changes| below this: the zero's offset dominates
FORGETTING_S = 5.0  # memory of the least squares (a jog's worth of tension changes)
PRIOR_N2 = 2.0  # weight of the prior c_x = 0 (the model), in N^2 of x: one cycle at 1.4 N


def measured_reel_in_m(pulley_angle_rad: FloatArray | Pair, zero_rad: Pair,
                       zero_reel_in_m: Pair, radius_m: float) -> Pair:
    """The wire each pulley has reeled in (m): the measured angles (rad) from the pulley zero
    times the radius, plus the reel-ins the zero stands for."""
    return ((float(pulley_angle_rad[0]) - zero_rad[0]) * radius_m + zero_reel_in_m[0],
            (float(pulley_angle_rad[1]) - zero_rad[1]) * radius_m + zero_reel_in_m[1])


class SeriesComplianceEstimate:
    """c_x (m/N, per wire, both wires alike) from measured reel-ins and tensions."""

    def __init__(self, control: ControlConfig, wire_compliance_m_per_n: float) -> None:
        self.enabled = control.series_compliance_estimate_enabled
        self.wire_compliance_m_per_n = wire_compliance_m_per_n
        self.max_m_per_n = control.series_compliance_max_m_per_n
        self._forgetting = math.exp(-control.period_s / FORGETTING_S)
        self.reset()

    def reset(self) -> None:
        self.compliance_m_per_n = 0.0
        self._xx = PRIOR_N2
        self._xy = 0.0
        self.zero_tension_n: Pair = (math.nan, math.nan)

    def take_zero(self, cell_tension_n: Pair) -> None:
        """The cell tensions at the pulley zero: the stretch the zero's reel-ins hold."""
        self.zero_tension_n = cell_tension_n

    def update(self, measured_reel_in_m: Pair, model_reel_in_m: Pair,
               model_tension_n: Pair, cell_tension_n: Pair) -> None:
        """One cycle's regression step. model_*: the inverse solution's reel-ins (m) and the
        arm tensions they were computed at (N); cell_tension_n: filtered load cells (N)."""
        zero1, zero2 = self.zero_tension_n
        if not self.enabled or math.isnan(zero1):
            return
        tension1, tension2 = cell_tension_n
        excitation = (tension1 - zero1) + (tension2 - zero2)
        if not abs(excitation) >= MIN_EXCITATION_N:  # also False for NaN
            return
        stretch = self.wire_compliance_m_per_n
        residual = (measured_reel_in_m[0] - model_reel_in_m[0]
                    - stretch * (tension1 - model_tension_n[0])
                    + measured_reel_in_m[1] - model_reel_in_m[1]
                    - stretch * (tension2 - model_tension_n[1]))
        if not math.isfinite(residual):
            return
        forgetting = self._forgetting
        # The prior's weight is kept (not forgotten): with no excitation for long, the
        # estimate drifts back to the model, never to noise.
        self._xx = forgetting * (self._xx - PRIOR_N2) + PRIOR_N2 + excitation * excitation
        self._xy = forgetting * self._xy + excitation * residual
        estimate = self._xy / self._xx
        self.compliance_m_per_n = min(self.max_m_per_n, max(0.0, estimate))

    def stretch_m(self, tension_n: Pair, compliance_m_per_n: float | None = None) -> Pair:
        """The extra stretch c_x (T - T_zero) of each wire at tensions T (m): what the
        model's reel-ins lack (0 before the zero); `compliance_m_per_n` instead of c_x."""
        compliance = (self.compliance_m_per_n if compliance_m_per_n is None
                      else compliance_m_per_n)
        zero1, zero2 = self.zero_tension_n
        if compliance == 0.0 or math.isnan(zero1):
            return (0.0, 0.0)
        return (compliance * (tension_n[0] - zero1), compliance * (tension_n[1] - zero2))

    def unstretched_m(self, reel_in_m: Pair, tension_n: FloatArray | Pair) -> Pair:
        """Reel-ins (m) less the extra stretch at tensions T (N): what the wire-kinematic tip
        estimate, which takes off c_w T itself, should see."""
        stretch1, stretch2 = self.stretch_m((float(tension_n[0]), float(tension_n[1])))
        return (reel_in_m[0] - stretch1, reel_in_m[1] - stretch2)
