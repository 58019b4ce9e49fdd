"""Pure pieces of the loop: state table, target generator, schedule, control law, telemetry."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from controller.config import ArmConfig
from controller.config.schema import ConfigError, load_section
from controller.control_config import ControlConfig, load_control_config
from controller.control_law import ControlInput, ControlOutput, Mode, TensionController
from controller.forward import forward_statics
from controller.kinematics import pulley_reel_in_m, wire_length_change_m
from controller.teleop import TargetGenerator
from controller.tip_observer import tip_angle_from_wires
from drivers.health import HealthState
from drivers.wirearm_codec import (
    DriveState,
)
from firmware_host.core.cycle_inputs import (
    DeviceSnapshot,
)
from firmware_host.core.cycle_report import (
    CycleReport,
    telemetry_record,
)
from firmware_host.core.state_machine import (
    STATE_POLICY,
    TRANSITIONS,
    Event,
    FaultReason,
    SafeAction,
    State,
    StateMachine,
)
from firmware_host.core.telemetry import (
    COLUMNS,
    TelemetryRow,
    TelemetryWriter,
    read_telemetry,
)
from firmware_host.core.timing import (
    DeadlineSchedule,
)
from firmware_host.core.watchdog import (
    Watchdog,
)
from tests.conftest import REPO

CONTROL = load_control_config(REPO / "configs" / "control.yaml")


# -- state machine ------------------------------------------------------------------------------
def test_fault_and_estop_are_left_only_by_reset() -> None:
    for state in (State.FAULT, State.ESTOP):
        exits = {event for (source, event), target in TRANSITIONS.items()
                 if source is state and target is not state}
        assert exits <= {Event.RESET, Event.ESTOP}
        assert TRANSITIONS[(state, Event.RESET)] is State.WAIT_DEVICES


def test_every_active_state_faults_and_estops() -> None:
    for state in (State.WAIT_DEVICES, State.PRETENSION, State.READY, State.RUN):
        assert TRANSITIONS[(state, Event.FAULT)] is State.FAULT
        assert TRANSITIONS[(state, Event.ESTOP)] is State.ESTOP


def test_first_fault_reason_is_kept_until_reset() -> None:
    machine = StateMachine()
    for event in (Event.START, Event.DEVICES_READY, Event.PRETENSIONED, Event.RUN):
        assert machine.fire(event, 0.0)
    assert machine.fire(Event.FAULT, 1.0, FaultReason.OVER_TENSION)
    assert not machine.fire(Event.FAULT, 1.1, FaultReason.LOADCELL_STALE)
    assert not machine.fire(Event.RUN, 1.2)
    assert machine.fault_reason is FaultReason.OVER_TENSION
    assert machine.fire(Event.RESET, 2.0)
    reason: FaultReason = machine.fault_reason
    assert machine.state is State.WAIT_DEVICES and reason is FaultReason.NONE
    assert [t.target for t in machine.history][-2:] == [State.FAULT, State.WAIT_DEVICES]


# -- target generator ---------------------------------------------------------------------------
def test_jog_rate_is_clamped_and_slew_limited() -> None:
    generator = TargetGenerator(-1.0, 1.0, max_rate_rad_s=0.5, max_accel_rad_s2=5.0)
    rates = []
    for _ in range(100):  # 0.2 s at 500 Hz asking for 3 rad/s
        before = generator.target_rad
        generator.update(3.0, 0.002)
        rates.append((generator.target_rad - before) / 0.002)
    assert max(rates) == pytest.approx(0.5)
    assert rates[0] == pytest.approx(0.01)  # 5 rad/s^2 * 2 ms in the first cycle


def test_jog_stops_within_100_ms_when_the_rate_drops_to_zero() -> None:
    generator = TargetGenerator(-1.0, 1.0, max_rate_rad_s=0.5, max_accel_rad_s2=5.0)
    for _ in range(200):
        generator.update(0.5, 0.002)
    stopped_after = None
    for cycle in range(1, 100):
        generator.update(0.0, 0.002)
        if generator.rate_rad_s == 0.0:
            stopped_after = cycle * 0.002
            break
    assert stopped_after is not None and stopped_after <= 0.1


def test_target_is_clamped_to_the_range_and_goal_does_not_overshoot() -> None:
    generator = TargetGenerator(-0.2, 0.3, max_rate_rad_s=0.5, max_accel_rad_s2=5.0)
    for _ in range(1000):
        generator.update(0.5, 0.002)
    assert generator.target_rad == 0.3 and generator.rate_rad_s == 0.0
    generator.set_goal(-5.0)  # clamped to the range
    trace = [generator.update(0.0, 0.002) for _ in range(1000)]
    assert min(trace) == pytest.approx(-0.2) and min(trace) >= -0.2
    assert generator.target_rad == pytest.approx(-0.2)


# -- schedule -----------------------------------------------------------------------------------
class _FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline_s: float) -> None:
        self.t = max(self.t, deadline_s)


def test_schedule_counts_and_skips_missed_periods() -> None:
    clock = _FakeClock()
    schedule = DeadlineSchedule(clock, 0.002)
    assert schedule.wait_next() == pytest.approx(0.002)
    clock.t += 0.0071  # a cycle that ran 7.1 ms: the deadlines at 4, 6 and 8 ms are missed
    deadline = schedule.wait_next()
    assert schedule.timing.missed_deadlines == 3
    assert schedule.timing.overrun_streak == 1
    assert deadline == pytest.approx(0.010)  # phase kept: no burst of catch-up cycles
    schedule.wait_next()
    assert schedule.timing.overrun_streak == 0 and schedule.timing.cycles == 3


# -- control config -----------------------------------------------------------------------------
@pytest.mark.parametrize(("key", "value", "fragment"), [
    ("min_tension_n", 20.0, "below max_tension_n"),
    ("over_tension_fault_n", 10.0, "above max_tension_n"),
    ("tension_bandwidth_hz", 80.0, "loop_rate_hz / 10"),
    ("tip_feedback_bandwidth_hz", 2.0, "cascade"),
    ("safe_action", "panic", "one of 'hold', 'pretension'"),
])
def test_bad_control_config_names_the_key(key: str, value: object, fragment: str) -> None:
    fields = {f.name: getattr(CONTROL, f.name) for f in dataclasses.fields(CONTROL)}
    with pytest.raises(ConfigError) as caught:
        load_section(ControlConfig, {**fields, key: value}, source="control.yaml")
    assert caught.value.key == key and fragment in str(caught.value)


# -- control law --------------------------------------------------------------------------------
def _zeroed(arm: ArmConfig, control: ControlConfig = CONTROL) -> TensionController:
    law = TensionController(arm, control)
    pretension = (law.pretension_n, law.pretension_n)
    law.update(ControlInput(Mode.PRETENSION, 0.0, pretension, True, (1.0, -1.0)), 0.002)
    law.take_zero()
    return law


def _track(law: TensionController, target: float, tension: tuple[float, float],
           position: tuple[float, float] = (1.0, -1.0), valid: bool = True) -> ControlOutput:
    return law.update(ControlInput(Mode.TRACK, target, tension, valid, position), 0.002)


def _reel_in_from_hole_positions_m(theta_rad: np.ndarray, tension_n: tuple[float, float],
                                  arm: ArmConfig) -> np.ndarray:
    """Wire each pulley has reeled in, (2,) m, from first principles: each wire runs straight
    from its hole in one vertebra's face to the hole in the next (faces h0/2 either side of
    the pin, holes d/2 above and below the axis), and the free wire stretches by T l / (E A).
    Plain vector geometry: none of controller.kinematics is used."""
    half_gap = arm.joint_gap_m / 2
    area = math.pi * arm.wire_diameter_m**2 / 4
    reel_in = []
    for wire, offset in ((0, arm.wire_spacing_m / 2), (1, -arm.wire_spacing_m / 2)):
        path = 0.0
        for angle in theta_rad:  # in the frame of the link before the joint, pin at 0
            before = np.array([-half_gap, offset])
            after = np.array([half_gap * math.cos(angle) - offset * math.sin(angle),
                              half_gap * math.sin(angle) + offset * math.cos(angle)])
            path += float(np.hypot(*(after - before))) - arm.joint_gap_m
        stretch = tension_n[wire] * arm.wire_free_length_m / (arm.wire_modulus_pa * area)
        reel_in.append(stretch - path)
    return np.array(reel_in)


def test_feedforward_moves_the_pulleys_by_the_wire_geometry_of_the_commanded_state(
        arm: ArmConfig) -> None:
    """Independent of the law's own kinematics: the state the law commands is the forward
    statics of its desired tensions, and its pulleys move by that state's reel-in from hole
    positions (above) between two targets. The pulley zero and the reference state cancel in
    the difference."""
    law = _zeroed(arm, dataclasses.replace(CONTROL, feedback_enabled=False,
                                           friction_compensation_enabled=False,
                                           pulley_velocity_limit_rad_s=1000.0))
    outputs = {}
    for offset_rad in (0.0, 0.3):
        target = law.reference_tip_angle_rad + offset_rad
        for _ in range(50):
            outputs[offset_rad] = _track(law, target, (3.0, 2.0))
    reel_in = {}
    for offset_rad, output in outputs.items():
        assert output.correction_rad == (0.0, 0.0)  # feedforward alone
        tension = output.desired_tension_n
        assert all(CONTROL.min_tension_n < t < CONTROL.max_tension_n for t in tension)
        state = forward_statics(arm, tension, law.load).theta_rad
        tip_rad = arm.base_angle_rad + float(np.sum(state))
        assert tip_rad == pytest.approx(law.reference_tip_angle_rad + offset_rad, abs=1e-6)
        reel_in[offset_rad] = _reel_in_from_hole_positions_m(state, tension, arm)
    moved_rad = (np.array(outputs[0.3].pulley_command_rad)
                 - np.array(outputs[0.0].pulley_command_rad))
    expected_rad = (reel_in[0.3] - reel_in[0.0]) / arm.pulley_radius_m
    assert np.allclose(moved_rad, expected_rad, atol=1e-6), (moved_rad, expected_rad)
    # Hand check of the size: bending up by 0.3 rad shortens the upper wire by about
    # (d/2) * 0.3 = 1.6 mm (0.16 rad of a 10 mm pulley) and lets the lower one out as much.
    assert moved_rad[0] == pytest.approx(0.161, abs=0.02)
    assert moved_rad[1] == pytest.approx(-0.161, abs=0.03)


def test_feedback_corrects_a_tension_error_in_the_right_direction(arm: ArmConfig) -> None:
    law = _zeroed(arm, dataclasses.replace(CONTROL, tip_feedback_enabled=False))
    target = law.reference_tip_angle_rad
    first = _track(law, target, (law.pretension_n, law.pretension_n))
    low = None
    for _ in range(100):  # both wires read 1 N below the pretension
        low = _track(law, target, (law.pretension_n - 1.0, law.pretension_n - 1.0))
    assert first is not None and low is not None
    assert all(c > 0 for c in low.correction_rad)      # reel both in
    frozen = _track(law, target, (0.0, 0.0), valid=False)
    assert frozen.correction_rad == low.correction_rad  # invalid data: integrator frozen


def test_correction_is_clamped_for_anti_windup(arm: ArmConfig) -> None:
    control = dataclasses.replace(CONTROL, tip_feedback_enabled=False, max_correction_rad=0.05)
    law = _zeroed(arm, control)
    output = None
    for _ in range(5000):
        output = _track(law, law.reference_tip_angle_rad, (0.1, 0.1))
    assert output is not None and max(abs(c) for c in output.correction_rad) <= 0.05 + 1e-12
    recovered = None
    for _ in range(20):  # no windup: the correction starts to come back at once
        recovered = _track(law, law.reference_tip_angle_rad, (6.0, 6.0))
    assert recovered is not None
    assert max(abs(c) for c in recovered.correction_rad) < 0.05


def test_command_rate_and_travel_are_limited(arm: ArmConfig) -> None:
    control = dataclasses.replace(CONTROL, pulley_velocity_limit_rad_s=1.0, pulley_travel_rad=0.2)
    law = _zeroed(arm, control)
    assert law.pulley_zero_rad is not None
    previous = np.array(law.last_command_rad)
    for _ in range(400):
        output = _track(law, law.reachable_tip_angle_rad[1], (2.0, 2.0))
        command = np.array(output.pulley_command_rad)
        assert np.all(np.abs(command - previous) <= 1.0 * 0.002 + 1e-12)
        assert np.all(np.abs(command - law.pulley_zero_rad) <= 0.2 + 1e-12)
        previous = command


def test_target_is_clamped_to_the_reachable_range(arm: ArmConfig) -> None:
    law = _zeroed(arm)
    low, high = law.reachable_tip_angle_rad
    assert high < 9 * arm.joint_stop_rad + 1e-9 and low > -9 * arm.joint_stop_rad - 1e-9
    output = _track(law, 10.0, (2.0, 2.0))
    assert output.target_tip_angle_rad == high


def test_tip_estimate_from_wire_lengths_sees_through_the_statics(arm: ArmConfig) -> None:
    rng = np.random.default_rng(5)
    for _ in range(5):
        theta = rng.uniform(-0.2, 0.24, 9)
        tension = rng.uniform(1.0, 6.0, 2)
        reel_in = pulley_reel_in_m(wire_length_change_m(theta, arm), tension, arm)
        near = theta + rng.normal(0.0, 0.02, 9)  # the model's shape is only close
        estimate = tip_angle_from_wires(reel_in, tension, near, arm)
        assert estimate == pytest.approx(float(np.sum(theta)), abs=0.01)


def test_dt_must_be_a_positive_period(arm: ArmConfig) -> None:
    law = TensionController(arm, CONTROL)
    with pytest.raises(ValueError, match="dt"):
        law.update(ControlInput(Mode.HOLD, 0.0, (2.0, 2.0), True, (0.0, 0.0)), math.nan)


# -- telemetry ----------------------------------------------------------------------------------
def test_telemetry_round_trips_and_counts_every_record(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    record: tuple[float | int | str, ...] = (0.5, 1e-5, 2e-4, "RUN", 0,
                                             *([1.25] * (len(COLUMNS) - 5)))
    with TelemetryWriter(path, queue_size=1, batch_size=10) as writer:
        for _ in range(5000):
            writer.record(record)
    assert writer.written + writer.dropped == 5000
    assert writer.written % 10 == 0 or writer.written == 5000  # whole batches only
    data = read_telemetry(path)
    assert len(data["time_s"]) == writer.written
    assert data["state"][0] == float(State.RUN) and data["pulley_command1_rad"][0] == 1.25


# -- watchdog -----------------------------------------------------------------------------------
def _snapshot(**changes: object) -> DeviceSnapshot:
    fresh = HealthState.FRESH
    base = DeviceSnapshot(load_cell_health=(fresh, fresh), drive_health=(fresh, fresh),
                          tension_n=(2.0, 2.0), bus_off=False, jog_fresh=True,
                          jog_deadman=False,
                          drive_states=(DriveState.ENABLED, DriveState.ENABLED))
    return dataclasses.replace(base, **changes)  # type: ignore[arg-type]


def test_watchdog_reasons_in_order_of_severity() -> None:
    watchdog = Watchdog(CONTROL)
    stale, faulted = HealthState.STALE, HealthState.FAULTED
    assert watchdog.check(_snapshot(), tracking=True) is FaultReason.NONE
    assert watchdog.check(_snapshot(tension_n=(CONTROL.over_tension_fault_n + 0.01, 2.0)),
                          tracking=True) is FaultReason.OVER_TENSION
    assert watchdog.check(_snapshot(drive_health=(faulted, stale)), True) is FaultReason.DRIVE_FAULT
    assert watchdog.check(_snapshot(load_cell_health=(stale, stale)), True) is \
        FaultReason.LOADCELL_STALE
    assert watchdog.check(_snapshot(bus_off=True, drive_health=(faulted, faulted)), True) is \
        FaultReason.BUS_OFF
    assert watchdog.check(_snapshot(), True, overrun_streak=CONTROL.overrun_fault_streak) is \
        FaultReason.OVERRUN_STREAK
    disabled = _snapshot(drive_states=(DriveState.ENABLED, DriveState.DISABLED))
    assert watchdog.check(disabled, True, drives_enabled=False) is FaultReason.NONE
    assert watchdog.check(disabled, True, drives_enabled=True) is FaultReason.DRIVE_FAULT


def test_slack_needs_a_persistent_low_tension_while_tracking() -> None:
    watchdog = Watchdog(CONTROL)
    low = _snapshot(tension_n=(2.0, 0.1))
    assert all(watchdog.check(low, tracking=False) is FaultReason.NONE for _ in range(50))
    reasons = [watchdog.check(low, tracking=True) for _ in range(10)]
    assert reasons[:-1] == [FaultReason.NONE] * 9 and reasons[-1] is FaultReason.SLACK_WIRE


def test_released_deadman_is_no_fault_but_a_lost_stream_is() -> None:
    watchdog = Watchdog(CONTROL)
    jogging = _snapshot(jog_fresh=True, jog_deadman=True)
    assert watchdog.check(jogging, True) is FaultReason.NONE
    assert watchdog.check(_snapshot(jog_fresh=True, jog_deadman=False), True) is FaultReason.NONE
    assert watchdog.check(_snapshot(jog_fresh=False), True) is FaultReason.NONE  # not jogging
    assert watchdog.check(jogging, True) is FaultReason.NONE
    assert watchdog.check(_snapshot(jog_fresh=False), True) is FaultReason.JOG_LOST


def test_telemetry_on_an_unwritable_path_fails_at_start(tmp_path: Path) -> None:
    with pytest.raises(OSError):
        TelemetryWriter(tmp_path)  # a directory


def test_timing_sample_windows_are_bounded() -> None:
    from firmware_host.core.timing import SAMPLE_WINDOW, CycleTiming

    timing = CycleTiming(0.001)
    timing.lateness_s.extend([0.0] * (SAMPLE_WINDOW + 10))
    assert len(timing.lateness_s) == SAMPLE_WINDOW


def test_tension_far_from_its_setpoint_faults_after_50_ms_of_tracking() -> None:
    watchdog = Watchdog(CONTROL)
    off = _snapshot(tension_n=(2.0, 2.0 + CONTROL.tension_error_fault_n + 0.1))
    asked = (2.0, 2.0)
    assert all(watchdog.check(off, tracking=False, desired_tension_n=asked) is FaultReason.NONE
               for _ in range(50))
    reasons = [watchdog.check(off, tracking=True, desired_tension_n=asked) for _ in range(25)]
    assert reasons[-2] is FaultReason.NONE and reasons[-1] is FaultReason.TENSION_TRACKING


def test_a_pulley_behind_its_command_is_a_following_error() -> None:
    watchdog = Watchdog(CONTROL)
    behind = _snapshot(pulley_angle_rad=(0.0, 0.0))
    command = (0.0, CONTROL.following_error_limit_rad + 0.01)
    reasons = [watchdog.check(behind, tracking=True, drives_enabled=True, commanded_rad=command)
               for _ in range(10)]
    assert reasons[-2] is FaultReason.NONE and reasons[-1] is FaultReason.FOLLOWING_ERROR
    assert watchdog.check(behind, tracking=True, drives_enabled=False,
                          commanded_rad=command) is FaultReason.NONE


def test_a_telemetry_row_names_each_value_of_its_report() -> None:
    """Every value of a cycle lands in the column that names it (distinct numbers each)."""
    output = ControlOutput(pulley_command_rad=(1.0, 2.0), pulley_velocity_rad_s=(0.0, 0.0),
                           desired_tension_n=(3.0, 4.0), feedforward_rad=(5.0, 6.0),
                           correction_rad=(7.0, 8.0), target_tip_angle_rad=9.0,
                           model_tip_angle_rad=10.0, reachable=True, rate_limited=False,
                           estimated_tip_angle_rad=11.0)
    report = CycleReport(12.0, State.RUN, FaultReason.NONE, output, (13.0, 14.0), (15.0, 16.0))
    row = telemetry_record(report, 17.0, 18.0, 19.0, 20)
    assert isinstance(row, TelemetryRow) and row._fields == COLUMNS
    assert (row.time_s, row.lateness_s, row.compute_s, row.state, row.fault_code) == (
        12.0, 17.0, 18.0, "RUN", 0)
    assert (row.target_tip_angle_rad, row.model_tip_angle_rad, row.truth_tip_angle_rad,
            row.estimated_tip_angle_rad) == (9.0, 10.0, 19.0, 11.0)
    assert (row.desired_tension1_n, row.desired_tension2_n, row.measured_tension1_n,
            row.measured_tension2_n) == (3.0, 4.0, 13.0, 14.0)
    assert (row.pulley_command1_rad, row.pulley_command2_rad, row.pulley_position1_rad,
            row.pulley_position2_rad) == (1.0, 2.0, 15.0, 16.0)
    assert (row.feedforward1_rad, row.feedforward2_rad, row.correction1_rad,
            row.correction2_rad, row.missed_deadlines) == (5.0, 6.0, 7.0, 8.0, 20)


def test_every_state_has_one_policy_row_and_the_rows_say_what_each_state_does() -> None:
    assert set(STATE_POLICY) == set(State)

    def states(flag: str) -> set[State]:
        return {state for state, policy in STATE_POLICY.items() if getattr(policy, flag)}

    active = {State.PRETENSION, State.READY, State.RUN}
    assert states("supervised") == active and states("drives_enabled") == active
    assert states("tracking") == {State.READY, State.RUN}
    assert states("safe") == {State.FAULT, State.ESTOP} and states("may_return") == {State.FAULT}
    assert states("holds_zero") == {State.FAULT}
    assert states("follows_targets") == states("runs_experiment") == {State.RUN}
    modes = {state: policy.mode for state, policy in STATE_POLICY.items()}
    assert modes == {State.STARTUP: None, State.WAIT_DEVICES: None,
                     State.PRETENSION: Mode.PRETENSION, State.READY: Mode.TRACK,
                     State.RUN: Mode.TRACK, State.FAULT: Mode.HOLD, State.ESTOP: Mode.HOLD}
    assert SafeAction(CONTROL.safe_action) is SafeAction.PRETENSION  # the shipped config
