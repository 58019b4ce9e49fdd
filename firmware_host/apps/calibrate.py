"""Run the identification experiments through the executive: lock-step or on a rig.

The experiments are an `ExperimentProgram` the control law runs in `Mode.EXPERIMENT` while the
state machine is in RUN: pretension, watchdogs, limits and safe actions are the executive's,
exactly as in `wirearm run`. A `CalibrationSession` watches the cycle reports: it records what
the load cells and encoders saw, asks for RUN once the arm is pretensioned and for STOP when the
program is done, and aborts on a fault, an e-stop or a time-out. An aborted session raises
`CalibrationAbortedError` after the drives got their shutdown frames; nothing is written.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from types import FrameType

import numpy as np

from controller.calibration.points import CalibrationSample, FitPoints, fit_points
from controller.config import ArmConfig
from controller.control_config import ControlConfig
from controller.experiment import ExperimentPlan, ExperimentProgram, ProgramStatus
from drivers import BusConfig
from firmware_host.apps.lockstep_loop import LockstepLoop
from firmware_host.core.executive import CycleReport, Executive
from firmware_host.core.state_machine import Event, State
from firmware_host.errors import UserError
from sim.config import SimConfig

DIFFERENTIAL_SETTLE_M = 2.0e-4  # wire travel after a turn-round left out (pre-sliding)
BLOCK_CYCLES = 10
MAX_POINTS = 250  # per experiment: the fit's cost grows with the points, its information not
SETTLE_AFTER_S = 0.1  # in READY after STOP, before the loop ends
PROTRACTOR_STD_RAD = 0.0044  # the simulated external measurement: 0.25 deg, one reading

ProgressCallback = Callable[[ProgramStatus, float, float], None]


class CalibrationAbortedError(UserError):
    """The experiments stopped early: fault, e-stop, time-out or Ctrl-C (nothing written)."""

    def __init__(self, reason: str, exit_code: int = 1) -> None:
        super().__init__(reason)
        self.reason = reason
        self.exit_code = exit_code


@dataclass
class ExperimentRun:
    """What the experiments recorded, for the fit."""

    samples: list[CalibrationSample] = field(default_factory=list)
    zero_pose_tip_angle_rad: float | None = None
    durations_s: dict[str, float] = field(default_factory=dict)
    final_state: str = "STARTUP"
    simulated_s: float = 0.0
    wall_s: float = 0.0
    measured_compliance_m_per_n: float = math.nan


def experiment_points(run: ExperimentRun, pulley_radius_m: float) -> list[FitPoints]:
    """The fit points of both experiments: the equal sweep's mean only, the differential
    sweep without the pre-sliding travel after each turn-round."""
    return [fit_points(run.samples, "equal", pulley_radius_m, BLOCK_CYCLES, common_only=True,
                       max_points=MAX_POINTS),
            fit_points(run.samples, "differential", pulley_radius_m, BLOCK_CYCLES,
                       settle_m=DIFFERENTIAL_SETTLE_M, max_points=MAX_POINTS)]


def make_program(arm: ArmConfig, control: ControlConfig, plan: ExperimentPlan,
                 ) -> ExperimentProgram:
    plan.validate(control.max_tension_n, control.min_tension_n)
    return ExperimentProgram(plan, arm.wire_compliance_m_per_n, arm.pulley_radius_m,
                             control.pulley_travel_rad)


class CalibrationSession:
    """Follows the cycle reports of one executive running `program`.

    zero_pose_reader: called once at the first RUN cycle (right after the pulley zero is taken)
    for the externally measured tip angle (rad), or None when nobody measured it.
    """

    def __init__(self, executive: Executive, program: ExperimentProgram,
                 zero_pose_reader: Callable[[], float | None] | None = None,
                 progress: ProgressCallback | None = None, timeout_s: float = 60.0) -> None:
        self.executive = executive
        self.program = program
        self.zero_pose_reader = zero_pose_reader
        self.progress = progress
        self.timeout_s = timeout_s
        self.run = ExperimentRun()
        self.finished = False
        self.abort_reason: str | None = None
        self._start_s: float | None = None
        self._stop_sent_s: float | None = None
        self._phase_start: dict[str, float] = {}
        self._wall_start = time.perf_counter()
        self._next_progress_s = 0.0

    def on_cycle(self, report: CycleReport) -> None:
        now = report.time_s
        if self._start_s is None:
            self._start_s = now
        state = report.state
        self.run.final_state = state.name
        self.run.simulated_s = now - self._start_s
        if state in (State.FAULT, State.ESTOP):
            self.abort_reason = f"{state.name}: {report.fault.name}"
            return
        status = self.program.status
        if state is State.READY and not status.done and self._stop_sent_s is None:
            self.executive.request(Event.RUN)
        elif state is State.RUN and not status.done:
            self._record(report, status)
        elif status.done and self._stop_sent_s is None:
            self.executive.request(Event.STOP)
            self._stop_sent_s = now
            self._close_phase("return", now)
            self.run.measured_compliance_m_per_n = self.program.measured_compliance_m_per_n
        if self._stop_sent_s is not None and state is State.READY and (
                now - self._stop_sent_s >= SETTLE_AFTER_S):
            self.finished = True
        if now - self._start_s > self.timeout_s and not self.finished:
            self.abort_reason = (f"time-out: the experiments did not finish within "
                                 f"{self.timeout_s:g} s (phase {status.phase})")
        self._report_progress(status, now)

    @property
    def over(self) -> bool:
        return self.finished or self.abort_reason is not None

    def _record(self, report: CycleReport, status: ProgramStatus) -> None:
        if not self.run.samples and self.zero_pose_reader is not None:
            self.run.zero_pose_tip_angle_rad = self.zero_pose_reader()
        if status.phase not in self._phase_start:
            for previous in self._phase_start:
                self._close_phase(previous, report.time_s)
            self._phase_start[status.phase] = report.time_s
        tension1, tension2 = report.tension_n
        pulley1, pulley2 = report.pulley_angle_rad
        if None in (tension1, tension2, pulley1, pulley2):
            return
        assert tension1 is not None and tension2 is not None
        assert pulley1 is not None and pulley2 is not None
        self.run.samples.append(CalibrationSample(report.time_s, status.phase, status.leg,
                                                  (tension1, tension2), (pulley1, pulley2)))

    def _close_phase(self, phase: str, now: float) -> None:
        if phase in self._phase_start and phase not in self.run.durations_s:
            self.run.durations_s[phase] = now - self._phase_start[phase]

    def _report_progress(self, status: ProgramStatus, now: float) -> None:
        if self.progress is None or now < self._next_progress_s:
            return
        self._next_progress_s = now + 0.1
        self.progress(status, now - (self._start_s or now), time.perf_counter() - self._wall_start)

    def result(self) -> ExperimentRun:
        if self.abort_reason is not None:
            raise CalibrationAbortedError(f"calibration aborted ({self.abort_reason}); the drives "
                                     "were stopped and nothing was written")
        self.run.wall_s = time.perf_counter() - self._wall_start
        return self.run


def run_lockstep(arm: ArmConfig, control: ControlConfig, bus_config: BusConfig,
                 sim_config: SimConfig, plan: ExperimentPlan, *,
                 zero_pose_rad: float | None = None, protractor: bool = True,
                 progress: ProgressCallback | None = None,
                 timeout_s: float = 60.0) -> ExperimentRun:
    """The experiments against the simulated plant on one simulated clock (deterministic).

    The zero pose is what the user typed (`zero_pose_rad`) or, with `protractor`, one reading
    of a simulated external instrument (the plant's tip angle plus 0.25 deg of seeded noise):
    the stand-in for the camera or protractor of a rig, never seen by the controller itself.
    """
    program = make_program(arm, control, plan)
    with LockstepLoop(arm, control, bus_config, sim_config, experiment=program) as loop:
        reader: Callable[[], float | None] | None = None
        if zero_pose_rad is not None:
            reader = lambda: zero_pose_rad  # noqa: E731 - the typed-in value
        elif protractor:
            rng = np.random.default_rng(sim_config.seed + 7919)
            reader = lambda: float(loop.plant.truth().tip.angle_rad  # noqa: E731
                                   + PROTRACTOR_STD_RAD * rng.standard_normal())
        session = CalibrationSession(loop.executive, program, reader, progress, timeout_s)
        try:
            while not session.over:
                report, _ = loop.step()
                session.on_cycle(report)
        except KeyboardInterrupt:
            loop.executive.shutdown(loop.cycle_index * loop.period_s)
            raise CalibrationAbortedError("interrupted (Ctrl-C): the drives were stopped and "
                                     "nothing was written", exit_code=130) from None
        loop.executive.shutdown(loop.cycle_index * loop.period_s)
        return session.result()


def zero_pose_after_startup(arm: ArmConfig, control: ControlConfig, bus_config: BusConfig,
                            sim_config: SimConfig, timeout_s: float = 20.0) -> float:
    """The simulated protractor's reading (rad) of the tip angle at the pulley zero of one
    start-up with `arm` and `control` (the calibrated configs) on the simulated plant.

    Routing friction holds the arm at the end of pretension wherever the wires' last motion
    left it, and that motion is the tension PI's, whose gain is the configured compliance: the
    calibrated one makes it run at its designed speed instead of the input config's, and on a
    high-friction routing the arm then stands up to 2 deg elsewhere (stiff-heavy-sticky,
    docs/calibration.md). A zero pose read in the experiments' start-up (input configs) is
    stale for every start-up with the configs it goes into, so it is read in one of those.
    """
    control = with_auto_run(control)  # READY once the zero is taken
    rng = np.random.default_rng(sim_config.seed + 7919)
    with LockstepLoop(arm, control, bus_config, sim_config) as loop:
        try:
            while not loop.executive.controller.zeroed:
                report, truth = loop.step()
                if report.state in (State.FAULT, State.ESTOP) or report.time_s > timeout_s:
                    raise CalibrationAbortedError(
                        f"zero-pose start-up with the calibrated configs ended in "
                        f"{report.state.name} ({report.fault.name}) at {report.time_s:.1f} s; "
                        "nothing was written")
            return float(truth.tip.angle_rad + PROTRACTOR_STD_RAD * rng.standard_normal())
        finally:
            loop.executive.shutdown(loop.cycle_index * loop.period_s)


def run_on_bus(executive: Executive, program: ExperimentProgram, period_s: float, *,
               zero_pose_rad: float | None, progress: ProgressCallback | None = None,
               timeout_s: float = 120.0) -> ExperimentRun:
    """The experiments on a real bus (a rig, or `wirearm sim` over vcan) in real time.

    Ctrl-C and SIGTERM stop at a cycle boundary; the drives get their disable frames.
    """
    from firmware_host.core.realtime_loop import run_loop
    from firmware_host.core.timing import RealClock

    session = CalibrationSession(executive, program,
                                 None if zero_pose_rad is None else (lambda: zero_pose_rad),
                                 progress, timeout_s)
    stop = threading.Event()
    interrupted: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        del frame
        interrupted.append(signum)
        stop.set()

    def on_cycle(report: CycleReport) -> None:
        session.on_cycle(report)
        if session.over:
            stop.set()

    previous = {signum: signal.signal(signum, on_signal)
                for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        run_loop(executive, RealClock(), period_s, stop=stop, on_cycle=on_cycle)
    finally:
        executive.shutdown(RealClock().now())
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    if interrupted:
        raise CalibrationAbortedError("interrupted: the drives were stopped and nothing was "
                                 "written", exit_code=130)
    return session.result()


def with_auto_run(control: ControlConfig) -> ControlConfig:
    """The session asks for RUN itself; auto_run must not matter, so it is off."""
    return dataclasses.replace(control, auto_run=False)
