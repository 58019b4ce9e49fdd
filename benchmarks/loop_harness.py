"""The two-process real-time run behind `benchmarks.bench_loop` (no table here, just runs).

- `run_bare`: the same `DeadlineSchedule` + `RealClock` as the executive's loop, doing nothing.
- `run_executive`: the plant in a forked child (`sim.realtime.run_realtime` on its end of an
  `IpcBus` pair), the `Executive` in this process through
  `firmware_host.core.realtime_loop.run_loop` with a telemetry writer, as `wirearm run` has it.
  The measured window starts once the executive has been in RUN for `SETTLE_S`; a scripted
  jog keeps the target moving all along.

The configs are the shipped ones except where this machine's stalls (the whole VM stops for
50-200 ms a few times per 10 s) would fault the loop, which would then measure FAULT cycles
instead of tracking ones: see `relaxed_configs`. Timers enter by wrapping bound methods of
this run's own objects (`SectionTimer`), never by patching modules.
"""

from __future__ import annotations

import contextlib
import cProfile
import dataclasses
import multiprocessing
import os
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import can

from controller.config import ArmConfig, load_arm_config
from controller.config.schema import load_section
from controller.control_config import ControlConfig, load_control_config
from drivers import BusConfig, load_bus_config
from drivers.config import FrameIds
from drivers.teleop_script import OperatorFrames, parse_jog_script, scheduled_frames
from firmware_host.core.executive import CycleReport, Executive
from firmware_host.core.realtime_loop import (
    apply_helper_thread_settings,
    apply_realtime_settings,
    release_realtime_settings,
    run_loop,
)
from firmware_host.core.state_machine import Event, State
from firmware_host.core.telemetry import TelemetryWriter
from firmware_host.core.timing import DeadlineSchedule, RealClock
from sim.config import SimConfig, load_sim_config
from sim.ipc_bus import IpcBus
from sim.plant import Plant
from sim.realtime import run_realtime

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
SETTLE_S = 0.5          # in RUN this long before the window opens
WARMUP_LIMIT_S = 15.0   # no RUN by then: the run is reported as failed
STALL_S = 0.020         # a gap between two cycle starts longer than this is a machine stall
CYCLE_CPU_LABEL = "Executive.cycle, CPU time"  # the profile run's section of the whole cycle
RELAXED_STALE_S = 0.5   # freshness and watchdog windows that outlast a 200 ms stall
CONTROLLER_CPU, PLANT_CPU, PLANT_PRIORITY = 1, 0, 70
# Jog up and down for as long as the run lasts, the deadman released during pretension.
JOG_SCRIPT = "wait 2.5\n" + "jog 0.4 for 1.5\njog -0.4 for 1.5\n" * 40


@dataclass(frozen=True)
class Configs:
    arm: ArmConfig
    control: ControlConfig
    bus: BusConfig
    sim: SimConfig


def relaxed_configs(rate_hz: float) -> Configs:
    """The shipped configs at `rate_hz`, with the stall-sensitive windows widened.

    Widened (and said so in the report): sensor freshness (drive status, tensions, jog) and
    the drives' enable grace to 0.5 s, the simulated drives' command watchdog to
    0.5 s, and the overrun-streak fault to its maximum; the plant sends no truth frames (on
    socketcan the kernel filters would drop them before the controller). Gains, limits and
    the control law are the shipped ones; the tension bandwidth (3 Hz) is far below rate/10.
    """
    control = load_control_config(CONFIGS / "control.yaml")
    fields = {f.name: getattr(control, f.name) for f in dataclasses.fields(control)}
    control = load_section(ControlConfig, {**fields, "loop_rate_hz": rate_hz,
                                           "drive_enable_grace_s": RELAXED_STALE_S,
                                           "overrun_fault_streak": 100000},
                           source="bench_loop")
    bus = load_bus_config(CONFIGS / "bus.yaml")
    bus = dataclasses.replace(bus, timing=dataclasses.replace(
        bus.timing, drive_stale_after_s=RELAXED_STALE_S, tension_stale_after_s=RELAXED_STALE_S,
        jog_stale_after_s=RELAXED_STALE_S))
    sim = load_sim_config(CONFIGS / "sim.yaml")
    sim = dataclasses.replace(sim, truth_rate_hz=0.0, drives=dataclasses.replace(
        sim.drives, watchdog_timeout_s=RELAXED_STALE_S))
    return Configs(load_arm_config(CONFIGS / "arm.yaml"), control, bus, sim)


