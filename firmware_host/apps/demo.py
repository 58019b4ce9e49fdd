"""The closed-loop demo: controller and simulated plant together on the embedded virtual bus.

Two clocks, one scenario. Lock-step: plant and controller advance on one simulated clock
(deterministic, as fast as the machine allows), their frames over python-can virtual buses.
Real time: the controller runs on absolute wall-clock deadlines in this process and the plant
in its own, on one shared clock, their frames over a socket pair (`demo_realtime`); on a real
bus the same split is `wirearm sim` and `wirearm run` on vcan0 (the vcan test tier).

The scenario: pretension, a scripted jog sequence (up, down, an absolute target, down), and a
tip weight hung part-way that the controller's feedforward does not know about.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import can
import numpy as np

from controller.config import ArmConfig
from controller.control_config import ControlConfig
from drivers import BusConfig
from drivers.config import FrameIds
from drivers.teleop_script import OperatorFrames, parse_jog_script, scheduled_frames
from firmware_host.apps.demo_realtime import PlantJob, PlantReport, TwoProcessDemo
from firmware_host.apps.foxglove.remote_jog import RemoteJog
from firmware_host.apps.lockstep_loop import LockstepLoop
from firmware_host.core.executive import CycleReport
from firmware_host.core.state_machine import State
from firmware_host.core.telemetry import TelemetrySink
from firmware_host.core.timing import CycleTiming
from sim.config import SimConfig, TipLoadStep
from sim.faults import FaultSpec

DEMO_SCRIPT = """
wait 2.5
jog 0.3 for 2.0
wait 0.5
jog -0.25 for 2.0
wait 1.0
target 40deg
wait 2.5
jog -0.3 for 1.5
wait 1.0
"""
DEMO_WEIGHT = TipLoadStep(at_s=6.0, fex_n=0.0, fey_n=-0.1, me_nm=0.0)


@dataclass(frozen=True)
class DemoSettings:
    duration_s: float = 14.0
    lockstep: bool = False
    faults: tuple[FaultSpec, ...] = ()
    script: str = DEMO_SCRIPT
    tip_weight: TipLoadStep | None = DEMO_WEIGHT
    realtime_settings: bool = False
    realtime_cpu: int | None = None  # with realtime_settings: the loop thread's CPU


@dataclass
class Sample:
    """One cycle as the summary needs it."""

    time_s: float
    state: State
    desired_n: tuple[float, float]
    measured_n: tuple[float | None, float | None]
    target_rad: float
    truth_rad: float
    estimate_rad: float = math.nan  # the controller's wire-kinematic tip estimate


@dataclass
class DemoResult:
    samples: list[Sample] = field(default_factory=list)
    fault_times: list[tuple[float, str]] = field(default_factory=list)
    timing: CycleTiming | None = None
    realtime_report: list[str] = field(default_factory=list)
    telemetry_dropped: int = 0
    stalls: tuple[int, float, float] | None = None  # count, total s, longest s (real time)
    plant: PlantReport | None = None  # the plant process's own figures (real time)


def plant_config(sim_config: SimConfig, settings: DemoSettings) -> SimConfig:
    """The plant's config with the demo's tip weight added to its scenario."""
    if settings.tip_weight is None:
        return sim_config
    scenario = dataclasses.replace(
        sim_config.scenario, tip_loads=(*sim_config.scenario.tip_loads, settings.tip_weight))
    return dataclasses.replace(sim_config, scenario=scenario)


def run_demo(settings: DemoSettings, arm: ArmConfig, control: ControlConfig,
             bus_config: BusConfig, sim_config: SimConfig,
             telemetry: TelemetrySink | None = None,
             on_cycle: Callable[[CycleReport, float], None] | None = None,
             remote_jog: RemoteJog | None = None) -> DemoResult:
    """Run the scenario; `on_cycle(report, truth_tip_angle_rad)` after every cycle;
    `remote_jog` a second jog source beside the scripted pendant."""
    steps = parse_jog_script(settings.script, bus_config.limits)
    # The scripted pendant stays connected for the whole run (its e-stop stream is maintained).
    frames = list(scheduled_frames(steps, OperatorFrames(FrameIds(bus_config)),
                                   until_s=settings.duration_s))
    config = plant_config(sim_config, settings)
    result = DemoResult()
    if settings.lockstep:
        _run_lockstep(settings, arm, control, bus_config, config, frames, telemetry, result,
                      on_cycle, remote_jog)
    else:
        _run_realtime(settings, arm, control, bus_config, config, frames, telemetry, result,
                      on_cycle, remote_jog)
    if telemetry is not None:
        result.telemetry_dropped = telemetry.dropped
    return result


def _collector(result: DemoResult, truth: Callable[[], float],
               on_cycle: Callable[[CycleReport, float], None] | None
               ) -> Callable[[CycleReport], None]:
    previous: list[State] = []

    def collect(report: CycleReport) -> None:
        truth_rad = truth()
        output = report.output
        desired = output.desired_tension_n if output is not None else (math.nan, math.nan)
        target = output.target_tip_angle_rad if output is not None else math.nan
        estimate = output.estimated_tip_angle_rad if output is not None else math.nan
        result.samples.append(Sample(report.time_s, report.state, desired, report.tension_n,
                                     target, truth_rad, estimate))
        if report.state in (State.FAULT, State.ESTOP) and (not previous or
                                                          previous[-1] is not report.state):
            result.fault_times.append((report.time_s, report.fault.name))
        previous[:] = [report.state]
        if on_cycle is not None:
            on_cycle(report, truth_rad)

    return collect


def _run_lockstep(settings: DemoSettings, arm: ArmConfig, control: ControlConfig,
                  bus_config: BusConfig, config: SimConfig,
                  frames: Sequence[tuple[float, object]], telemetry: TelemetrySink | None,
                  result: DemoResult,
                  on_cycle: Callable[[CycleReport, float], None] | None,
                  remote_jog: RemoteJog | None = None) -> None:
    with LockstepLoop(arm, control, bus_config, config, faults=settings.faults or None,
                      operator_frames=frames,  # type: ignore[arg-type]
                      telemetry=telemetry, remote_jog=remote_jog) as loop:
        collect = _collector(result, lambda: loop.plant.truth().tip.angle_rad, on_cycle)
        loop.run(settings.duration_s, lambda report, _truth: collect(report))


def _run_realtime(settings: DemoSettings, arm: ArmConfig, control: ControlConfig,
                  bus_config: BusConfig, config: SimConfig,
                  frames: Sequence[tuple[float, can.Message]],
                  telemetry: TelemetrySink | None, result: DemoResult,
                  on_cycle: Callable[[CycleReport, float], None] | None,
                  remote_jog: RemoteJog | None = None) -> None:
    """The controller on absolute wall-clock deadlines in this process, the plant in its own
    (`firmware_host.apps.demo_realtime`): the loop's thread does only the controller's work."""
    job = PlantJob(config, bus_config, settings.faults or None, frames,
                   settings.realtime_cpu, settings.realtime_settings)
    with TwoProcessDemo(job, control.period_s) as demo:
        collect = _collector(result, demo.truth_tip_angle_rad, on_cycle)
        try:
            result.timing = demo.run(arm, control, settings.duration_s, telemetry, collect,
                                     settings.realtime_settings, settings.realtime_cpu,
                                     remote_jog=remote_jog)
        finally:
            result.realtime_report = getattr(demo, "realtime_lines", [])
            result.stalls = demo.clock.stalls
    result.plant = demo.plant
    result.realtime_report += [f"plant: {line}" for line in demo.plant.realtime]
    if demo.plant.error:
        raise RuntimeError(f"the plant process failed: {demo.plant.error}")


def summarize(result: DemoResult, settings: DemoSettings) -> dict[str, object]:
    """The `wirearm demo --json` object (a public contract: see docs/controller.md)."""
    running = [s for s in result.samples if s.state is State.RUN]
    tension_error = np.array([[d - (m if m is not None else math.nan)
                               for d, m in zip(s.desired_n, s.measured_n, strict=True)]
                              for s in running]).reshape(-1, 2)
    tip_error = np.array([s.target_rad - s.truth_rad for s in running])
    estimate_error = np.array([s.estimate_rad - s.truth_rad for s in running])
    measured = [m for s in result.samples for m in s.measured_n if m is not None]
    summary: dict[str, object] = {
        "mode": "lockstep" if settings.lockstep else "realtime",
        "duration_s": settings.duration_s,
        "cycles": len(result.samples),
        "run_cycles": len(running),
        "missed_deadlines": int(result.timing.missed_deadlines) if result.timing else 0,
        "final_state": result.samples[-1].state.name if result.samples else "STARTUP",
        "tension_rms_error_n": _rms_columns(tension_error),
        "tip_angle_rms_error_rad": _rms(tip_error),
        "tip_angle_max_error_rad": float(np.max(np.abs(tip_error))) if tip_error.size else None,
        "tip_estimate_rms_error_rad": _rms(estimate_error),
        "tip_estimate_mean_error_rad": _mean(estimate_error),
        "max_tension_n": max(measured) if measured else None,
        "tension_chatter_n": tension_chatter_n(result.samples),
        "telemetry_dropped": result.telemetry_dropped,
    }
    if result.timing is not None:
        summary.update({key: _finite(value) for key, value in result.timing.summary().items()
                        if key.endswith("_us")})
    if result.stalls is not None:
        count, total_s, longest_s = result.stalls
        summary.update({"process_stalls": count, "process_stall_total_ms": 1e3 * total_s,
                        "process_stall_max_ms": 1e3 * longest_s})
    if result.plant is not None:
        summary.update({"plant_ticks": result.plant.ticks,
                        "plant_missed_ticks": result.plant.missed_ticks,
                        "plant_tick_median_us": _finite(result.plant.tick_median_us),
                        "plant_tick_p99_us": _finite(result.plant.tick_p99_us)})
    if result.realtime_report:
        summary["realtime_settings"] = result.realtime_report
    first = result.fault_times[0] if result.fault_times else None
    summary["fault_reason"] = first[1] if first else None
    summary["fault_time_s"] = first[0] if first else None
    if settings.faults:
        start_s = min(fault.start_s for fault in settings.faults)
        after = [(t, name) for t, name in result.fault_times if t >= start_s - 1e-9]
        summary["fault_injected"] = [str(fault) for fault in settings.faults]
        summary["fault_detected_after_ms"] = (1e3 * (after[0][0] - start_s)) if after else None
    if not settings.lockstep:
        summary["realtime_verdict"] = realtime_verdict(result, summary)
    return summary


LATE_SHARE = 0.01          # more missed deadlines than this share: the loop did not keep up
PLANT_BEHIND_SHARE = 0.5   # the plant held fewer than half its ticks: its frames came too slowly
STALLED_SHARE = 0.05       # the machine stood still for more than this share of the run
# Faults a machine that cannot keep real time causes by itself (late cycles, late frames).
TIMING_FAULTS = frozenset({"OVERRUN_STREAK", "DRIVE_STALE", "LOADCELL_STALE", "JOG_LOST",
                           "DRIVE_FAULT", "FOLLOWING_ERROR", "TENSION_TRACKING"})


def realtime_verdict(result: DemoResult, summary: dict[str, object]) -> str:
    """Plain words on whether this machine kept real time (what was late, by how much), and
    what to run instead when it did not."""
    problems: list[str] = []
    notes: list[str] = []
    timing, plant = result.timing, result.plant
    if timing is not None and timing.missed_deadlines > LATE_SHARE * max(timing.cycles, 1):
        late = timing.summary()
        problems.append(
            f"the controller missed {timing.missed_deadlines} of "
            f"{timing.cycles + timing.missed_deadlines} deadlines of its "
            f"{1e3 * timing.period_s:g} ms period (lateness p99 "
            f"{1e-3 * late['lateness_p99_us']:.1f} ms, worst {1e-3 * late['lateness_max_us']:.1f}"
            " ms)")
    if plant is not None and plant.missed_ticks:
        held = (f"the plant held {plant.ticks} of {plant.ticks + plant.missed_ticks} ticks "
                f"(median {plant.tick_median_us:.0f} µs of work each), the rest covered by "
                "longer steps")
        behind = plant.missed_ticks > PLANT_BEHIND_SHARE * (plant.ticks + plant.missed_ticks)
        (problems if behind else notes).append(held)
    if result.stalls is not None and result.stalls[0]:
        count, frozen_s, longest_s = result.stalls
        stood = (f"the machine stopped both processes {count} time(s), {1e3 * frozen_s:.0f} ms "
                 f"in all (longest {1e3 * longest_s:.0f} ms), frozen out of the simulated time")
        duration = summary.get("duration_s")
        long_stall = isinstance(duration, float) and frozen_s > STALLED_SHARE * duration
        (problems if long_stall else notes).append(stood)
    state, reason = summary["final_state"], summary["fault_reason"]
    tail = "".join(f" Note: {note}." for note in notes)
    if not problems:
        ending = f"ended in {state}" + (f" ({reason})" if state != "RUN" and reason else "")
        return f"kept real time: {summary['cycles']} cycles, {ending}.{tail}"
    text = "this machine did not keep real time: " + "; ".join(problems) + "." + tail
    if state != "RUN" and reason in TIMING_FAULTS:
        return (text + f" The {state} ({reason}) follows from that, not from the arm: "
                "`wirearm demo --lockstep` runs the same scenario on a simulated clock.")
    return text + " `wirearm demo --lockstep` runs the same scenario on a simulated clock."


CHATTER_WINDOW_S = 0.025


def tension_chatter_n(samples: Sequence[Sample]) -> list[float | None]:
    """Per wire, the RMS over RUN cycles of the measured tension minus its own centred
    25 ms moving average (N): what moves faster than the loop's 3 Hz can mean, noise included
    (the load cells' own is 0.01 N). Cycles whose window leaves the record or holds a missing
    reading are skipped; None where no cycle is left."""
    if len(samples) < 2:
        return [None, None]
    times = np.array([s.time_s for s in samples])
    period_s = float(np.median(np.diff(times)))
    half = max(1, int(0.5 * CHATTER_WINDOW_S / period_s + 1e-9)) if period_s > 0 else 1
    width = 2 * half + 1
    measured = np.array([[math.nan if m is None else m for m in s.measured_n]
                         for s in samples])
    running = np.array([s.state is State.RUN for s in samples])[half:-half]
    chatter: list[float | None] = []
    for wire in range(2):
        values = measured[:, wire]
        if values.size < width:
            chatter.append(None)
            continue
        # A window sum of NaN-free values; a NaN anywhere in a window makes it NaN.
        sums = np.convolve(values, np.ones(width), mode="valid")
        deviation = values[half:-half] - sums / width
        chatter.append(_rms(deviation[running]))
    return chatter


def _rms(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(finite**2))) if finite.size else None


def _mean(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(np.mean(finite)) if finite.size else None


def _rms_columns(values: np.ndarray) -> list[float | None]:
    return [_rms(values[:, column]) for column in range(values.shape[1])]


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None
