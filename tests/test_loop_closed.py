"""The closed loop in lock-step: executive + simulated plant + pendant on one simulated clock.

Deterministic (seeded plant noise, no wall clock). Bounds quoted here are the ones documented in
docs/controller.md.
"""

from __future__ import annotations

import dataclasses
import math

import can
import numpy as np
import pytest

from controller.config import ConfigError
from drivers import DriveReading, WirearmDrive
from drivers.wirearm_codec import (
    ControllerCommand,
    ControllerCommandKind,
    DriveControl,
    DriveState,
    EStop,
    decode_drive_command,
    encode_controller_command,
    encode_estop,
)
from firmware_host.apps.lockstep_loop import LockstepLoop
from firmware_host.core.state_machine import FaultReason, State
from tests.loop_support import (
    ARM,
    BUS,
    CONTROL,
    IDS,
    PERIOD_S,
    SIM,
    STARTED_S,
    StartedLoops,
    Trace,
    make_loop,
    no_weight,
    run,
)

MOVE_SCRIPT = ("wait 2.5; jog 0.3 for 1.5; wait 0.5; jog -0.3 for 1.5; wait 0.5; "
               "target 20deg; wait 1")


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values**2)))


def _tracking_errors(trace: Trace) -> tuple[np.ndarray, np.ndarray]:
    running = [(r, t) for r, t in zip(trace.reports, trace.truths, strict=True)
               if r.state is State.RUN]
    tension = np.array([[d - (np.nan if m is None else m)
                         for d, m in zip(r.output.desired_tension_n, r.tension_n, strict=True)]
                        for r, _ in running if r.output is not None])
    tip = np.array([r.output.target_tip_angle_rad - t.tip.angle_rad
                    for r, t in running if r.output is not None])
    return tension, tip


@dataclasses.dataclass
class DefaultRun:
    """The default scenario: start-up to RUN, then an e-stop press, release and RESET."""

    startup: Trace             # the first 3 s: start-up to RUN
    entered: list[State]       # the states entered in those 3 s
    stopped: Trace             # 0.5 s from the e-stop press
    controls: set[DriveControl]  # drive commands of the first 0.2 s after the press
    state_at_0_2_s: State
    still: Trace               # 0.5 s after the release (no RESET yet)
    after: Trace               # 4 s after the RESET


@pytest.fixture(scope="module")
def default_run(started_loops: StartedLoops) -> DefaultRun:
    """One run for the start-up and e-stop tests (the e-stop comes at 3 s, in RUN)."""
    loop, startup = started_loops.fork()
    with loop:
        run(loop, 3.0 - STARTED_S, startup)
        entered = [t.target for t in loop.executive.machine.history]
        listener = loop.open_listener()
        try:
            loop.send_operator(encode_estop(IDS.estop, EStop(True, 9, 0)))
            stopped = run(loop, 0.2)
            controls = set()
            while (msg := listener.recv(timeout=0.0)) is not None:
                if msg.arbitration_id in IDS.drive_command:
                    controls.add(decode_drive_command(msg).control)
        finally:
            listener.shutdown()
        state = loop.executive.machine.state
        run(loop, 0.3, stopped)
        still = Trace()
        for k in range(3):  # a maintained release: 3 advancing frames over 40 ms
            loop.send_operator(encode_estop(IDS.estop, EStop(False, 9, 1 + k)))
            run(loop, 0.02, still)
        run(loop, 0.44, still)
        loop.send_operator(encode_controller_command(
            IDS.command, ControllerCommand(ControllerCommandKind.RESET, 0)))
        after = run(loop, 4.0)
    return DefaultRun(startup, entered, stopped, controls, state, still, after)


@pytest.mark.slow
def test_start_up_reaches_run_at_the_pretension(default_run: DefaultRun) -> None:
    trace, entered = default_run.startup, default_run.entered
    assert entered == [State.WAIT_DEVICES, State.PRETENSION, State.READY, State.RUN]
    last = trace.reports[-1]
    assert last.state is State.RUN and last.output is not None
    measured = [t for t in last.tension_n if t is not None]
    # The arm feels the pretension; the cells, before the routing friction, read it up to the
    # capstan ratio away (friction compensation asks them for T_arm / r).
    capstan = math.exp(CONTROL.routing_friction_coefficient * CONTROL.routing_wrap_angle_rad)
    assert len(measured) == 2
    assert min(measured) == pytest.approx(2.0, abs=0.1 + 2.0 * (capstan - 1.0))
    assert np.allclose(measured, last.output.desired_tension_n, atol=0.1)
    assert (State.RUN.value, 0) in trace.heartbeats


