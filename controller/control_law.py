"""The control law: tension feedforward from statics, pulley commands, load-cell feedback.

Pure: `TensionController.update(ControlInput, dt) -> ControlOutput`, no I/O and no clock. The
executive owns the state machine and tells the law which `Mode` to run.

Pulley coordinates: commands are absolute drive angles. At the end of pretension the executive
calls `take_zero()`; from then on a command is
    zero + (s(theta_d, T_d) - s_ref) / r + correction,
where s is the pulley reel-in from the wire-length kinematics (path shortening plus stretch),
s_ref the reel-in of the reference state (both wires at pretension) and `correction` the PI
output on the load-cell tension error.

Feedback gains follow from the model, so they carry over to another arm: near the reference
state a small reel-in ds changes the tensions by dT = C^-1 ds, with the 2x2 compliance
C = c_w I + J_path H^-1 J_model^T (wire stretch plus the arm bending away). The PI acts as
ds = C (kp e + w integral(e)), which makes the tension error decay at the configured bandwidth w
whatever the wire, the arm stiffness or the pulley radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from controller.config import ArmConfig
from controller.control_config import ControlConfig
from controller.forward import forward_statics
from controller.inverse import InverseSolution, InverseStatics, Target
from controller.kinematics import (
    FloatArray,
    pulley_reel_in_m,
    wire_length_change_m,
    wire_length_jacobian,
)
from controller.statics import TipLoad
from controller.tip_observer import TipAngleLoop, tip_angle_from_wires

TAKE_UP_FRACTION = 0.25  # a wire carrying a quarter of the pretension is taut


class Mode(Enum):
    """What the executive asks of the control law this cycle."""

    HOLD = "hold"                        # keep the last command, no feedback
    PRETENSION = "pretension"            # tension control to Tp from wherever the pulleys are
    TRACK = "track"                      # feedforward + feedback toward the tip target
    RETURN_TO_ZERO = "return_to_zero"    # safe action: pulleys back to the pretension zero


@dataclass(frozen=True)
class ControlInput:
    """One cycle's measurements and request. Angles in rad, tensions in N."""

    mode: Mode
    target_tip_angle_rad: float
    tension_n: tuple[float, float]
    tension_valid: bool
    pulley_angle_rad: tuple[float, float]


@dataclass(frozen=True)
class ControlOutput:
    """One cycle's commands and what produced them."""

    pulley_command_rad: tuple[float, float]
    pulley_velocity_rad_s: tuple[float, float]
    desired_tension_n: tuple[float, float]
    feedforward_rad: tuple[float, float]
    correction_rad: tuple[float, float]
    target_tip_angle_rad: float
    model_tip_angle_rad: float
    reachable: bool
    rate_limited: bool


_ZERO2 = np.zeros(2)
_ZERO2.flags.writeable = False


def _pair(values: FloatArray) -> tuple[float, float]:
    first, second = values.tolist()
    return first, second


def _clamp(values: FloatArray, limit: float) -> FloatArray:
    """values clipped to [-limit, limit] (np.clip costs several times more on a 2-vector)."""
    clamped: FloatArray = np.minimum(np.maximum(values, -limit), limit)
    return clamped


