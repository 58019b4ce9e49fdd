"""What the control law learns about the real arm while it runs, from its own sensors only.

Three parts, each switchable in `configs/control.yaml` (all off is the original law):
- routing friction compensation (`friction_compensation_enabled`): the estimated ratio
  r_j = T_arm / T_cell (controller.friction_compensation) turns the arm tensions the inverse
  statics asks for into load-cell setpoints T_arm / r, and measured cell tensions into the
  tensions the arm feels;
- the tip-load observer (`load_observer_enabled`, controller.disturbance_observer): the
  unknown vertical tip force that explains the wire-kinematic tip angle, fed to the inverse
  statics so the feedforward itself is right;
- tension-loop gain scheduling (`tension_gain_schedule_enabled`): the PI's compliance C taken
  at the current solution (free joints only) instead of the reference pose, so the loop keeps
  its designed bandwidth where joints lie on their stops and the arm cannot bend away (there
  the reference C is ~100x too large and the loop rings at the drive's bandwidth).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from controller.control_config import ControlConfig
from controller.control_types import Pair
from controller.disturbance_observer import (
    Sensitivity,
    TipLoadObserver,
    sensitivity_at,
    sensitivity_steps,
)
from controller.friction_compensation import PreslidingStiffness, RoutingFrictionEstimate
from controller.friction_identification import FrictionScaleEstimate, regressor_rad
from controller.inverse import InverseSolution, InverseStatics
from controller.kinematics import FloatArray
from controller.statics import TipLoad

# Sensitivities at most every REFRESH_PERIOD_S of loop time, and at least REFRESH_MIN_CYCLES
# apart: a refresh's four slices cost 45-115 us each on a 4.6 us-unit machine, so fewer than
# 1 % of cycles may carry one or they set the update's p99 (at 1 kHz: 4 of 500 cycles). They
# change ~3 % per 50 mrad of pose, so a jog at 0.5 rad/s moves them ~15 % between refreshes,
# which only slows or speeds the observer and the tension loop by as much (both integrators).
REFRESH_PERIOD_S = 0.5
REFRESH_MIN_CYCLES = 50
REFRESH_TIP_RAD = 0.05  # ... and only once the pose moved this much ...
REFRESH_FORCE_N = 0.002  # ... or the tip force this much (a 0.2 g weight)
LOAD_STEP_N = 2e-4  # the inverse rebuilds its lever cache only when F moves this much (1 mrad)


class ModelCorrection:
    """Friction estimate, tip-load estimate and the local compliance, as scalar state."""

    def __init__(self, inverse: InverseStatics, control: ControlConfig, known: TipLoad,
                 reference: InverseSolution) -> None:
        self.control = control
        self.model = inverse.model
        self.known = known
        self.friction_on = control.friction_compensation_enabled
        self.observer_on = control.load_observer_enabled
        self.schedule_on = control.tension_gain_schedule_enabled
        coefficient = control.routing_friction_coefficient if self.friction_on else 0.0
        self.friction = RoutingFrictionEstimate(coefficient, control.routing_wrap_angle_rad,
                                                control.routing_presliding_m)
        self.presliding_on = control.presliding_gain_enabled
        self.presliding = PreslidingStiffness(control.routing_friction_coefficient,
                                              control.routing_wrap_angle_rad,
                                              control.routing_presliding_m)
        self._compliance = (0.0, 0.0, 0.0, 0.0)
        tension = (float(reference.tension_n[0]), float(reference.tension_n[1]))
        self.reference_sensitivity = sensitivity_at(self.model, reference.theta_rad, tension,
                                                    known, reference.stop_side)
        # The largest tip force the tension limit holds: the moment limit over the arm's reach.
        reach_m = self.model.link_count * self.model.link_length_m
        self.observer = TipLoadObserver(observer_bandwidth_hz(control), inverse.moment_limit_nm
                                        / reach_m, self.reference_sensitivity.tip_per_force)
        self.sensitivity = self.reference_sensitivity
        # The friction's real mu, learnt where the observer's residual shows it.
        self.identify_on = (control.friction_identification_enabled and self.friction_on
                            and self.observer_on)
        self.friction_scale = FrictionScaleEstimate(
            self.observer.gain_per_s, control.tip_noise_allowance_rad, control.period_s)
        self._exponent = 1.0
        self._powered_of: Pair = (math.nan, math.nan)
        self._powered_exponent = math.nan
        self._powered: Pair = (1.0, 1.0)
        self._load = known
        self.refresh_cycles = max(REFRESH_MIN_CYCLES, round(REFRESH_PERIOD_S / control.period_s))
        self._cycles = self.refresh_cycles  # the first cycle starts a refresh
        self._pending: Iterator[Sensitivity | None] | None = None
        self._refreshed_at = (math.inf, math.inf)

    def reset(self) -> None:
        self.friction.reset()
        self.presliding.reset()
        self.observer.reset()
        self.friction_scale.reset()
        self._exponent = 1.0
        self.sensitivity = self.reference_sensitivity
        self._load = self.known
        self._cycles = self.refresh_cycles
        self._pending = None
        self._refreshed_at = (math.inf, math.inf)

    # -- friction ----------------------------------------------------------------------------
    def observe_pulleys(self, step_rad: Pair, radius_m: float) -> None:
        """The commanded pulley angles moved by step_rad this cycle."""
        self.friction.update((step_rad[0] * radius_m, step_rad[1] * radius_m))

    def observe_command(self, step_rad: Pair, radius_m: float) -> None:
        """The whole command moved by step_rad this cycle (rad): the presliding state."""
        self.presliding.update((step_rad[0] * radius_m, step_rad[1] * radius_m))

    def set_compliance(self, compliance_m_per_n: FloatArray) -> None:
        """The compliance C (2, 2) m/N the tension PI is designed on."""
        (c11, c12), (c21, c22) = compliance_m_per_n.tolist()
        self._compliance = (c11, c12, c21, c22)

    def presliding_error(self, error_n: Pair, cell_tension_n: Pair) -> Pair:
        """The tension error the PI should act on so that its step C y equals C_eff e, with
        C_eff = C (I + K_p C)^-1 the compliance with the presliding springs K_p = diag(k_p)
        in series: y = (I + K_p C)^-1 e (2x2, scalar). Sliding (K_p = 0) it is e itself."""
        stiffness1, stiffness2 = self.presliding.stiffness_n_per_m(cell_tension_n)
        if stiffness1 == 0.0 and stiffness2 == 0.0:
            return error_n
        c11, c12, c21, c22 = self._compliance
        m11, m12 = 1.0 + stiffness1 * c11, stiffness1 * c12
        m21, m22 = stiffness2 * c21, 1.0 + stiffness2 * c22
        determinant = m11 * m22 - m12 * m21
        error1, error2 = error_n
        return ((m22 * error1 - m12 * error2) / determinant,
                (m11 * error2 - m21 * error1) / determinant)

    def _ratio(self) -> Pair:
        """The capstan ratios with the identified mu (ln r scales with mu); the powers are
        kept until the ratio or mu moves (a cycle asks for them several times)."""
        ratio = self.friction.ratio
        exponent = self._exponent
        if exponent == 1.0:
            return ratio
        if ratio is not self._powered_of or exponent != self._powered_exponent:
            self._powered_of, self._powered_exponent = ratio, exponent
            self._powered = (ratio[0] ** exponent, ratio[1] ** exponent)
        return self._powered

    def cell_setpoint(self, arm_tension_n: Pair) -> Pair:
        ratio1, ratio2 = self._ratio()
        return (arm_tension_n[0] / ratio1, arm_tension_n[1] / ratio2)

    def arm_tension(self, cell_tension_n: Pair) -> Pair:
        ratio1, ratio2 = self._ratio()
        return (cell_tension_n[0] * ratio1, cell_tension_n[1] * ratio2)

    @property
    def load_event(self) -> bool:
        """The observer's residual is more than friction explains this cycle: a load step."""
        return self.identify_on and self.friction_scale.load_event

    @property
    def zero_offset_rad(self) -> float:
        """What the zero pose is off by with the friction as identified now (rad)."""
        return self.friction_scale.zero_offset_rad if self.identify_on else 0.0

    def take_zero(self, theta_rad: FloatArray, cell_tension_n: Pair,
                  stop_side: np.ndarray, measured: bool = False) -> None:
        """The zero pose is taken: how its tip moves per unit of mu's relative error
        (`measured`: the zero pose is the configured measurement, not the statics')."""
        self.friction_scale.reset()
        self._exponent = 1.0
        self.friction_scale.zero_regressor_rad = 0.0
        if not self.identify_on or measured:
            # A measured zero pose is where the arm stood, whatever mu is: only a zero taken
            # from the statics at the friction-held tensions moves with mu's error (h = 0).
            return
        arm_tension = self.arm_tension(cell_tension_n)
        at_zero = sensitivity_at(self.model, theta_rad, arm_tension, self._load, stop_side)
        self.friction_scale.zero_regressor_rad = regressor_rad(
            at_zero.tip_per_tension, arm_tension, self.friction.ratio)

    # -- load ----------------------------------------------------------------------------------
    @property
    def load(self) -> TipLoad:
        """The tip load the inverse statics should assume now."""
        return self._load

    def start_load(self, force_n: float) -> None:
        """Start the observer from a vertical tip force found at the zero (N)."""
        self.observer.force_n = max(-self.observer.limit_n, min(self.observer.limit_n, force_n))
        self._load = TipLoad(self.known.fex_n, self.known.fey_n + self.observer.force_n,
                             self.known.me_nm)

    def observe_tip(self, wire_tip_rad: float, cell_tension_n: Pair,
                    solution: InverseSolution, dt: float, hold: bool) -> None:
        """One observer step from the wire-kinematic tip angle and the filtered cell tensions."""
        if not self.observer_on:
            return
        tension = (float(solution.tension_n[0]), float(solution.tension_n[1]))
        arm_tension = self.arm_tension(cell_tension_n)
        force = self.observer.update(wire_tip_rad, arm_tension, solution,
                                     tension, self.sensitivity, dt, hold=hold)
        if self.identify_on and not hold:
            self.friction_scale.update(self.observer.residual_rad,
                                       self.sensitivity.tip_per_tension, arm_tension,
                                       self.friction.ratio, dt)
            self._exponent = self.friction_scale.exponent()
        wanted = self.known.fey_n + force
        if abs(wanted - self._load.fey_n) >= LOAD_STEP_N:
            self._load = TipLoad(self.known.fex_n, wanted, self.known.me_nm)

    # -- sensitivities -------------------------------------------------------------------------
    def refresh(self, solution: InverseSolution) -> FloatArray | None:
        """Every `refresh_cycles` calls new sensitivities, computed in slices over the next
        cycles from the solution of the cycle it starts on; returns the compliance for the
        tension PI when a refresh completes with scheduling on (else None)."""
        if not (self.observer_on or self.schedule_on):
            return None
        self._cycles += 1
        if self._pending is None:
            if self._cycles < self.refresh_cycles:
                return None
            tension = (float(solution.tension_n[0]), float(solution.tension_n[1]))
            if not math.isfinite(tension[0] + tension[1]):
                return None
            tip, force = solution.tip.angle_rad, self._load.fey_n
            last_tip, last_force = self._refreshed_at
            if (abs(tip - last_tip) < REFRESH_TIP_RAD
                    and abs(force - last_force) < REFRESH_FORCE_N):
                return None  # nothing moved enough to change the sensitivities
            self._refreshed_at = (tip, force)
            self._cycles = 0
            self._pending = sensitivity_steps(self.model, solution.theta_rad, tension,
                                              self._load, solution.stop_side)
        result = next(self._pending)
        if result is None:
            return None
        self._pending = None
        self.sensitivity = result
        return result.compliance_m_per_n if self.schedule_on else None