@pytest.mark.slow
def test_tension_step_settles_without_large_overshoot() -> None:
    # The tension loop alone: no outer loop and no load observer moving its setpoint.
    control = dataclasses.replace(CONTROL, tip_feedback_enabled=False,
                                  load_observer_enabled=False)
    with make_loop(control=control, sim=no_weight()) as loop:
        before = run(loop, 2.5)
        assert loop.executive.machine.state is State.RUN
        loop.executive.targets.reset(loop.executive.targets.target_rad + 0.3)
        after = run(loop, 1.5)
    start = before.reports[-1].tension_n[0]
    desired = np.array([r.output.desired_tension_n[0] for r in after.reports if r.output])
    measured = np.array([r.tension_n[0] for r in after.reports], dtype=float)
    smooth = np.convolve(measured, np.ones(5) / 5, mode="valid")  # 10 ms: load-cell noise
    final = desired[-1]
    step = final - start
    assert step > 0.5 and np.ptp(desired[5:]) < 1e-3   # one clean step of T1
    overshoot = (smooth.max() - final) / step
    outside = np.nonzero(np.abs(smooth - final) > 0.1 * step)[0]
    settle_s = (outside[-1] + 1) * PERIOD_S if outside.size else 0.0
    assert overshoot < 0.15, overshoot
    assert settle_s < 0.5, settle_s


FEEDBACK_CONTROL = dataclasses.replace(CONTROL, feedback_enabled=True)


@pytest.fixture(scope="module")
def move_script_run() -> Trace:
    """The move script with feedback on, no weight: 8.5 s of plant time (the slowest run of
    the suite), shared by the two tests that read it (feedback is on in the shipped control
    config, so this is also the shipped law's run)."""
    assert FEEDBACK_CONTROL == CONTROL
    with make_loop(control=FEEDBACK_CONTROL, sim=no_weight(), script=MOVE_SCRIPT) as loop:
        return run(loop, 8.5)


@pytest.mark.slow
def test_feedback_cuts_the_tension_error_five_fold_and_tracks_the_tip(
        move_script_run: Trace) -> None:
    errors = {}
    for feedback in (False, True):
        if feedback:
            trace = move_script_run
        else:
            control = dataclasses.replace(CONTROL, feedback_enabled=False)
            with make_loop(control=control, sim=no_weight(), script=MOVE_SCRIPT) as loop:
                trace = run(loop, 8.5)
        tension, tip = _tracking_errors(trace)
        errors[feedback] = (_rms(tension), _rms(tip), float(np.max(np.abs(tip))),
                            trace.reports[-1].state)
    assert errors[True][3] is State.RUN
    assert errors[False][0] >= 5.0 * errors[True][0], errors
    # The tip is not measured: its error against the plant's truth is bounded, not zero.
    assert errors[True][1] < 0.15 and errors[True][2] < 0.3, errors


def _estimate_errors(trace: Trace) -> np.ndarray:
    """Wire-kinematic tip estimate minus the plant's truth, RUN cycles, rad."""
    return np.array([r.output.estimated_tip_angle_rad - t.tip.angle_rad
                     for r, t in zip(trace.reports, trace.truths, strict=True)
                     if r.state is State.RUN and r.output is not None])


# The original law: the zero pose at the model's frictionless equilibrium, the slow tip loop.
ORIGINAL = dataclasses.replace(CONTROL, friction_compensation_enabled=False,
                               load_observer_enabled=False,
                               tension_gain_schedule_enabled=False,
                               presliding_gain_enabled=False, slack_take_up_rad_s=0.0)


