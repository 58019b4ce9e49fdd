"""The tension PI of the control law: model-scaled gains, the load-cell low-pass, anti-windup.

Near the reference state a small reel-in ds changes the tensions by dT = C^-1 ds, with the
2x2 compliance C = c_w I + J_path H^-1 J_model^T (wire stretch plus the arm bending away). The
PI acts as ds = C (kp e + w integral(e)), which makes the tension error decay at the
configured bandwidth w whatever the wire, the arm stiffness or the pulley radius. With the
routing's presliding spring in series (`presliding_gain_enabled`) the step is C_eff e,
C_eff = C (I + K_p C)^-1 (controller.model_correction). The series compliance the model lacks
(load cell, routing: controller.wire_stretch, estimated online) is added to C's diagonal, and
its stretch at the desired tensions is fed forward while tracking; the correction bound keeps
the model's (stiffest) C, so no estimate can let the PI pull a wire past the fault limit.

Per-wire state is pairs of floats: on two numbers a numpy call costs more than the sums.
"""

from __future__ import annotations

import math

import numpy as np

from controller.control_config import ControlConfig
from controller.control_types import ControlInput, Pair
from controller.correction_bound import CorrectionBound
from controller.inverse import InverseSolution
from controller.kinematics import FloatArray
from controller.model_correction import ModelCorrection
from controller.wire_stretch import SeriesComplianceEstimate

# The gains follow the series estimate once it moved this much (m/N; 2 % of the model wire's).
SERIES_GAIN_STEP_M_PER_N = 2.5e-7


# Conditionals, not min/max or numpy: these run a dozen times per cycle on plain floats.
def clipped(value: float, low: float, high: float) -> float:
    """value clipped to [low, high]; NaN stays NaN, as np.clip leaves it."""
    return high if value > high else (low if value < low else value)


def clamped(value: float, limit: float) -> float:
    """value clipped to [-limit, limit]; NaN stays NaN."""
    return clipped(value, -limit, limit)