class SectionTimer:
    """Wall time of each call of wrapped bound methods, per label (seconds)."""

    def __init__(self) -> None:
        self.samples: dict[str, list[float]] = {}

    def wrap(self, owner: object, attribute: str, label: str,
             clock: Callable[[], float] = time.perf_counter) -> None:
        inner: Callable[..., Any] = getattr(owner, attribute)
        samples = self.samples.setdefault(label, [])
        perf = clock

        def timed(*args: Any, **kwargs: Any) -> Any:
            start = perf()
            try:
                return inner(*args, **kwargs)
            finally:
                samples.append(perf() - start)

        setattr(owner, attribute, timed)  # an instance attribute: this object only

    def clear(self) -> None:
        for samples in self.samples.values():
            samples.clear()


@dataclass
class LoopRun:
    """One loop's measured window (seconds throughout)."""

    name: str
    rate_hz: float
    indices: list[int] = field(default_factory=list)         # measured cycles (RUN only)
    segments: list[int] = field(default_factory=list)        # runs of RUN between faults
    starts: list[float] = field(default_factory=list)        # cycle start times
    missed_total: list[int] = field(default_factory=list)    # running count at each cycle
    lateness: list[float] = field(default_factory=list)
    compute: list[float] = field(default_factory=list)
    cpu_s: float = 0.0
    wall_s: float = 0.0
    update: list[float] = field(default_factory=list)        # TensionController.update
    sections: dict[str, list[float]] = field(default_factory=dict)
    plant: dict[str, float] = field(default_factory=dict)
    final_state: str = ""
    fault: str = ""
    faults: list[str] = field(default_factory=list)          # reason@time, each then RESET
    realtime: list[str] = field(default_factory=list)
    telemetry_dropped: int = 0
    error: str = ""


def normal_scheduling() -> None:
    """Back to SCHED_OTHER on every CPU (before a fork, so no child inherits SCHED_FIFO)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    except (OSError, AttributeError):
        pass


def run_bare(rate_hz: float, seconds: float, rt: bool) -> LoopRun:
    """The timer loop alone: same schedule and clock as `run_loop`, no work per cycle."""
    run = LoopRun("bare timer", rate_hz)
    realtime = apply_realtime_settings(cpu=CONTROLLER_CPU) if rt else None
    if realtime is not None:
        run.realtime = realtime.lines()
    clock = RealClock()
    schedule = DeadlineSchedule(clock, 1.0 / rate_hz)
    cpu0, wall0 = time.process_time(), clock.now()
    end = wall0 + seconds
    try:
        while (deadline := schedule.wait_next()) < end:
            begin = clock.now()
            run.starts.append(begin)
            run.missed_total.append(schedule.timing.missed_deadlines)
            schedule.record_compute(clock.now() - begin)
            del deadline
    finally:
        if realtime is not None:
            release_realtime_settings(realtime)
            normal_scheduling()
    run.cpu_s, run.wall_s = time.process_time() - cpu0, clock.now() - wall0
    cycles = len(run.starts)
    run.lateness = list(schedule.timing.lateness_s)[:cycles]
    run.compute = list(schedule.timing.compute_s)[:cycles]
    return run


def _plant_main(bus: IpcBus, other_end: IpcBus, configs: Configs, duration_s: float,
                stop: Any, result: Connection, rt: bool) -> None:
    """The forked child: the plant on the wall clock, sending the operator's jog frames."""
    other_end.shutdown()  # this process's copy of the controller's end
    realtime = apply_realtime_settings(cpu=PLANT_CPU, priority=PLANT_PRIORITY) if rt else None
    lines = realtime.lines() if realtime is not None else []
    steps = parse_jog_script(JOG_SCRIPT, configs.bus.limits)
    frames = list(scheduled_frames(steps, OperatorFrames(FrameIds(configs.bus))))
    plant = Plant(configs.sim, configs.bus)
    next_frame = 0

    def send_operator(plant: Plant) -> None:
        nonlocal next_frame
        while next_frame < len(frames) and frames[next_frame][0] <= plant.time_s:
            with contextlib.suppress(can.CanError):  # a full link drops it, as a full queue
                bus.send(frames[next_frame][1], timeout=0.0)
            next_frame += 1

    cpu0, wall0 = time.process_time(), time.monotonic()
    try:
        stats = run_realtime(plant, bus, duration_s=duration_s, stop=stop,
                             on_tick=send_operator)
    finally:
        if realtime is not None:  # held for the plant's whole run, then dropped
            release_realtime_settings(realtime)
    result.send({"cpu_s": time.process_time() - cpu0, "wall_s": time.monotonic() - wall0,
                 "ticks": stats.ticks, "missed_ticks": stats.missed_ticks,
                 "overruns": stats.overruns, "send_errors": stats.send_errors,
                 "frames_in": stats.frames_in, "frames_out": stats.frames_out,
                 "realtime": lines})
    result.close()
    bus.shutdown()