@pytest.mark.slow
def test_a_measured_zero_pose_removes_the_tip_estimate_bias(move_script_run: Trace) -> None:
    """The pulley zero is taken where the rig's arm hangs at the pretension (held there by
    friction), not where the model's equilibrium is; measuring that tip angle once removes
    the estimate's bias, and with it most of the tip error. The shipped law's zero pose from
    the friction it estimates gets most of the way without the measurement."""
    with make_loop(control=ORIGINAL, sim=no_weight(), script=MOVE_SCRIPT) as loop:
        default = run(loop, 8.5)
    zero_index = next(i for i, r in enumerate(default.reports)
                      if r.state in (State.READY, State.RUN))
    measured_rad = default.truths[zero_index].tip.angle_rad  # what a camera would have read
    calibrated_control = dataclasses.replace(ORIGINAL, zero_pose_tip_angle_rad=measured_rad)
    with make_loop(control=calibrated_control, sim=no_weight(), script=MOVE_SCRIPT) as loop:
        calibrated = run(loop, 8.5)
    assert calibrated.reports[-1].state is State.RUN
    bias, calibrated_bias = np.mean(_estimate_errors(default)), np.mean(
        _estimate_errors(calibrated))
    assert abs(bias) > 0.05 and abs(calibrated_bias) < 0.02, (bias, calibrated_bias)
    tip_rms = _rms(_tracking_errors(default)[1]), _rms(_tracking_errors(calibrated)[1])
    assert tip_rms[1] < 0.8 * tip_rms[0], tip_rms
    shipped = move_script_run  # the shipped control config on the same script
    assert abs(np.mean(_estimate_errors(shipped))) < 0.3 * abs(bias)


@pytest.mark.slow
def test_jog_moves_the_target_at_the_clamped_rate_and_stops_on_release() -> None:
    with make_loop(script="wait 2.5; jog 1.5 for 1.0; wait 1.0") as loop:
        trace = run(loop, 4.5)
    # RUN cycles only: at the zero the target is reset to the zero pose, which the law now
    # takes from the statics at the tensions the arm feels (a jump, not a jog).
    targets = np.array([r.output.target_tip_angle_rad if r.output and r.state is State.RUN
                        else np.nan for r in trace.reports])
    rates = np.diff(targets) / PERIOD_S
    assert np.nanmax(rates) == pytest.approx(CONTROL.jog_max_rate_rad_s, rel=1e-6)
    # Released at 3.5 s (plus the 2.5 s of the script's start offset is the same clock).
    released = round(3.52 / PERIOD_S)
    moving = np.nonzero(np.abs(rates[released:]) > 1e-9)[0]
    assert moving.size == 0 or moving[-1] * PERIOD_S <= 0.1
    assert trace.reports[-1].state is State.RUN


@pytest.mark.slow
def test_jog_at_the_reach_limit_stops_there() -> None:
    with make_loop(script="wait 2.5; jog 0.5 for 6.0") as loop:
        trace = run(loop, 8.5)
        high = loop.executive.controller.reachable_tip_angle_rad[1]
    final = trace.reports[-1].output
    assert final is not None and final.target_tip_angle_rad == pytest.approx(high)
    assert trace.reports[-1].state is State.RUN


STALE_S = BUS.timing.tension_stale_after_s
FAULTS = [
    # (fault, expected reason, detection bound in s after the fault starts)
    ("loadcell-silent@3", FaultReason.LOADCELL_STALE, STALE_S + 2 * PERIOD_S),
    ("bad-crc@3", FaultReason.LOADCELL_STALE, STALE_S + 2 * PERIOD_S),
    ("wire-break@3", FaultReason.SLACK_WIRE, 0.05),
    ("motor-fault@3", FaultReason.DRIVE_FAULT, 2 * PERIOD_S),
    ("sensor-saturation@3", FaultReason.LOADCELL_FAULT, 2 * PERIOD_S),
    ("silent-bus@3", FaultReason.DRIVE_STALE, STALE_S + 2 * PERIOD_S),
    ("drop-frames@3:fraction=1", FaultReason.DRIVE_STALE, STALE_S + 2 * PERIOD_S),
    ("delay-frames@3:delay=0.1", FaultReason.DRIVE_STALE, STALE_S + 2 * PERIOD_S),
]