class TensionController:
    """Feedforward from inverse statics plus a model-scaled PI on the wire tensions."""

    def __init__(self, arm: ArmConfig, control: ControlConfig) -> None:
        self.arm = arm
        self.control = control
        self.load = TipLoad(control.known_tip_fex_n, control.known_tip_fey_n,
                            control.known_tip_me_nm)
        pretension = max(arm.pretension_n, control.min_tension_n)
        self.pretension_n = pretension
        self.inverse = InverseStatics(arm, pretension_n=pretension,
                                      max_tension_n=control.max_tension_n)
        reference = forward_statics(self.inverse.model, (pretension, pretension), self.load)
        self._reference_theta = reference.theta_rad
        self.reference_tip_angle_rad = arm.base_angle_rad + float(np.sum(reference.theta_rad))
        self._reference_reel_in_m = pulley_reel_in_m(
            wire_length_change_m(reference.theta_rad, arm),
            np.array([pretension, pretension]), arm)
        self.compliance_m_per_n = self._compliance(reference.theta_rad, pretension)
        self._rad_per_n = self.compliance_m_per_n / arm.pulley_radius_m
        self._bandwidth_rad_s = 2.0 * math.pi * control.tension_bandwidth_hz
        self._filter_dt = math.nan
        self._filter_alpha = 1.0
        self.reachable_tip_angle_rad = self._reachable_range()
        self._tip_loop = TipAngleLoop(control.tip_feedback_bandwidth_hz,
                                      control.tip_correction_limit_rad)
        self.tip_estimate_rad = math.nan
        self.reset()

    # -- set-up ---------------------------------------------------------------------------
    def _compliance(self, theta: FloatArray, pretension: float) -> FloatArray:
        """C = c_w I + J_path H^-1 J_model^T at the reference state, (2, 2) m/N."""
        model = self.inverse.model
        _, hessian = model.gradient_and_hessian(theta, (pretension, pretension), self.load)
        path = wire_length_jacobian(theta, self.arm)
        model_path = np.vstack([model.tension_moment_derivative(theta, 1.0, 0.0),
                                model.tension_moment_derivative(theta, 0.0, 1.0)])
        bending = path @ np.linalg.solve(hessian, model_path.T)
        compliance: FloatArray = self.arm.wire_compliance_m_per_n * np.eye(2) + bending
        return compliance

    def _reachable_range(self) -> tuple[float, float]:
        """Tip angles at the largest moment either way, clamped by the configured range."""
        limit = self.inverse.moment_limit_nm
        angles = []
        for moment in (-limit, limit):
            tensions = self.inverse.tensions_for_moment(moment)
            theta = forward_statics(self.inverse.model, tensions, self.load).theta_rad
            angles.append(self.arm.base_angle_rad + float(np.sum(theta)))
        low = max(min(angles), self.control.target_min_rad)
        high = min(max(angles), self.control.target_max_rad)
        return low, high

    def reset(self) -> None:
        """Forget the zero, the integrators and the tracked solution (a fresh start)."""
        self.pulley_zero_rad: FloatArray | None = None
        self._integral_rad = np.zeros(2)
        self._last_command_rad: FloatArray | None = None
        self._integral_before_rad = np.zeros(2)
        self._filtered_tension_n: FloatArray | None = None
        self._last_feedforward_rad: FloatArray | None = None
        self._pretension_setpoint_n: FloatArray | None = None
        self._pretension_base_rad = np.zeros(2)
        self._take_up_rad = np.zeros(2)
        self._engaged = np.zeros(2, dtype=bool)
        self._solution: InverseSolution | None = None

    def take_zero(self) -> None:
        """Pretension is done: the current command becomes the pulley zero (bumpless)."""
        if self._last_command_rad is None:
            raise ValueError("take_zero() needs at least one PRETENSION cycle first")
        self.pulley_zero_rad = self._last_command_rad.copy()
        self._integral_rad = np.zeros(2)
        self._tip_loop.reset()
        self._pretension_setpoint_n = None
        self._solution = self.inverse.solve(Target.tip_angle(self.reference_tip_angle_rad),
                                            self.load)

    @property
    def zeroed(self) -> bool:
        return self.pulley_zero_rad is not None

    @property
    def has_command(self) -> bool:
        """True once a command exists to hold (the first update seeds it from the drives)."""
        return self._last_command_rad is not None

    @property
    def last_command_rad(self) -> tuple[float, float] | None:
        return None if self._last_command_rad is None else _pair(self._last_command_rad)

    # -- the cycle ------------------------------------------------------------------------
    def update(self, inputs: ControlInput, dt: float) -> ControlOutput:
        """Compute this cycle's pulley commands. `dt` is the period in s (> 0)."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive period in s, got {dt!r}")
        measured = np.asarray(inputs.pulley_angle_rad, dtype=np.float64)
        if self._last_command_rad is None:
            self._last_command_rad = measured.copy()
        if inputs.mode is Mode.TRACK and self.zeroed:
            return self._track(inputs, dt)
        if inputs.mode is Mode.PRETENSION:
            return self._pretension(inputs, dt)
        self._pretension_setpoint_n = None
        if inputs.mode is Mode.RETURN_TO_ZERO and self.pulley_zero_rad is not None:
            return self._finish(self.pulley_zero_rad, dt, inputs.target_tip_angle_rad,
                                np.full(2, self.pretension_n), np.zeros(2), np.zeros(2),
                                rate_limit_rad_s=self.control.safe_slew_rad_s)
        return self._finish(self._last_command_rad, dt, inputs.target_tip_angle_rad,
                            np.full(2, math.nan), np.zeros(2), np.zeros(2))

    def _track(self, inputs: ControlInput, dt: float) -> ControlOutput:
        assert self.pulley_zero_rad is not None and self._solution is not None
        low, high = self.reachable_tip_angle_rad
        target_rad = min(high, max(low, inputs.target_tip_angle_rad))
        model_target = self._corrected_target(target_rad, inputs, dt)
        solution = self.inverse.update(self._solution, Target.tip_angle(model_target), self.load)
        if not np.all(np.isfinite(solution.theta_rad)) or abs(solution.target_error[0]) > 1e-3:
            # A large jump of the target: re-solve by continuation from the last solution.
            solution = self.inverse.solve(Target.tip_angle(model_target), self.load,
                                          previous=self._solution)
        self._solution = solution
        desired = np.clip(solution.tension_n, self.control.min_tension_n,
                          self.control.max_tension_n)
        feedforward = np.zeros(2)
        if self.control.feedforward_enabled:
            feedforward = (solution.pulley_reel_in_m - self._reference_reel_in_m) \
                / self.arm.pulley_radius_m
        correction = self._feedback(desired, inputs, dt)
        command = self.pulley_zero_rad + feedforward + correction
        return self._finish(command, dt, target_rad, desired, feedforward, correction,
                            model_tip=solution.tip.angle_rad, reachable=solution.reachable,
                            tracking=True)

    def _corrected_target(self, target_rad: float, inputs: ControlInput, dt: float) -> float:
        """The tip target handed to the inverse statics: the operator's, plus the outer loop's
        correction from the wire-kinematic tip estimate (when enabled and data is valid)."""
        assert self.pulley_zero_rad is not None and self._solution is not None
        if not (self.control.tip_feedback_enabled and self.control.feedback_enabled):
            return target_rad
        measured = np.asarray(inputs.pulley_angle_rad, dtype=np.float64)
        reel_in = (measured - self.pulley_zero_rad) * self.arm.pulley_radius_m \
            + self._reference_reel_in_m
        tension = np.asarray(inputs.tension_n, dtype=np.float64)
        self.tip_estimate_rad = tip_angle_from_wires(reel_in, tension,
                                                     self._solution.theta_rad, self.arm)
        low, high = self.reachable_tip_angle_rad
        # At a reach limit the outer loop cannot win: integrating there would only wind up.
        at_limit = not low < self._solution.tip.angle_rad < high
        corrected = self._tip_loop.update(target_rad, self.tip_estimate_rad, dt,
                                          hold=not inputs.tension_valid or at_limit)
        return min(high, max(low, corrected))

    def _pretension(self, inputs: ControlInput, dt: float) -> ControlOutput:
        """Ramp both tensions to the pretension under feedback, from where the drives are."""
        assert self._last_command_rad is not None
        measured_tension = np.asarray(inputs.tension_n, dtype=np.float64)
        if self._pretension_setpoint_n is None:
            start = measured_tension if inputs.tension_valid else np.zeros(2)
            self._pretension_setpoint_n = np.clip(start, 0.0, self.control.max_tension_n)
            self._integral_rad = np.zeros(2)
            self._pretension_base_rad = self._last_command_rad.copy()
            self._take_up_rad = np.zeros(2)
            self._engaged = np.zeros(2, dtype=bool)
        if not self._engaged.all():
            return self._take_up(inputs, measured_tension, dt)
        step = self.control.pretension_ramp_n_per_s * dt
        self._pretension_setpoint_n = self._pretension_setpoint_n + np.clip(
            self.pretension_n - self._pretension_setpoint_n, -step, step)
        # Pretension is tension control by definition: feedback_enabled only switches the
        # tracking feedback (to compare feedforward alone against feedforward + feedback).
        correction = self._feedback(self._pretension_setpoint_n, inputs, dt,
                                    limit_rad=self.control.pulley_travel_rad, always=True)
        command = self._pretension_base_rad + self._take_up_rad + correction
        return self._finish(command, dt, inputs.target_tip_angle_rad,
                            self._pretension_setpoint_n.copy(), np.zeros(2), correction)

    def _take_up(self, inputs: ControlInput, measured_tension: FloatArray,
                 dt: float) -> ControlOutput:
        """Reel in each slack wire at a fixed slow speed; hold the taut one.

        A slack wire does not answer the PI (its tension stays 0 whatever the pulley does),
        and pulling the taut wire alone would only bend the arm away from the slack one. The
        tension ramp starts, under feedback, once both wires carry tension.
        """
        if inputs.tension_valid:
            self._engaged |= measured_tension >= TAKE_UP_FRACTION * self.pretension_n
        self._take_up_rad += np.where(self._engaged, 0.0,
                                      self.control.pretension_take_up_rad_s * dt)
        self._pretension_setpoint_n = np.clip(measured_tension, 0.0, self.pretension_n)
        command = self._pretension_base_rad + self._take_up_rad
        return self._finish(command, dt, inputs.target_tip_angle_rad,
                            self._pretension_setpoint_n.copy(), np.zeros(2), np.zeros(2))

    def _feedback(self, desired_n: FloatArray, inputs: ControlInput, dt: float,
                  limit_rad: float | None = None, always: bool = False) -> FloatArray:
        """Model-scaled PI with a clamped integrator; frozen when the tensions are invalid."""
        if not (self.control.feedback_enabled or always):
            return np.zeros(2)
        limit = self.control.max_correction_rad if limit_rad is None else limit_rad
        self._integral_before_rad = self._integral_rad.copy()
        if inputs.tension_valid:
            error = desired_n - self._filter_tension(inputs, dt)
            rad_per_n_error = self._rad_per_n @ error
            self._integral_rad = _clamp(
                self._integral_rad + rad_per_n_error * (self._bandwidth_rad_s * dt), limit)
            proportional = rad_per_n_error * self.control.proportional_ratio
        else:
            proportional = _ZERO2
        return _clamp(self._integral_rad + proportional, limit)

    def _filter_tension(self, inputs: ControlInput, dt: float) -> FloatArray:
        """First-order low-pass of the load-cell tensions (noise must not reach the PI at the
        loop rate, where the drive lag and wire friction leave no phase margin)."""
        measured = np.array(inputs.tension_n, dtype=np.float64)
        if self._filtered_tension_n is None:
            self._filtered_tension_n = measured
        else:
            if dt != self._filter_dt:
                self._filter_dt = dt
                self._filter_alpha = 1.0 - math.exp(
                    -2.0 * math.pi * self.control.tension_filter_hz * dt)
            self._filtered_tension_n += self._filter_alpha * (measured - self._filtered_tension_n)
        return self._filtered_tension_n

    def _velocity_feedforward(self, feedforward: FloatArray, dt: float) -> FloatArray:
        """Pulley speed of the feedforward path only: the drive's velocity input must follow
        the planned motion, not echo each cycle's feedback correction."""
        previous = self._last_feedforward_rad
        self._last_feedforward_rad = feedforward.copy()
        if previous is None:
            return _ZERO2
        return _clamp((feedforward - previous) / dt, self.control.pulley_velocity_limit_rad_s)

    def _finish(self, command: FloatArray, dt: float, target_rad: float, desired: FloatArray,
                feedforward: FloatArray, correction: FloatArray, model_tip: float = math.nan,
                reachable: bool = True, tracking: bool = False,
                rate_limit_rad_s: float | None = None) -> ControlOutput:
        """Apply travel and velocity limits, remember the command, report."""
        assert self._last_command_rad is not None
        if self.pulley_zero_rad is not None:
            command = self.pulley_zero_rad + _clamp(command - self.pulley_zero_rad,
                                                    self.control.pulley_travel_rad)
        change = command - self._last_command_rad
        rate = self.control.pulley_velocity_limit_rad_s
        if rate_limit_rad_s is not None:
            rate = min(rate, rate_limit_rad_s)
        limited_change = _clamp(change, rate * dt)
        rate_limited = not np.array_equal(limited_change, change)
        if rate_limited:
            # Anti-windup by conditional integration: while the command is rate limited the
            # error is not the integrator's to fix, so this cycle's integration is undone.
            self._integral_rad = self._integral_before_rad
        new_command = self._last_command_rad + limited_change
        self._last_command_rad = new_command
        velocity = self._velocity_feedforward(feedforward, dt) if tracking else _ZERO2
        if not tracking:
            self._last_feedforward_rad = None
        return ControlOutput(
            pulley_command_rad=_pair(new_command),
            pulley_velocity_rad_s=_pair(velocity),
            desired_tension_n=_pair(desired),
            feedforward_rad=_pair(feedforward),
            correction_rad=_pair(correction),
            target_tip_angle_rad=target_rad,
            model_tip_angle_rad=model_tip,
            reachable=reachable,
            rate_limited=rate_limited,
        )
