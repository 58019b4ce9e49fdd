"""Control-loop parameters (`configs/control.yaml`): rates, gains, limits, watchdogs, jog."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from controller.config.schema import load_yaml, spec

SAFE_ACTIONS = ("hold", "pretension")


@dataclass(frozen=True)
class ControlConfig:
    """Everything the control law and the executive need besides the arm itself."""

    loop_rate_hz: float = spec(default=500.0, unit="Hz", min=10.0, max=5000.0,
                               doc="fixed control rate (500 Hz: 39 % bus load, docs/bus.md)")
    tension_bandwidth_hz: float = spec(default=3.0, unit="Hz", min=0.1, max=100.0,
                                       doc="closed-loop bandwidth of the tension PI")
    proportional_ratio: float = spec(default=0.0, min=0.0, max=1.0,
                                     doc="P gain as a fraction of the model compliance")
    tension_filter_hz: float = spec(default=30.0, unit="Hz", min=0.1, max=10000.0,
                                    doc="low-pass on the load-cell tensions before the PI")
    tip_feedback_enabled: bool = spec(default=True,
                                      doc="outer loop on the wire-kinematic tip estimate")
    tip_feedback_bandwidth_hz: float = spec(default=0.5, unit="Hz", min=0.01, max=10.0,
                                            doc="outer loop bandwidth (below the tension loop)")
    tip_correction_limit_rad: float = spec(default=0.8, unit="rad", min=0.0, max=3.0,
                                           doc="largest correction of the model's tip target")
    friction_compensation_enabled: bool = spec(
        default=True, doc="compensate routing friction between load cell and arm (capstan "
        "ratio by the commanded travel direction, smoothed over the presliding travel)")
    routing_friction_coefficient: float = spec(
        default=0.04, min=0.0, max=1.0, doc="capstan mu of the wire routing (datasheet; "
        "conservative: a plant with more friction is left to the load observer)")
    routing_wrap_angle_rad: float = spec(default=1.5708, unit="rad", min=0.0, max=20.0,
                                         doc="wrap angle phi of the routing")
    routing_presliding_m: float = spec(default=5.0e-5, unit="m", min=1.0e-7, max=0.01,
                                       doc="wire travel over which the friction turns round")
    friction_identification_enabled: bool = spec(
        default=True, doc="learn the routing's real mu from the load observer's residual at "
        "friction reversals (controller.friction_identification): the compensation, the "
        "statics' arm tensions and the tip estimate's zero then use it (needs the friction "
        "compensation and the load observer on)")
    load_event_hold_enabled: bool = spec(
        default=True, doc="while the load observer's residual is more than friction explains "
        "(a weight hung at once), the tension PI's integrator holds: its setpoints do not "
        "know the load yet (needs the friction identification)")
    load_event_common_bandwidth_hz: float = spec(
        default=3.0, unit="Hz", min=0.0, max=100.0,
        doc="during the load-event hold only the tension PI's differential reel-in holds (it "
        "steers the arm); the common one, both wires alike, relaxes the stretch the step put "
        "in both wires at this bandwidth (0: it holds too; the gain margin: docs/controller.md)")
    load_observer_enabled: bool = spec(
        default=True, doc="estimate the unknown tip force from the wire-kinematic tip angle "
        "and feed it to the inverse statics (replaces the slow tip loop)")
    load_cell_noise_n: float = spec(default=0.01, unit="N", min=0.0, max=10.0,
                                    doc="load-cell noise (datasheet, 1 sigma): bounds the "
                                    "load observer's bandwidth")
    tip_noise_allowance_rad: float = spec(default=0.002, unit="rad", min=1e-5, max=1.0,
                                          doc="tip-angle noise the load observer may add")
    presliding_gain_enabled: bool = spec(
        default=True, doc="tension PI on the compliance with the routing's presliding "
        "spring in series (a reversed wire is far stiffer until it slides)")
    series_compliance_estimate_enabled: bool = spec(
        default=True, doc="estimate the wires' series compliance the model lacks (load cell, "
        "routing) from the measured reel-ins against the tensions (controller.wire_stretch): "
        "the tension PI's gains include it, the feedforward its stretch, the tip estimate too")
    series_compliance_max_m_per_n: float = spec(
        default=4.0e-5, unit="m/N", min=0.0, max=1.0,
        doc="the series compliance estimate's bound: the tension loop's gain is at most "
        "(c_w + this) / c_w of its design on a wire with nothing in series")
    tension_gain_schedule_enabled: bool = spec(
        default=True, doc="tension PI gains from the compliance at the current solution "
        "(free joints only) instead of the reference pose")
    feedforward_enabled: bool = spec(default=True, doc="pulley feedforward from the statics")
    feedback_enabled: bool = spec(default=True, doc="PI correction on load-cell tensions")
    min_tension_n: float = spec(default=0.5, unit="N", min=0.0, max=100.0,
                                doc="never command less: a slack wire loses the arm")
    max_tension_n: float = spec(default=15.0, unit="N", min=0.1, max=1000.0,
                                doc="never command more (wire and actuator safety)")
    over_tension_fault_n: float = spec(default=18.0, unit="N", min=0.1, max=1000.0,
                                       doc="a measured tension above this is a fault")
    pulley_travel_rad: float = spec(default=3.0, unit="rad", min=0.01, max=100.0,
                                    doc="pulley commands stay within +- this of the zero")
    pulley_velocity_limit_rad_s: float = spec(default=6.0, unit="rad/s", min=0.01,
                                              max=1000.0, doc="command rate limit")
    slack_take_up_rad_s: float = spec(
        default=2.0, unit="rad/s", min=0.0, max=100.0,
        doc="while tracking, a wire measured below min_tension_n is reeled in this fast on "
        "top of the PI: a weight hung suddenly unloads the lower wire by more than the "
        "pretension, and the PI, scaled to the arm's compliance, is far too slow to take up "
        "the slack before the slack-wire fault (20 ms)")
    max_unknown_tip_mass_kg: float = spec(
        default=0.020, unit="kg", min=0.0, max=10.0,
        doc="the largest weight that may be hung at the tip unannounced (along the arm's "
        "gravity): the slack-wire bound of controller.slack_margin is computed for it")
    pretension_from_tip_load_enabled: bool = spec(
        default=False, doc="hold the larger of the arm's pretension_n and the smallest "
        "pretension for which max_unknown_tip_mass_kg, hung at once at the worst reachable "
        "pose, cannot unload a wire below min_tension_n before the pulleys move "
        "(controller.slack_margin; an error names this key when that is above max_tension_n)")
    max_correction_rad: float = spec(default=0.5, unit="rad", min=0.0, max=100.0,
                                     doc="largest feedback correction (anti-windup clamp)")
    # The model's uncertainty, as the tension cross-check (firmware_host.core.tension_check)
    # uses it.
    model_compliance_max_ratio: float = spec(
        default=3.6, min=1.0, max=100.0,
        doc="the real wires' common-mode compliance (stretch plus what is in series: load "
            "cells, routing) is at most this multiple of the model's: the cross-check allows "
            "(ratio - 1) N of residual per N of common tension change from the pretension")
    routing_friction_max_coefficient: float = spec(
        default=0.08, min=0.0, max=1.0,
        doc="the largest capstan mu the routing may have (wear, no lubricant): the "
            "cross-check allows 2 (exp(mu phi) - 1) of the tensions for friction hysteresis")
    tension_check_floor_n: float = spec(
        default=1.5, unit="N", min=0.0, max=100.0,
        doc="the cross-check's bound at the pretension (the zero's and the cells' errors, "
            "jog transients shorter than its 50 ms persistence are not counted)")
    pretension_ramp_n_per_s: float = spec(default=4.0, unit="N/s", min=0.01, max=1000.0,
                                          doc="tension ramp rate during pretension")
    pretension_take_up_rad_s: float = spec(default=0.3, unit="rad/s", min=0.001, max=100.0,
                                           doc="pulley speed that takes up a slack wire")
    pretension_tolerance_n: float = spec(default=0.1, unit="N", min=0.001, max=10.0,
                                         doc="pretension done when both wires are this close")
    pretension_settle_s: float = spec(default=0.2, unit="s", min=0.0, max=10.0,
                                      doc="... for this long")
    pretension_timeout_s: float = spec(default=10.0, unit="s", min=0.1, max=600.0,
                                       doc="pretension that takes longer is a fault")
    device_wait_timeout_s: float = spec(default=5.0, unit="s", min=0.1, max=600.0,
                                        doc="devices not all heard within this: fault")
    drive_enable_grace_s: float = spec(default=0.3, unit="s", min=0.0, max=10.0,
                                       doc="time a drive may take to report ENABLED after "
                                       "the first enable command (brakes release slowly)")
    overrun_fault_streak: int = spec(default=20, min=1, max=100000,
                                     doc="this many overrunning cycles in a row: fault")
    jog_max_rate_rad_s: float = spec(default=0.5, unit="rad/s", min=0.0, max=10.0,
                                     doc="tip-angle jog rate clamp")
    jog_max_accel_rad_s2: float = spec(default=8.0, unit="rad/s^2", min=0.01, max=1000.0,
                                       doc="jog rate slew limit (stops within 100 ms)")
    target_min_rad: float = spec(default=-1.9, unit="rad", min=-6.3, max=6.3,
                                 doc="lowest tip-angle target (also clamped to reachable)")
    target_max_rad: float = spec(default=1.9, unit="rad", min=-6.3, max=6.3,
                                 doc="highest tip-angle target (also clamped to reachable)")
    known_tip_fex_n: float = spec(default=0.0, unit="N", min=-100.0, max=100.0,
                                  doc="tip load the feedforward assumes, x")
    known_tip_fey_n: float = spec(default=0.0, unit="N", min=-100.0, max=100.0,
                                  doc="tip load the feedforward assumes, y")
    known_tip_me_nm: float = spec(default=0.0, unit="N*m", min=-10.0, max=10.0,
                                  doc="tip couple the feedforward assumes")
    zero_pose_tip_angle_rad: float | None = spec(
        default=None, unit="rad", min=-3.2, max=3.2,
        doc="the real arm's tip angle when the pulley zero is taken (end of pretension), "
        "measured once on the rig (camera, protractor); null: assume the model's equilibrium "
        "at the pretension. The wire-kinematic tip estimate is relative to this pose")
    zero_pose_anchor_enabled: bool = spec(
        default=True, doc="check the zero pose (the statics', or the measured one) against "
        "the wire kinematics since pretension first made both wires taut; a tip weight hung "
        "during pretension (a force above zero_pose_weight_threshold_n) moves the zero pose "
        "to where the wires say and starts the load observer from that force")
    zero_pose_weight_threshold_n: float = spec(
        default=0.05, unit="N", min=0.0, max=100.0,
        doc="smallest tip force the zero-pose check takes for a weight: above the force "
        "that the engagement pose's own error (0.03-0.05 rad on the unweighted plants of "
        "the bench family, ~0.015 N) stands for")
    safe_action: str = spec(default="pretension", choices=SAFE_ACTIONS,
                            doc="on a fault that leaves drives and load cells healthy: hold the "
                            "pulleys, or move them back to the pretension zero")
    safe_slew_rad_s: float = spec(default=1.0, unit="rad/s", min=0.01, max=1000.0,
                                  doc="pulley speed of the move back to the pretension zero")
    tension_error_fault_n: float = spec(default=3.0, unit="N", min=0.1, max=1000.0,
                                        doc="|desired - measured| tension above this for "
                                        "50 ms while tracking: the loop lost the wire")
    following_error_limit_rad: float = spec(default=0.1, unit="rad", min=0.001, max=100.0,
                                            doc="|command - measured pulley| above this for "
                                            "10 cycles: the drive does not follow (stuck)")
    heartbeat_rate_hz: float = spec(default=10.0, unit="Hz", min=0.1, max=1000.0)
    auto_run: bool = spec(default=True, doc="go from READY to RUN without a command")

    def validate(self) -> list[tuple[str, object, str]]:
        problems: list[tuple[str, object, str]] = []
        if self.min_tension_n >= self.max_tension_n:
            problems.append(("min_tension_n", self.min_tension_n,
                             f"must be below max_tension_n = {self.max_tension_n}"))
        if self.over_tension_fault_n <= self.max_tension_n:
            problems.append(("over_tension_fault_n", self.over_tension_fault_n,
                             f"must be above max_tension_n = {self.max_tension_n}"))
        if self.target_min_rad >= self.target_max_rad:
            problems.append(("target_min_rad", self.target_min_rad,
                             f"must be below target_max_rad = {self.target_max_rad}"))
        if self.tip_feedback_bandwidth_hz > 0.5 * self.tension_bandwidth_hz:
            problems.append(("tip_feedback_bandwidth_hz", self.tip_feedback_bandwidth_hz,
                             "must be at most half of tension_bandwidth_hz = "
                             f"{self.tension_bandwidth_hz:g} (cascade)"))
        if self.tension_bandwidth_hz > self.loop_rate_hz / 10.0:
            problems.append(("tension_bandwidth_hz", self.tension_bandwidth_hz,
                             f"must be at most loop_rate_hz / 10 = {self.loop_rate_hz / 10:g}"))
        return problems

    @property
    def period_s(self) -> float:
        return 1.0 / self.loop_rate_hz


def load_control_config(path: str | Path) -> ControlConfig:
    return load_yaml(ControlConfig, path)
