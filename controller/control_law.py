"""The control law: tension feedforward from statics, pulley commands, load-cell feedback.

Pure: `TensionController.update(ControlInput, dt) -> ControlOutput`, no I/O and no clock. The
executive owns the state machine and tells the law which `Mode` to run.

Pulley coordinates: commands are absolute drive angles. At the end of pretension the executive
calls `take_zero()`; from then on a command is
    zero + (s(theta_d, T_d) - s_ref) / r + correction,
where s is the pulley reel-in from the wire-length kinematics (path shortening plus stretch),
s_ref the reel-in of the reference state (both wires at pretension) and `correction` the PI
output on the load-cell tension error.

Feedback gains follow from the model, so they carry over to another arm
(controller.tension_feedback). The zero pose is the statics' at the zero's tensions, checked
against the wire kinematics since pretension made both wires taut (controller.zero_pose).
"""

from __future__ import annotations

import math

import numpy as np

from controller import control_setup as setup
from controller.config import ArmConfig
from controller.control_config import ControlConfig
from controller.control_types import ControlInput, ControlOutput, Mode, Pair, output_of
from controller.correction_bound import CorrectionBound
from controller.experiment import ExperimentProgram
from controller.forward import forward_statics
from controller.inverse import InverseSolution, InverseStatics, Target
from controller.kinematics import (
    FloatArray,
    pulley_reel_in_m,
    wire_length_change_m,
)
from controller.model_correction import ModelCorrection
from controller.pretension import Pretension
from controller.slack_margin import law_pretension_n
from controller.statics import TipLoad
from controller.tension_feedback import TensionFeedback, clamped, clipped
from controller.tip_observer import TipAngleLoop, tip_angle_from_wire_sums, tip_angle_from_wires
from controller.tracking_step import ScalarPose
from controller.wire_stretch import measured_reel_in_m
from controller.zero_pose import WireSnapshot, anchored_zero

REACH_LIMIT_TOLERANCE_RAD = 1e-5  # well above the inverse update's 1 urad tolerance

__all__ = ["ControlInput", "ControlOutput", "Mode", "TensionController"]