@pytest.mark.slow
@pytest.mark.parametrize(("fault", "reason", "bound_s"), FAULTS)
def test_injected_fault_is_detected_in_bound_and_latched(
        started_loops: StartedLoops, fault: str, reason: FaultReason, bound_s: float) -> None:
    loop, trace = started_loops.fork(faults=[fault])
    with loop:
        run(loop, 4.0 - STARTED_S, trace)
        zero = loop.executive.controller.pulley_zero_rad
    fault_at = trace.first_time(State.FAULT)
    assert fault_at is not None
    assert trace.reports[-1].state is State.FAULT
    assert loop.executive.machine.fault_reason is reason
    assert 0.0 <= fault_at - 3.0 <= bound_s + 1e-9, fault_at - 3.0
    assert (State.FAULT.value, reason.value) in trace.heartbeats
    # Safe action after a device fault: hold. Moving one pulley while the other drive,
    # a wire or a load cell has failed would pull against what cannot follow.
    held = [r.output.pulley_command_rad for r in trace.reports
            if r.state is State.FAULT and r.output is not None]
    assert zero is not None and held and all(h == held[0] for h in held)


@pytest.mark.slow
def test_stuck_motor_is_a_drive_fault() -> None:
    sim = dataclasses.replace(SIM, drives=dataclasses.replace(SIM.drives,
                                                              following_error_limit_rad=0.02))
    with make_loop(faults=["stuck-motor@2.6"], sim=sim, script="wait 2.5; jog 0.4 for 2") as loop:
        trace = run(loop, 4.5)
    assert trace.reports[-1].state is State.FAULT
    assert loop.executive.machine.fault_reason is FaultReason.DRIVE_FAULT


@pytest.mark.slow
def test_only_an_explicit_reset_leaves_fault_and_the_arm_comes_back(
        started_loops: StartedLoops) -> None:
    loop, trace = started_loops.fork(faults=["loadcell-silent@3:duration=0.2"])
    with loop:
        run(loop, 5.0 - STARTED_S, trace)          # the load cell is back at 3.2 s
        assert trace.reports[-1].state is State.FAULT
        loop.send_operator(encode_controller_command(
            IDS.command, ControllerCommand(ControllerCommandKind.RESET, 0)))
        after = run(loop, 4.0)
    assert all(r.state is State.FAULT for r in trace.reports if r.time_s > 3.1)
    states = [r.state for r in after.reports]
    assert State.PRETENSION in states and states[-1] is State.RUN
    assert loop.executive.machine.fault_reason is FaultReason.NONE


@pytest.mark.slow
def test_estop_frame_stops_and_reset_recovers(default_run: DefaultRun) -> None:
    stopped, still, after = default_run.stopped, default_run.still, default_run.after
    assert stopped.reports[1].state is State.ESTOP
    assert all(r.state is State.ESTOP for r in still.reports)  # a release alone is no reset
    assert (State.ESTOP.value, FaultReason.ESTOP.value) in stopped.heartbeats
    assert after.reports[-1].state is State.RUN


@pytest.mark.slow
def test_a_fault_with_healthy_devices_moves_back_to_the_zero_at_the_safe_slew(
        started_loops: StartedLoops) -> None:
    from drivers.teleop_script import OperatorFrames

    frames = OperatorFrames(IDS)
    loop, _ = started_loops.fork(sim=no_weight())  # at 2.5 s
    with loop:
        for cycle in range(250):  # jog, then the pendant dies: JOG_LOST, devices healthy
            if cycle % 10 == 0:
                loop.send_operator(frames.jog(0.5, True))
            run(loop, PERIOD_S)
        trace = run(loop, 2.0)
        zero = loop.executive.controller.pulley_zero_rad
    commands = np.array([r.output.pulley_command_rad for r in trace.reports if r.output])
    assert loop.executive.machine.fault_reason is FaultReason.JOG_LOST
    assert zero is not None and np.allclose(commands[-1], zero, atol=1e-9)
    speeds = np.abs(np.diff(commands, axis=0)) / PERIOD_S
    assert speeds.max() <= CONTROL.safe_slew_rad_s + 1e-9
    tensions = [t for r in trace.reports for t in r.tension_n if t is not None]
    assert max(tensions) < CONTROL.max_tension_n