class _Window:
    """on_cycle: opens the window after SETTLE_S in RUN and records RUN cycles for `seconds`.

    A fault (this machine's stalls can starve the plant until a drive trips) is counted and
    answered with a RESET, as an operator would; the cycles until RUN again are not measured,
    and a new segment starts (no gap or missed deadline is attributed across segments).
    """

    def __init__(self, executive: Executive, run: LoopRun, seconds: float,
                 timer: SectionTimer) -> None:
        self.executive = executive
        self.run = run
        self.seconds = seconds
        self.timer = timer
        self.stop = threading.Event()
        self.index = 0
        self.segment = 0
        self.was_run = False
        self.run_since: float | None = None
        self.started_s: float | None = None
        self.opened_s: float | None = None
        self.resetting = False
        self.cpu0 = 0.0

    def __call__(self, report: CycleReport) -> None:
        index, self.index = self.index, self.index + 1
        if self.started_s is None:
            self.started_s = report.time_s
        running = report.state is State.RUN
        self._answer_faults(report)
        if self.opened_s is None:
            self.timer.clear()
            self.run_since = (report.time_s if self.run_since is None else self.run_since) \
                if running else None
            if self.run_since is not None and report.time_s - self.run_since >= SETTLE_S:
                self.opened_s = report.time_s
                self.cpu0 = time.process_time()
            elif report.time_s - self.started_s > WARMUP_LIMIT_S:
                self.run.error = f"no RUN after {WARMUP_LIMIT_S:g} s (state {report.state.name})"
                self.stop.set()
            return
        if running:
            self.segment += 0 if self.was_run else 1
            self.run.indices.append(index)
            self.run.segments.append(self.segment)
            self.run.starts.append(report.time_s)
            self.run.missed_total.append(self.executive.missed_deadlines)
            for label, samples in self.timer.samples.items():
                if samples:
                    self.run.sections.setdefault(label, []).append(sum(samples))
        self.was_run = running
        self.timer.clear()
        if report.time_s - self.opened_s >= self.seconds:
            self.run.cpu_s = time.process_time() - self.cpu0
            self.run.wall_s = report.time_s - self.opened_s
            self.stop.set()

    def _answer_faults(self, report: CycleReport) -> None:
        if report.state in (State.FAULT, State.ESTOP):
            if not self.resetting:
                since_s = report.time_s - (self.started_s or 0.0)
                self.run.faults.append(f"{report.fault.name}@{since_s:.1f}s")
                self.executive.request(Event.RESET)
                self.resetting = True
        else:
            self.resetting = False


