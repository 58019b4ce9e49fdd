"""Executive behaviour a mutation run found untested: the overrun streak reaching the watchdog
through `run_loop`, `safe_action: hold`, and the state table (an e-stop in FAULT keeps the
reason). No physics and no wall clock: a scripted device bus (`tests/fake_devices.py`) and a
fake clock, so each test runs a few hundred cycles in well under a second.
"""

from __future__ import annotations

import dataclasses
import threading

import pytest

from controller.control_config import ControlConfig
from drivers.wirearm_codec import (
    DriveControl,
    Target,
    encode_target,
)
from firmware_host.core.executive import (
    CycleReport,
    Executive,
)
from firmware_host.core.realtime_loop import (
    run_loop,
)
from firmware_host.core.state_machine import (
    TRANSITIONS,
    Event,
    FaultReason,
    State,
    StateMachine,
)
from tests.fake_devices import DeviceBus, FakeClock, make_executive, step
from tests.loop_support import ARM, BUS, CONTROL, IDS

PERIOD_S = CONTROL.period_s
STREAK = CONTROL.overrun_fault_streak


def _run_with_slow_cycles(executive: Executive, bus: DeviceBus, slow: list[bool],
                          seconds: float) -> tuple[list[CycleReport], int]:
    """run_loop on a fake clock; the n-th cycle in RUN costs 1.5 periods where slow[n] is
    True. Stops at the first FAULT. Returns the reports and the cycle index of RUN's start."""
    clock = FakeClock()
    stop = threading.Event()
    reports: list[CycleReport] = []
    first_run: list[int] = []

    def on_cycle(report: CycleReport) -> None:
        reports.append(report)
        if report.state is State.RUN and not first_run:
            first_run.append(len(reports) - 1)
        if first_run:
            index = len(reports) - 1 - first_run[0]
            if index < len(slow) and slow[index]:
                clock.spend(1.5 * PERIOD_S)  # overruns this cycle's period
        if report.state is State.FAULT:
            stop.set()

    timing = run_loop(executive, clock, PERIOD_S, duration_s=seconds, stop=stop,
                      on_cycle=on_cycle, before_cycle=bus.emit)
    bus.shutdown()
    assert executive.missed_deadlines == timing.missed_deadlines  # fed to the executive too
    assert first_run, "the executive never reached RUN on the fake devices"
    return reports, first_run[0]


def test_run_loop_feeds_the_overrun_streak_and_the_watchdog_faults_after_the_streak() -> None:
    executive, bus = make_executive(ARM, CONTROL, BUS)
    reports, run_start = _run_with_slow_cycles(executive, bus, [False] * 20 + [True] * 100,
                                               seconds=2.0)
    first_slow = run_start + 20
    assert executive.machine.fault_reason is FaultReason.OVERRUN_STREAK
    fault_index = next(i for i, r in enumerate(reports) if r.state is State.FAULT)
    # The cycle after the n-th slow one sees a streak of n: the STREAK-th slow cycle's
    # successor is the first to fault.
    assert fault_index - first_slow == STREAK
    assert all(r.state is State.RUN for r in reports[run_start:fault_index])
    assert executive.missed_deadlines == STREAK  # each 1.5-period cycle skips one deadline


def test_a_streak_broken_by_one_cycle_on_time_does_not_fault() -> None:
    executive, bus = make_executive(ARM, CONTROL, BUS)
    pattern = ([True] * (STREAK - 1) + [False]) * 3
    reports, _ = _run_with_slow_cycles(executive, bus, pattern, seconds=0.6)
    assert executive.machine.fault_reason is FaultReason.NONE
    assert reports[-1].state is State.RUN
    assert executive.missed_deadlines == 3 * (STREAK - 1)


def test_run_loop_runs_exactly_the_cycles_of_its_duration_on_their_deadlines() -> None:
    executive, bus = make_executive(ARM, CONTROL, BUS)
    times: list[float] = []
    timing = run_loop(executive, FakeClock(), PERIOD_S, duration_s=0.1, before_cycle=bus.emit,
                      on_cycle=lambda report: times.append(report.time_s))
    bus.shutdown()
    assert len(times) == timing.cycles == 50  # `wirearm run --json` reports timing.cycles
    assert times == pytest.approx([PERIOD_S * (k + 1) for k in range(50)], abs=1e-12)
    assert timing.missed_deadlines == 0 and executive.overrun_streak == 0


# -- safe_action ------------------------------------------------------------------------------
def _fault_after_a_move(safe_action: str) -> tuple[tuple[float, float], list[CycleReport],
                                                   DeviceBus, tuple[float, float]]:
    """Reach RUN on the fake devices, move the tip target, then a returnable fault (an
    overrun streak, devices healthy). Returns the last command before the fault, the FAULT
    cycles' reports, the bus, and the pulley zero."""
    control: ControlConfig = dataclasses.replace(CONTROL, safe_action=safe_action)
    executive, bus = make_executive(ARM, control, BUS)
    executive.startup(0.0)
    now = 0.0
    while executive.machine.state is not State.RUN:
        now += PERIOD_S
        step(executive, bus, now, PERIOD_S)
        assert now < 1.0, "no RUN on the fake devices"
    goal = executive.controller.reference_tip_angle_rad + 0.3
    bus.queue(encode_target(IDS.target, Target(goal, 0)))
    for _ in range(500):  # 1 s: the target slews there at 0.5 rad/s
        now += PERIOD_S
        before = step(executive, bus, now, PERIOD_S)
    assert before.state is State.RUN and before.output is not None
    faulted = []
    for _ in range(250):
        now += PERIOD_S
        # The streak run_loop would give each cycle of an overrunning loop.
        faulted.append(step(executive, bus, now, PERIOD_S,
                            overrun_streak=control.overrun_fault_streak))
    bus.shutdown()
    zero = executive.controller.pulley_zero_rad
    assert zero is not None
    return before.output.pulley_command_rad, faulted, bus, (float(zero[0]), float(zero[1]))