@pytest.mark.slow
@pytest.mark.parametrize("device", [1, 2])
def test_stuck_pulley_faults_before_anything_is_overloaded(started_loops: StartedLoops,
                                                           device: int) -> None:
    fault = f"stuck-motor@2.6:device={device}"
    loop, trace = started_loops.fork(faults=[fault], script="wait 2.5; jog 0.4 for 2")
    with loop:
        run(loop, 4.5 - STARTED_S, trace)
    # Whichever shows first: the pulley behind its command, the tension off its setpoint,
    # or (the lower wire's pulley stuck while the arm bends up) the lower wire going slack.
    assert loop.executive.machine.fault_reason in (
        FaultReason.FOLLOWING_ERROR, FaultReason.TENSION_TRACKING, FaultReason.SLACK_WIRE)
    fault_at = trace.first_time(State.FAULT)
    # The error grows at the pulley's commanded speed (~0.3 rad/s here) up to the 0.2 rad limit.
    assert fault_at is not None and fault_at - 2.6 < 1.0
    tensions = [t for r in trace.reports for t in r.tension_n if t is not None]
    assert max(tensions) < CONTROL.max_tension_n


@pytest.mark.slow
def test_estop_disables_the_drives(default_run: DefaultRun) -> None:
    assert default_run.state_at_0_2_s is State.ESTOP
    assert default_run.controls == {DriveControl.DISABLE}


@pytest.mark.slow
def test_jog_stream_lost_while_jogging_faults_within_100_ms(
        started_loops: StartedLoops) -> None:
    from drivers.teleop_script import OperatorFrames

    frames = OperatorFrames(IDS)
    loop, _ = started_loops.fork()  # at 2.5 s
    with loop:
        trace = Trace()
        for cycle in range(250):  # jog frames every 20 ms for 0.5 s, then the pendant dies
            if cycle % 10 == 0:
                loop.send_operator(frames.jog(0.3, True))
            run(loop, PERIOD_S, trace)
        last_frame_s = trace.reports[240].time_s
        run(loop, 0.5, trace)
    fault_at = trace.first_time(State.FAULT)
    assert fault_at is not None and fault_at - last_frame_s <= 0.1
    assert loop.executive.machine.fault_reason is FaultReason.JOG_LOST
    targets = [r.output.target_tip_angle_rad for r in trace.reports
               if r.output is not None and r.time_s >= last_frame_s + 0.1]
    assert max(targets) - min(targets) == 0.0   # the target stopped


@pytest.mark.slow
def test_an_exception_in_the_cycle_faults_and_the_loop_keeps_running() -> None:
    from drivers import make_drives

    class FailingDrive(WirearmDrive):
        calls = 0

        def command_frames(self, position_rad: float, velocity_rad_s: float, enable: bool,
                           now: float) -> list[can.Message]:
            FailingDrive.calls += 1
            if FailingDrive.calls == 1500:
                raise RuntimeError("injected driver bug")
            return super().command_frames(position_rad, velocity_rad_s, enable, now)

    drives = make_drives(BUS)
    failing = FailingDrive.from_config(BUS, 0)
    with make_loop(drives=[failing, drives[1]]) as loop:
        trace = run(loop, 4.0)
    assert loop.executive.machine.fault_reason is FaultReason.CONTROL_ERROR
    assert trace.reports[-1].state is State.FAULT
    assert len(trace.reports) == round(4.0 / PERIOD_S)  # every cycle ran
    assert trace.heartbeats[-1] == (State.FAULT.value, FaultReason.CONTROL_ERROR.value)


@pytest.mark.slow
def test_devices_that_never_answer_time_out() -> None:
    control = dataclasses.replace(CONTROL, device_wait_timeout_s=0.5)
    with make_loop(control=control, faults=["silent-bus@0"]) as loop:
        trace = run(loop, 1.0)
    assert loop.executive.machine.fault_reason is FaultReason.DEVICE_TIMEOUT
    fault_at = trace.first_time(State.FAULT)
    assert fault_at is not None and fault_at <= 0.5 + 2 * PERIOD_S


@pytest.mark.slow
def test_pretension_that_cannot_finish_times_out() -> None:
    control = dataclasses.replace(CONTROL, pretension_timeout_s=1.5)
    with make_loop(control=control, faults=["wire-break@0:device=2"]) as loop:
        run(loop, 2.0)
    assert loop.executive.machine.fault_reason is FaultReason.PRETENSION_TIMEOUT