def observer_bandwidth_hz(control: ControlConfig) -> float:
    """The observer's bandwidth: as fast as the load-cell noise and the loop rate allow.

    It must be faster than the tension loop: a weight hung at the tip first stretches the
    wires (the pulleys hold the wire lengths, so the tip barely moves), and it is the tension
    loop, pulling the tension back to a setpoint that does not know the weight, that would let
    the arm sink. Its residual reacts to its own estimate at once (dr/dF = -dA/dF), so the
    cascade rule of the tip loop does not bind it; two limits do:
    - the discrete integrator: w dt <= 1/10 (w <= loop_rate / 10);
    - noise: a cell's noise sigma, through the tension low-pass (alpha = 1 - exp(-w_f dt)),
      is sigma sqrt(alpha / (2 - alpha)) per sample and wire; the predicted tip angle carries
      it times |dA/dT| ~ 1 rad/N per wire. An integrator of bandwidth w averages it to
      sigma_f sqrt(w dt / 2), which must stay under `tip_noise_allowance_rad`.
    """
    dt = control.period_s
    discrete_rad_s = 0.1 / dt
    alpha = 1.0 - math.exp(-2.0 * math.pi * control.tension_filter_hz * dt)
    filtered = control.load_cell_noise_n * math.sqrt(alpha / (2.0 - alpha)) * math.sqrt(2.0)
    if filtered <= 0.0:
        return discrete_rad_s / (2.0 * math.pi)
    noise_rad_s = 2.0 * (control.tip_noise_allowance_rad / filtered) ** 2 / dt
    return min(discrete_rad_s, noise_rad_s) / (2.0 * math.pi)