def run_executive(rate_hz: float, seconds: float, rt: bool, *, sections: bool = False,
                  telemetry: bool = True,
                  profiler: cProfile.Profile | None = None) -> LoopRun:
    """Plant in a forked child, executive here; the window's timings (see the module).

    `telemetry=False` runs the executive without its telemetry writer (an ablation: the
    writer thread competes with the loop for the GIL).
    """
    configs = relaxed_configs(rate_hz)
    run = LoopRun("executive" if telemetry else "exec., no telemetry", rate_hz)
    context = multiprocessing.get_context("fork")
    controller_bus, plant_bus = IpcBus.pair()
    stop_plant = context.Event()
    receive, send = context.Pipe(duplex=False)
    budget_s = WARMUP_LIMIT_S + seconds + 5.0
    child = context.Process(target=_plant_main, daemon=True, args=(
        plant_bus, controller_bus, configs, budget_s, stop_plant, send, rt))
    child.start()
    plant_bus.shutdown()
    send.close()
    try:
        if not telemetry:
            _run_controller(configs, controller_bus, None, run, seconds, rt, sections, profiler)
        else:
            with tempfile.TemporaryDirectory() as folder, \
                    TelemetryWriter(Path(folder) / "telemetry.csv") as writer:
                _run_controller(configs, controller_bus, writer, run, seconds, rt, sections,
                                profiler)
                run.telemetry_dropped = writer.dropped
    finally:
        stop_plant.set()
        if receive.poll(10.0):
            plant = receive.recv()
            run.realtime += [f"plant: {line}" for line in plant.pop("realtime")]
            run.plant = plant
        child.join(10.0)
        if child.is_alive():
            child.kill()
            child.join()
        controller_bus.shutdown()
    return run


def _run_controller(configs: Configs, bus: IpcBus, telemetry: TelemetryWriter | None,
                    run: LoopRun,
                    seconds: float, rt: bool, sections: bool,
                    profiler: cProfile.Profile | None) -> None:
    executive = Executive(bus, configs.arm, configs.control, configs.bus, telemetry=telemetry)
    timer = SectionTimer()
    timer.wrap(executive.controller, "update", "controller.update")
    if sections:
        # The cycle's own CPU time (this thread's), which a shared machine's other processes
        # do not inflate: they only delay the cycle, which the wall-clock compute shows.
        timer.wrap(executive, "cycle", CYCLE_CPU_LABEL, clock=time.thread_time)
        for owner, attribute, label in (
                (executive.reader, "drain", "drain + decode (BusReader.drain)"),
                (executive, "_snapshot", "health snapshot"),
                (executive.supervisor, "supervise", "watchdog + state machine"),
                (executive, "_update", "control (targets + update)"),
                (executive.controller.inverse, "update", "inverse statics update"),
                (executive, "_command_frames", "encode commands"),
                (executive, "_heartbeat", "heartbeat"),
                (executive.writer, "send_all", "send (BusWriter.send_all)"),
                (executive, "_record", "telemetry record")):
            timer.wrap(owner, attribute, label)
    window = _Window(executive, run, seconds, timer)
    if profiler is not None:
        _profile_cycles(executive, profiler, lambda: window.opened_s is not None)
    realtime = None
    if rt:  # as `wirearm run --rt`: after the telemetry thread exists, so it stays normal
        realtime = apply_realtime_settings(cpu=CONTROLLER_CPU)
        if telemetry is not None:  # the writer shares the loop's GIL: see the function
            apply_helper_thread_settings(realtime, telemetry.thread_id, CONTROLLER_CPU,
                                         name="telemetry thread")
        run.realtime = realtime.lines() + run.realtime
    try:
        timing = run_loop(executive, RealClock(), configs.control.period_s, stop=window.stop,
                          duration_s=WARMUP_LIMIT_S + seconds + 2.0, on_cycle=window)
    finally:
        if realtime is not None:
            release_realtime_settings(realtime)
            normal_scheduling()
        executive.shutdown(RealClock().now())
    run.lateness = [timing.lateness_s[i] for i in run.indices]
    run.compute = [timing.compute_s[i] for i in run.indices]
    run.update = run.sections.pop("controller.update", [])
    run.final_state = executive.machine.state.name
    run.fault = executive.machine.fault_reason.name


def _profile_cycles(executive: Executive, profiler: cProfile.Profile,
                    window_open: Callable[[], bool]) -> None:
    """cProfile only inside `Executive.cycle`, and only once the window is open."""
    cycle = executive.cycle

    def profiled(*args: Any) -> CycleReport:
        if not window_open():
            return cycle(*args)
        profiler.enable()
        try:
            return cycle(*args)
        finally:
            profiler.disable()

    setattr(executive, "cycle", profiled)  # noqa: B010 - this object only, like SectionTimer