def _slow_enabling_drives(delay_s: float) -> list[WirearmDrive]:
    """Drives whose status reads DISABLED for `delay_s` after their first enable command
    (a servo waiting for its holding brake to release)."""

    class SlowEnable(WirearmDrive):
        first_enable_s: float | None = None

        def command_frames(self, position_rad: float, velocity_rad_s: float, enable: bool,
                           now: float) -> list[can.Message]:
            if enable and self.first_enable_s is None:
                self.first_enable_s = now
            return super().command_frames(position_rad, velocity_rad_s, enable, now)

        def status(self) -> DriveReading | None:
            reading = super().status()
            if reading is None or self.first_enable_s is None:
                return reading
            if reading.received_s - self.first_enable_s < delay_s:
                return dataclasses.replace(reading, state=DriveState.DISABLED)
            return reading

    return [SlowEnable.from_config(BUS, index) for index in range(2)]


@pytest.mark.slow
@pytest.mark.parametrize(("grace_s", "faults"), [(0.3, False), (0.1, True)])
def test_drive_enable_grace_counts_from_the_first_enable(grace_s: float, faults: bool) -> None:
    control = dataclasses.replace(CONTROL, drive_enable_grace_s=grace_s)
    with make_loop(control=control, drives=_slow_enabling_drives(0.2)) as loop:
        run(loop, 1.0)
    reason = loop.executive.machine.fault_reason
    assert (reason is FaultReason.DRIVE_FAULT) if faults else (reason is FaultReason.NONE)


def test_freshness_window_shorter_than_two_periods_is_a_config_error() -> None:
    timing = dataclasses.replace(BUS.timing, tension_stale_after_s=0.003)
    bus = dataclasses.replace(BUS, timing=timing)
    with pytest.raises(ConfigError, match=r"timing.tension_stale_after_s.*two loop periods"):
        LockstepLoop(ARM, CONTROL, bus, SIM)


def test_an_executive_with_other_than_two_drives_is_refused() -> None:
    one = [WirearmDrive.from_config(BUS, 0)]
    with pytest.raises(ValueError, match="the executive needs 2 drives, got 1"):
        LockstepLoop(ARM, CONTROL, BUS, SIM, drives=one)


def _command(kind: ControllerCommandKind, counter: int) -> can.Message:
    return encode_controller_command(IDS.command, ControllerCommand(kind, counter))


@pytest.mark.slow
def test_stop_holds_ready_even_with_auto_run(started_loops: StartedLoops) -> None:
    loop, _ = started_loops.fork()  # at 2.5 s
    with loop:
        loop.send_operator(_command(ControllerCommandKind.STOP, 0))
        stopped = run(loop, 1.0)
        loop.send_operator(_command(ControllerCommandKind.RUN, 1))
        again = run(loop, 0.1)
    assert all(r.state is State.READY for r in stopped.reports[1:])
    assert again.reports[-1].state is State.RUN


@pytest.mark.slow
def test_a_target_sent_while_faulted_does_not_run_after_reset(
        started_loops: StartedLoops) -> None:
    from drivers.teleop_script import OperatorFrames

    loop, _ = started_loops.fork(faults=["loadcell-silent@2.6:duration=0.2"])
    with loop:
        run(loop, 3.0 - STARTED_S)
        assert loop.executive.machine.state is State.FAULT
        loop.send_operator(OperatorFrames(IDS).target(0.7))
        run(loop, 0.1)
        loop.send_operator(_command(ControllerCommandKind.RESET, 0))
        trace = run(loop, 4.0)
    final = trace.reports[-1]
    assert final.state is State.RUN and final.output is not None
    assert abs(final.output.target_tip_angle_rad - 0.7) > 0.3


@pytest.mark.slow
def test_an_estop_in_the_same_drain_as_a_reset_wins(started_loops: StartedLoops) -> None:
    loop, _ = started_loops.fork(faults=["loadcell-silent@2.6:duration=0.2"])
    with loop:
        run(loop, 3.0 - STARTED_S)
        loop.send_operator(_command(ControllerCommandKind.RESET, 0))
        loop.send_operator(encode_estop(IDS.estop, EStop(True, 9, 0)))
        trace = run(loop, 0.5)
    assert all(r.state is State.ESTOP for r in trace.reports)