class TensionFeedback:
    """Model-scaled PI on the filtered load-cell tensions, with a clamped integrator."""

    def __init__(self, control: ControlConfig, correction: ModelCorrection,
                 pulley_radius_m: float, wire_compliance_m_per_n: float) -> None:
        self.control = control
        self._correction = correction
        self._pulley_radius_m = pulley_radius_m
        self._bandwidth_rad_s = 2.0 * math.pi * control.tension_bandwidth_hz
        self._event_common_ratio = (control.load_event_common_bandwidth_hz
                                    / control.tension_bandwidth_hz)
        self._filter_dt = math.nan
        self._filter_alpha = 1.0
        # No reading can make the PI pull the model's wire past the fault limit.
        self.bound = CorrectionBound(control.over_tension_fault_n)
        self.stretch = SeriesComplianceEstimate(control, wire_compliance_m_per_n)
        self._model_compliance: FloatArray | None = None
        self._series_m_per_n = 0.0
        self.reset()

    def reset(self) -> None:
        self.integral_rad: Pair = (0.0, 0.0)
        self._integral_before_rad: Pair = (0.0, 0.0)
        self.filtered_tension_n: Pair | None = None
        self.stretch.reset()
        self._series_m_per_n = 0.0
        self._stretch_fed_m_per_n = 0.0  # the c_x the stretch feedforward last used
        if self._model_compliance is not None:
            self._apply_gains()

    def reset_integral(self) -> None:
        self.integral_rad = (0.0, 0.0)

    def undo_integration(self) -> None:
        """Anti-windup by conditional integration: this cycle's integration is undone (the
        command was rate limited, so the error was not the integrator's to fix)."""
        self.integral_rad = self._integral_before_rad

    def set_gains(self, compliance_m_per_n: FloatArray) -> None:
        """The model's C (2, 2) m/N: the bound's, and with the series estimate the PI's."""
        self._model_compliance = compliance_m_per_n
        self.bound.set_compliance(compliance_m_per_n, self._pulley_radius_m)
        self._apply_gains()

    def _apply_gains(self) -> None:
        """(C + c_x I) / r, row by row: the PI's map from a tension error (N) to pulley angles
        (rad), and the compliance the presliding spring is put in series with."""
        assert self._model_compliance is not None
        compliance = self._model_compliance + self._series_m_per_n * np.eye(2)
        self._correction.set_compliance(compliance)
        (self._rad_per_n11, self._rad_per_n12), (self._rad_per_n21, self._rad_per_n22) = \
            (compliance / self._pulley_radius_m).tolist()

    def observe_stretch(self, measured_reel_in_m: Pair, solution: InverseSolution) -> None:
        """One step of the series-compliance estimate (controller.wire_stretch) from the
        measured reel-ins (m), the solution's and this cycle's filtered tensions; the gains
        follow it once it moved."""
        filtered = self.filtered_tension_n
        if filtered is None:
            return
        model1, model2 = solution.pulley_reel_in_m.tolist()
        tension1, tension2 = solution.tension_n.tolist()
        self.stretch.update(measured_reel_in_m, (model1, model2), (tension1, tension2), filtered)
        series = self.stretch.compliance_m_per_n
        if abs(series - self._series_m_per_n) >= SERIES_GAIN_STEP_M_PER_N:
            self._series_m_per_n = series
            self._apply_gains()

    def step(self, desired_n: Pair, inputs: ControlInput, dt: float, limit_rad: float,
             take_up_slack: bool, hold_integral: bool = False) -> Pair:
        """This cycle's correction (rad); the integrator frozen when the tensions are invalid.
        `take_up_slack` (tracking): a wire a sudden load left slack is reeled in fast."""
        self._integral_before_rad = self.integral_rad
        integral1, integral2 = self.integral_rad
        if take_up_slack and self.stretch.compliance_m_per_n != self._stretch_fed_m_per_n:
            integral1, integral2 = self._hand_over_stretch(desired_n, integral1, integral2)
        proportional1 = proportional2 = 0.0
        if inputs.tension_valid:
            filtered1, filtered2 = self.filter(inputs, dt)
            error1, error2 = desired_n[0] - filtered1, desired_n[1] - filtered2
            if self._correction.presliding_on:
                error1, error2 = self._correction.presliding_error(
                    (error1, error2), (filtered1, filtered2))
            rad1 = self._rad_per_n11 * error1 + self._rad_per_n12 * error2
            rad2 = self._rad_per_n21 * error1 + self._rad_per_n22 * error2
            gain = self._bandwidth_rad_s * dt
            if hold_integral:
                # A load step: the differential reel-in, which steers the arm, holds; the
                # common one (both wires alike) relaxes the stretch the step put in both
                # wires, at its own bandwidth (0: it holds too).
                common = 0.5 * (rad1 + rad2) * self._event_common_ratio
                rad1 = rad2 = common
            if take_up_slack:
                take_up = self.control.slack_take_up_rad_s * dt
                low = self.control.min_tension_n
                integral1 += take_up if float(inputs.tension_n[0]) < low else 0.0
                integral2 += take_up if float(inputs.tension_n[1]) < low else 0.0
            integral1 = clamped(integral1 + rad1 * gain, limit_rad)
            integral2 = clamped(integral2 + rad2 * gain, limit_rad)
            self.integral_rad = (integral1, integral2)
            proportional1 = rad1 * self.control.proportional_ratio
            proportional2 = rad2 * self.control.proportional_ratio
        correction1 = clamped(integral1 + proportional1, limit_rad)
        correction2 = clamped(integral2 + proportional2, limit_rad)
        if take_up_slack:  # tracking: the stretch the model's feedforward lacks
            stretch1, stretch2 = self.stretch.stretch_m(desired_n)
            correction1 += stretch1 / self._pulley_radius_m
            correction2 += stretch2 / self._pulley_radius_m
        shift = self.bound.shift_rad(desired_n, correction1, correction2)
        if shift < 0.0:  # the integrator moves with it: no wind-up against the bound
            self.integral_rad = (integral1 + shift, integral2 + shift)
            return (correction1 + shift, correction2 + shift)
        return (correction1, correction2)

    def _hand_over_stretch(self, desired_n: Pair, integral1: float,
                           integral2: float) -> Pair:
        """The estimate moved: the stretch feedforward now gives (new - old) c_x (T_d - T_zero)
        more reel-in, which the integrator had been supplying; it hands that much over, so
        the command does not jump and the two do not pull the same stretch twice (measured:
        a tension step overshot 21 % when the estimate was learnt during it, 8 % without)."""
        compliance = self.stretch.compliance_m_per_n
        change1, change2 = self.stretch.stretch_m(desired_n,
                                                  compliance - self._stretch_fed_m_per_n)
        self._stretch_fed_m_per_n = compliance
        radius = self._pulley_radius_m
        return (integral1 - change1 / radius, integral2 - change2 / radius)

    def filter(self, inputs: ControlInput, dt: float) -> Pair:
        """First-order low-pass of the load-cell tensions (noise must not reach the PI at the
        loop rate, where the drive lag and wire friction leave no phase margin)."""
        # float(): a numpy scalar coming in would make every output one (and slower).
        measured1, measured2 = float(inputs.tension_n[0]), float(inputs.tension_n[1])
        previous = self.filtered_tension_n
        if previous is None:
            filtered = (measured1, measured2)
        else:
            if dt != self._filter_dt:
                self._filter_dt = dt
                self._filter_alpha = 1.0 - math.exp(
                    -2.0 * math.pi * self.control.tension_filter_hz * dt)
            alpha = self._filter_alpha
            filtered1, filtered2 = previous
            filtered = (filtered1 + alpha * (measured1 - filtered1),
                        filtered2 + alpha * (measured2 - filtered2))
        self.filtered_tension_n = filtered
        return filtered