def _commands(reports: list[CycleReport]) -> list[tuple[float, float]]:
    return [r.output.pulley_command_rad for r in reports if r.output is not None]


def test_safe_action_hold_keeps_the_pulleys_where_the_fault_found_them() -> None:
    last, faulted, bus, zero = _fault_after_a_move("hold")
    assert all(r.state is State.FAULT and r.fault is FaultReason.OVERRUN_STREAK
               for r in faulted)
    commands = _commands(faulted)
    assert len(commands) == len(faulted)
    assert all(command == last for command in commands)  # not one step toward the zero
    assert abs(last[0] - zero[0]) > 50 * CONTROL.safe_slew_rad_s * PERIOD_S  # far from it
    assert bus.control == [DriveControl.ENABLE, DriveControl.ENABLE]  # held, not dropped


def test_safe_action_pretension_moves_back_to_the_zero_after_the_same_fault() -> None:
    """The counterpart of the hold test: the scenario is a returnable fault, so what the hold
    test sees is the setting, not a fault that always holds."""
    last, faulted, _, zero = _fault_after_a_move("pretension")
    commands = _commands(faulted)
    assert abs(commands[-1][0] - zero[0]) < abs(last[0] - zero[0]) - 0.05
    assert abs(commands[-1][1] - zero[1]) <= abs(last[1] - zero[1])


# -- the state table --------------------------------------------------------------------------
_ACTIVE = (State.WAIT_DEVICES, State.PRETENSION, State.READY, State.RUN)
EXPECTED_TABLE = {
    (State.STARTUP, Event.START): State.WAIT_DEVICES,
    (State.STARTUP, Event.FAULT): State.FAULT,
    (State.STARTUP, Event.ESTOP): State.ESTOP,
    (State.WAIT_DEVICES, Event.DEVICES_READY): State.PRETENSION,
    (State.PRETENSION, Event.PRETENSIONED): State.READY,
    (State.READY, Event.RUN): State.RUN,
    (State.RUN, Event.STOP): State.READY,
    (State.FAULT, Event.RESET): State.WAIT_DEVICES,
    (State.FAULT, Event.ESTOP): State.ESTOP,
    (State.ESTOP, Event.RESET): State.WAIT_DEVICES,
    **{(state, Event.FAULT): State.FAULT for state in _ACTIVE},
    **{(state, Event.ESTOP): State.ESTOP for state in _ACTIVE},
}


def test_the_transition_table_is_exactly_the_documented_one() -> None:
    assert TRANSITIONS == EXPECTED_TABLE


def _machine_in(state: State) -> StateMachine:
    machine = StateMachine()
    path = {State.STARTUP: [], State.WAIT_DEVICES: [Event.START],
            State.RUN: [Event.START, Event.DEVICES_READY, Event.PRETENSIONED, Event.RUN]}
    for event in path[state]:
        assert machine.fire(event, 0.0)
    return machine


@pytest.mark.parametrize("reason", [FaultReason.LOADCELL_STALE, FaultReason.JOG_LOST,
                                    FaultReason.CONTROL_ERROR], ids=lambda r: r.name)
def test_an_estop_in_fault_changes_the_state_but_keeps_the_reason(reason: FaultReason) -> None:
    machine = _machine_in(State.RUN)
    assert machine.fire(Event.FAULT, 1.0, reason)
    assert machine.fire(Event.ESTOP, 1.5)
    assert machine.state is State.ESTOP and machine.fault_reason is reason
    assert machine.history[-1].reason is reason and machine.entered_s == 1.5
    assert not machine.fire(Event.FAULT, 1.6, FaultReason.BUS_OFF)  # ESTOP has no FAULT exit
    assert machine.fault_reason is reason
    assert machine.fire(Event.RESET, 2.0)
    after: tuple[State, FaultReason] = (machine.state, machine.fault_reason)
    assert after == (State.WAIT_DEVICES, FaultReason.NONE)


@pytest.mark.parametrize("state", [State.STARTUP, State.WAIT_DEVICES, State.RUN],
                         ids=lambda s: s.name)
def test_an_estop_outside_fault_is_its_own_reason(state: State) -> None:
    machine = _machine_in(state)
    assert machine.fire(Event.ESTOP, 1.0)
    assert machine.state is State.ESTOP and machine.fault_reason is FaultReason.ESTOP
    assert not machine.fire(Event.ESTOP, 1.1)  # pressed again: no transition
    assert machine.fault_reason is FaultReason.ESTOP


def test_a_last_cycle_that_overruns_past_the_end_counts_no_cycle_it_did_not_run() -> None:
    """`wirearm run --json` says `cycles` and the telemetry has one row per cycle: an overrun
    that skips past the end must not count the deadline it skipped to (seen on a loaded host:
    1216 cycles, 1215 rows, 0 dropped)."""
    executive, bus = make_executive(ARM, CONTROL, BUS)
    clock = FakeClock()
    reports: list[CycleReport] = []

    def on_cycle(report: CycleReport) -> None:
        reports.append(report)
        if len(reports) == 48:
            clock.spend(3.5 * PERIOD_S)  # the 48th of 50 cycles runs past the end

    timing = run_loop(executive, clock, PERIOD_S, duration_s=0.1, before_cycle=bus.emit,
                      on_cycle=on_cycle)
    bus.shutdown()
    assert len(reports) == timing.cycles == 48
    assert timing.missed_deadlines == 3  # the deadlines at 98 and 100 ms, and 102 ms