class TensionController:
    """Feedforward from inverse statics plus a model-scaled PI on the wire tensions.

    Per-wire state is pairs of floats: on two numbers a numpy call costs more than the sums.
    """

    def __init__(self, arm: ArmConfig, control: ControlConfig,
                 experiment: ExperimentProgram | None = None) -> None:
        self.arm = arm
        self.control = control
        self.experiment = experiment  # what Mode.EXPERIMENT runs (wirearm calibrate)
        self.load = TipLoad(control.known_tip_fex_n, control.known_tip_fey_n,
                            control.known_tip_me_nm)
        # The arm's pretension, or the one no unknown tip weight can slacken (slack_margin).
        pretension = law_pretension_n(arm, control, self.load)
        self.pretension_n = pretension
        self.inverse = InverseStatics(arm, pretension_n=pretension,
                                      max_tension_n=control.max_tension_n)
        reference = forward_statics(self.inverse.model, (pretension, pretension), self.load)
        self._reference_theta = setup.zero_pose_theta_rad(self.inverse, self.load, control,
                                                          reference.theta_rad)
        self.reference_tip_angle_rad = arm.base_angle_rad + float(np.sum(self._reference_theta))
        # The wire each pulley had reeled in at its zero, with both wires at the pretension.
        reel_in1, reel_in2 = pulley_reel_in_m(
            wire_length_change_m(self._reference_theta, arm),
            np.array([pretension, pretension]), arm).tolist()
        self._reference_reel_in_m: Pair = (reel_in1, reel_in2)
        self._pulley_radius_m = float(arm.pulley_radius_m)
        self.compliance_m_per_n = setup.tension_compliance_m_per_n(
            self.inverse.model, reference.theta_rad, pretension, self.load)
        self._correction = ModelCorrection(
            self.inverse, control, self.load,
            self.inverse.solve(Target.tip_angle(self.reference_tip_angle_rad), self.load))
        self._pi = TensionFeedback(control, self._correction, self._pulley_radius_m,
                                   arm.wire_compliance_m_per_n)
        self._pretension_phase = Pretension(control, pretension)
        self.reachable_tip_angle_rad = setup.reachable_tip_range_rad(self.inverse, self.load,
                                                                     control)
        self._tip_loop = TipAngleLoop(control.tip_feedback_bandwidth_hz,
                                      control.tip_correction_limit_rad)
        self.tip_estimate_rad = math.nan
        self.reset()

    @property
    def correction_bound(self) -> CorrectionBound:
        """The bound on the tension PI's correction (model tension under the fault limit)."""
        return self._pi.bound

    def reset(self) -> None:
        """Forget the zero, the integrators and the tracked solution (a fresh start)."""
        self._pulley_zero_rad: Pair | None = None
        self._last_command_rad: Pair | None = None
        self._pi.reset()
        self._last_feedforward_rad: Pair | None = None
        self._pretension_phase.reset()
        self._solution: InverseSolution | None = None
        self._correction.reset()
        self._pi.set_gains(self.compliance_m_per_n)

    def take_zero(self) -> None:
        """Pretension is done: the current command becomes the pulley zero (bumpless)."""
        if self._last_command_rad is None:
            raise ValueError("take_zero() needs at least one PRETENSION cycle first")
        self._pulley_zero_rad = self._last_command_rad
        self._pi.reset_integral()
        self._tip_loop.reset()
        self._pretension_phase.stop()
        filtered = self._pi.filtered_tension_n
        self._correction.observer.reset()
        # A weight hung during pretension moves the zero pose, a measured (unloaded) one too.
        anchored = filtered is not None and self._anchor_zero(filtered)
        measured = not anchored and self.control.zero_pose_tip_angle_rad is not None
        if (filtered is not None and not anchored and not measured
                and self.control.friction_compensation_enabled):
            self._zero_from_tensions(filtered)
        self._solution = self.inverse.solve(Target.tip_angle(self.reference_tip_angle_rad),
                                            self._correction.load)
        if filtered is not None:
            self._correction.take_zero(self._reference_theta, filtered, self._solution.stop_side,
                                       measured)
            self._pi.stretch.take_zero(filtered)

    def _anchor_zero(self, cell_tension_n: Pair) -> bool:
        """The zero pose from the engagement pose and the wires' travel since
        (controller.zero_pose) when they show a weight hung during pretension; False when
        they do not, or when off or not possible (the caller keeps the statics' zero)."""
        engaged = self._pretension_phase.engaged_snapshot
        pulleys = self._pretension_phase.pulley_rad
        if not self.control.zero_pose_anchor_enabled or engaged is None or pulleys is None:
            return False
        radius, stretch = self._pulley_radius_m, self.arm.wire_compliance_m_per_n
        correction = self._correction
        now = WireSnapshot(pulleys, cell_tension_n, correction.arm_tension(cell_tension_n))
        change_m = (now.path_difference_m(radius, stretch)
                    - engaged.path_difference_m(radius, stretch))
        zero = anchored_zero(self.inverse.model, self.load, engaged, now, change_m,
                             self._reference_theta, correction.observer.limit_n)
        if zero is None or abs(zero.force_n) <= self.control.zero_pose_weight_threshold_n:
            return False
        self._set_reference_pose(zero.theta_rad, cell_tension_n)
        if correction.observer_on:
            correction.start_load(zero.force_n)
        return True

    def _zero_from_tensions(self, cell_tension_n: Pair) -> None:
        """The zero pose from the statics at the tensions the arm feels now: pretension
        leaves the routing friction of its last motion in the wires, and the arm stands
        where that differential holds it, not at the frictionless equilibrium."""
        arm_tension = self._correction.arm_tension(cell_tension_n)
        self._set_reference_pose(forward_statics(self.inverse.model, arm_tension, self.load,
                                                 self._reference_theta).theta_rad,
                                 cell_tension_n)

    def _set_reference_pose(self, theta_rad: FloatArray, cell_tension_n: Pair) -> None:
        """The shape the pulley zero stands for, and the reel-ins it implies."""
        self._reference_theta = theta_rad
        self.reference_tip_angle_rad = self.arm.base_angle_rad + float(
            np.sum(self._reference_theta))
        reel_in1, reel_in2 = pulley_reel_in_m(
            wire_length_change_m(self._reference_theta, self.arm), np.array(cell_tension_n),
            self.arm).tolist()
        self._reference_reel_in_m = (reel_in1, reel_in2)

    @property
    def pulley_zero_rad(self) -> FloatArray | None:
        """The pulley zero taken at the end of pretension, (2,) rad (a fresh array), or None."""
        zero = self._pulley_zero_rad
        return None if zero is None else np.array(zero)

    @property
    def zeroed(self) -> bool:
        return self._pulley_zero_rad is not None

    @property
    def has_command(self) -> bool:
        """True once a command exists to hold (the first update seeds it from the drives)."""
        return self._last_command_rad is not None

    @property
    def last_command_rad(self) -> tuple[float, float] | None:
        return self._last_command_rad

    # -- the cycle ------------------------------------------------------------------------
    def update(self, inputs: ControlInput, dt: float) -> ControlOutput:
        """Compute this cycle's pulley commands. `dt` is the period in s (> 0)."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive period in s, got {dt!r}")
        if self._last_command_rad is None:
            measured1, measured2 = float(inputs.pulley_angle_rad[0]), float(
                inputs.pulley_angle_rad[1])
            if not (math.isfinite(measured1) and math.isfinite(measured2)):
                raise ValueError(f"pulley angles must be finite to hold, got {inputs!r}")
            self._last_command_rad = (measured1, measured2)
        mode = inputs.mode
        if mode is Mode.TRACK and self._pulley_zero_rad is not None:
            return self._track(inputs, dt)
        if mode is Mode.PRETENSION:
            return self._pretension(inputs, dt)
        if (mode is Mode.EXPERIMENT and self._pulley_zero_rad is not None
                and self.experiment is not None):
            return self._experiment(inputs, dt)
        self._pretension_phase.stop()
        if mode is Mode.RETURN_TO_ZERO and self._pulley_zero_rad is not None:
            return self._finish(self._pulley_zero_rad, dt, inputs.target_tip_angle_rad,
                                (self.pretension_n, self.pretension_n), (0.0, 0.0), (0.0, 0.0),
                                rate_limit_rad_s=self.control.safe_slew_rad_s)
        return self._finish(self._last_command_rad, dt, inputs.target_tip_angle_rad,
                            (math.nan, math.nan), (0.0, 0.0), (0.0, 0.0))

    def _track(self, inputs: ControlInput, dt: float) -> ControlOutput:
        assert self._pulley_zero_rad is not None and self._solution is not None
        control = self.control
        low, high = self.reachable_tip_angle_rad
        target_rad = min(high, max(low, inputs.target_tip_angle_rad))
        model_target = self._corrected_target(target_rad, inputs, dt)
        load = self._correction.load
        solution = self.inverse.update(self._solution, Target.tip_angle(model_target), load)
        # The tip angle (base + the joint angles' sum) is finite exactly when every joint
        # angle is (angles cannot overflow it): a float test, not a numpy sum.
        if not math.isfinite(solution.tip.angle_rad) or abs(solution.target_error[0]) > 1e-3:
            # A large jump of the target: re-solve by continuation from the last solution.
            solution = self.inverse.solve(Target.tip_angle(model_target), load,
                                          previous=self._solution)
        self._solution = solution
        # The inverse statics gives the tensions the arm must feel; the cells read them
        # before the routing friction.
        tension1, tension2 = self._correction.cell_setpoint(
            (float(solution.tension_n[0]), float(solution.tension_n[1])))
        desired = (clipped(tension1, control.min_tension_n, control.max_tension_n),
                   clipped(tension2, control.min_tension_n, control.max_tension_n))
        feedforward = (0.0, 0.0)
        if control.feedforward_enabled:
            reel_in1, reel_in2 = solution.pulley_reel_in_m.tolist()
            reference1, reference2 = self._reference_reel_in_m
            radius = self._pulley_radius_m
            feedforward = ((reel_in1 - reference1) / radius, (reel_in2 - reference2) / radius)
        correction = self._feedback(desired, inputs, dt)
        reel_in = self._measured_reel_in_m(inputs)
        self._pi.observe_stretch(reel_in, solution)
        self._observe_load(inputs, solution, reel_in, dt)
        zero1, zero2 = self._pulley_zero_rad
        command = (zero1 + feedforward[0] + correction[0], zero2 + feedforward[1] + correction[1])
        return self._finish(command, dt, target_rad, desired, feedforward, correction,
                            model_tip=solution.tip.angle_rad, reachable=solution.reachable,
                            tracking=True)

    def _experiment(self, inputs: ControlInput, dt: float) -> ControlOutput:
        """The pulleys at zero + the experiment's offsets; no tension setpoint (NaN), so the
        tension-tracking watchdog stands aside while the slack, over-tension and following
        watchdogs and the travel and rate limits of `_finish` all apply."""
        assert self._pulley_zero_rad is not None and self.experiment is not None
        common, differential = self.experiment.offsets_rad(inputs, dt)
        zero1, zero2 = self._pulley_zero_rad
        offsets = (common + differential, common - differential)
        return self._finish((zero1 + offsets[0], zero2 + offsets[1]), dt,
                            inputs.target_tip_angle_rad, (math.nan, math.nan), (0.0, 0.0),
                            offsets)

    def _observe_load(self, inputs: ControlInput, solution: InverseSolution,
                      measured_reel_in_m: Pair, dt: float) -> None:
        """The tip-load observer's step, and every few cycles the sensitivities (and the
        tension PI's gains, when scheduled) at the new solution."""
        correction = self._correction
        if correction.observer_on and self.control.feedback_enabled:
            estimate = self._wire_tip_estimate(inputs, solution, measured_reel_in_m)
            filtered = self._pi.filtered_tension_n
            hold = not inputs.tension_valid or filtered is None
            correction.observe_tip(estimate, filtered or (math.nan, math.nan), solution, dt,
                                   hold)
        compliance = correction.refresh(solution)
        if compliance is not None:
            self._pi.set_gains(compliance)

    def _measured_reel_in_m(self, inputs: ControlInput) -> Pair:
        """The wire each pulley has reeled in (m, controller.wire_stretch)."""
        assert self._pulley_zero_rad is not None
        return measured_reel_in_m(inputs.pulley_angle_rad, self._pulley_zero_rad,
                                  self._reference_reel_in_m, self._pulley_radius_m)

    def _wire_tip_estimate(self, inputs: ControlInput, solution: InverseSolution,
                           measured_reel_in_m: Pair) -> float:
        """The tip angle the wire kinematics read from the pulleys' reel-ins (m) and the
        tensions (rad)."""
        # less the stretch c_w leaves out
        reel_in = self._pi.stretch.unstretched_m(measured_reel_in_m, inputs.tension_n)
        pose = solution.geometry  # the scalar update's pose holds the sums the estimate needs
        if isinstance(pose, ScalarPose) and pose.theta is solution.theta_rad:
            estimate = tip_angle_from_wire_sums(
                reel_in, inputs.tension_n, pose.tip_angle_rad, pose.half_sum,
                len(pose.angles), self.arm)
        else:
            estimate = tip_angle_from_wires(reel_in, inputs.tension_n, solution.theta_rad,
                                            self.arm)
        self.tip_estimate_rad = estimate + self._correction.zero_offset_rad
        return self.tip_estimate_rad

    def _corrected_target(self, target_rad: float, inputs: ControlInput, dt: float) -> float:
        """The tip target handed to the inverse statics: the operator's, plus the outer loop's
        correction from the wire-kinematic tip estimate (when enabled and data is valid; the
        load observer, when on, does this job instead)."""
        assert self._pulley_zero_rad is not None and self._solution is not None
        if not (self.control.tip_feedback_enabled and self.control.feedback_enabled) \
                or self._correction.observer_on:
            return target_rad
        self._wire_tip_estimate(inputs, self._solution, self._measured_reel_in_m(inputs))
        low, high = self.reachable_tip_angle_rad
        # At a reach limit the outer loop cannot push further out: integrating that way would
        # only wind up; back inward it must still act (a real tip beyond the limit). The model
        # tip meets a clamped target only to the solver's tolerance (1e-14 below it, say), so
        # "at" the limit is within REACH_LIMIT_TOLERANCE_RAD of it.
        model_tip = self._solution.tip.angle_rad
        outward = target_rad - self.tip_estimate_rad  # the sign the correction would move
        pushing_out = ((outward > 0.0 and model_tip >= high - REACH_LIMIT_TOLERANCE_RAD)
                       or (outward < 0.0 and model_tip <= low + REACH_LIMIT_TOLERANCE_RAD))
        corrected = self._tip_loop.update(target_rad, self.tip_estimate_rad, dt,
                                          hold=not inputs.tension_valid or pushing_out)
        return min(high, max(low, corrected))

    def _pretension(self, inputs: ControlInput, dt: float) -> ControlOutput:
        """Take up the slack, then ramp both tensions to the pretension (controller.pretension)."""
        assert self._last_command_rad is not None
        command, setpoint, correction = self._pretension_phase.step(
            inputs, dt, self._last_command_rad, self._pi, self._correction)
        return self._finish(command, dt, inputs.target_tip_angle_rad, setpoint, (0.0, 0.0),
                            correction)

    def _feedback(self, desired_n: Pair, inputs: ControlInput, dt: float) -> Pair:
        """The tracking tension PI's correction (controller.tension_feedback), with the slack
        take-up; pretension runs the PI itself (controller.pretension)."""
        if not self.control.feedback_enabled:
            return (0.0, 0.0)
        # A load step the observer has not caught up with yet: the setpoints do not know the
        # load, and pulling the tensions back to them would let the arm sink; the pulleys hold.
        hold = self.control.load_event_hold_enabled and self._correction.load_event
        return self._pi.step(desired_n, inputs, dt, self.control.max_correction_rad,
                             take_up_slack=True, hold_integral=hold)

    def _velocity_feedforward(self, feedforward: Pair, dt: float) -> Pair:
        """Pulley speed of the feedforward path only: the drive's velocity input must follow
        the planned motion, not echo each cycle's feedback correction."""
        previous = self._last_feedforward_rad
        self._last_feedforward_rad = feedforward
        if previous is None:
            return (0.0, 0.0)
        limit = self.control.pulley_velocity_limit_rad_s
        return (clamped((feedforward[0] - previous[0]) / dt, limit),
                clamped((feedforward[1] - previous[1]) / dt, limit))

    def _observe_friction(self, command_step_rad: Pair, feedforward: Pair,
                          tracking: bool) -> None:
        """Advance the routing friction estimate by this cycle's pulley travel.

        While tracking, only the feedforward's travel counts: the compensation moves the
        tension setpoint, and letting the feedback's own travel flip the estimated friction
        closes a positive loop (setpoint up, reel in, friction turns, setpoint up) that rings
        inside the presliding band at ~20 Hz. Elsewhere (pretension) the whole command counts,
        so the zero pose sees the friction the start-up left in the wires."""
        if not tracking:
            self._correction.observe_pulleys(command_step_rad, self._pulley_radius_m)
            return
        previous = self._last_feedforward_rad
        if previous is not None:
            self._correction.observe_pulleys((feedforward[0] - previous[0],
                                              feedforward[1] - previous[1]),
                                             self._pulley_radius_m)

    def _finish(self, command: Pair, dt: float, target_rad: float, desired: Pair,
                feedforward: Pair, correction: Pair, model_tip: float = math.nan,
                reachable: bool = True, tracking: bool = False,
                rate_limit_rad_s: float | None = None) -> ControlOutput:
        """Apply travel and velocity limits, remember the command, report. A command that is
        not finite raises before anything is remembered: the last command stays holdable."""
        assert self._last_command_rad is not None
        command1, command2 = command
        if not (math.isfinite(command1) and math.isfinite(command2)):
            raise ValueError(f"pulley command is not finite: {command!r}")
        if self._pulley_zero_rad is not None:
            zero1, zero2 = self._pulley_zero_rad
            travel = self.control.pulley_travel_rad
            command1 = zero1 + clamped(command1 - zero1, travel)
            command2 = zero2 + clamped(command2 - zero2, travel)
        last1, last2 = self._last_command_rad
        change1, change2 = command1 - last1, command2 - last2
        rate = self.control.pulley_velocity_limit_rad_s
        if rate_limit_rad_s is not None:
            rate = min(rate, rate_limit_rad_s)
        limited1, limited2 = clamped(change1, rate * dt), clamped(change2, rate * dt)
        rate_limited = limited1 != change1 or limited2 != change2
        if rate_limited:
            self._pi.undo_integration()
        new_command = (last1 + limited1, last2 + limited2)
        self._last_command_rad = new_command
        self._observe_friction((limited1, limited2), feedforward, tracking)
        self._correction.observe_command((limited1, limited2), self._pulley_radius_m)
        velocity = self._velocity_feedforward(feedforward, dt) if tracking else (0.0, 0.0)
        if not tracking:
            self._last_feedforward_rad = None
        return output_of(
            pulley_command_rad=new_command,
            pulley_velocity_rad_s=velocity,
            desired_tension_n=desired,
            feedforward_rad=feedforward,
            correction_rad=correction,
            target_tip_angle_rad=target_rad,
            model_tip_angle_rad=model_tip,
            reachable=reachable,
            rate_limited=rate_limited,
            estimated_tip_angle_rad=self.tip_estimate_rad if tracking else math.nan,
        )
