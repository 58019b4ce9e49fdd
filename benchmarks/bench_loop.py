"""The real-time loop with the plant in another process, next to a bare timer loop.

Run: `python -m benchmarks.bench_loop [--seconds S] [--rates 500,1000,2000] [--rt]
[--profile-seconds S] [--cprofile]`. Not a test: this machine is shared and its VM stalls the
whole process for 50-200 ms a few times per 10 s, so it prints what it measured and whether the
issue's target was met, and never fails on a miss.

Per rate, one after the other: the bare loop (`DeadlineSchedule` + `RealClock`, no work), then
the executive through `firmware_host.core.realtime_loop.run_loop` with a telemetry writer, the
simulated plant in a forked child (`sim.realtime.run_realtime`) on the other end of an `sim.ipc_bus`
socket pair, and a scripted jog moving the target. Columns: cycle compute time (the whole
`Executive.cycle`), the control law alone (`TensionController.update`), lateness (wake-up after
the deadline), missed deadlines per 10,000 (all, and those not inside a stall), stalls (gaps
> 20 ms between two cycle starts), CPU time / wall of the controller process and of the plant's.
`--rt` applies `apply_realtime_settings` (SCHED_FIFO 80 + mlockall + a zero wake-up latency
request + frozen GC, controller on CPU 1; the plant SCHED_FIFO 70 on CPU 0). The profile at
1 kHz times each part of the cycle.

Costs are also printed in this run's machine-speed unit u (`benchmarks.machine_speed`, measured
before and after the runs): a cost of 40u is 40 times a fixed scalar-Python + small-numpy
workload, a figure that holds on a machine of any speed.
"""

from __future__ import annotations

import argparse
import cProfile
import datetime
import io
import os
import pstats
from collections.abc import Sequence

import numpy as np

from benchmarks.bench_statics import _header
from benchmarks.loop_harness import (
    CYCLE_CPU_LABEL,
    RELAXED_STALE_S,
    STALL_S,
    LoopRun,
    run_bare,
    run_executive,
)
from benchmarks.machine_speed import in_units, speed_unit_us

TARGET_RATE_HZ = 1000.0
TARGET_UPDATE_P99_US = 150.0
TARGET_MISSED_PER_10K = 1.0
TARGET_MISSED_VS_BARE = 1.25  # issue 13: the executive misses at most this many times the bare loop


def _us(samples: Sequence[float], q: float) -> float:
    return float(np.percentile(np.asarray(samples), q) * 1e6) if len(samples) else float("nan")


def missed_per_10k(run: LoopRun) -> tuple[float, float, int]:
    """Missed deadlines per 10,000 deadlines: all, those not right after a stall; stalls."""
    starts = np.asarray(run.starts)
    missed = np.asarray(run.missed_total)
    if len(starts) < 2:
        return float("nan"), float("nan"), 0
    segments = np.asarray(run.segments) if run.segments else np.zeros(len(starts))
    same = np.diff(segments) == 0   # no attribution across a fault and its reset
    gaps = np.diff(starts)[same]
    increments = np.diff(missed)[same]
    stall = gaps > STALL_S
    total = int(np.sum(increments))
    outside = int(np.sum(increments[~stall]))
    deadlines = len(gaps) + total
    return 1e4 * total / deadlines, 1e4 * outside / deadlines, int(np.sum(stall))


def _cpu(run: LoopRun) -> str:
    return f"{run.cpu_s / run.wall_s:5.0%}" if run.wall_s > 0 else "  -  "


def row(run: LoopRun) -> str:
    every, outside, stalls = missed_per_10k(run)
    update = (f"{_us(run.update, 50):6.1f} {_us(run.update, 99):6.1f}" if run.update
              else f"{'-':>6} {'-':>6}")
    plant = run.plant
    plant_cpu = f"{plant['cpu_s'] / plant['wall_s']:5.0%}" if plant else "  -  "
    return (f"{run.rate_hz:>5.0f} {run.name:<20} {len(run.starts):>6} "
            f"{_us(run.compute, 50):6.1f} {_us(run.compute, 99):6.1f}  {update}  "
            f"{_us(run.lateness, 50):6.1f} {_us(run.lateness, 99):7.1f} "
            f"{_us(run.lateness, 100):8.0f}  {every:7.1f} {outside:7.1f} {stalls:>4}  "
            f"{_cpu(run)} {plant_cpu}")


HEADER = (f"{'rate':>5} {'loop':<20} {'cycles':>6} {'compute µs':>13}  {'update µs':>13}  "
          f"{'lateness µs':>23}  {'missed/10k':>15} {'stall':>4}  {'CPU':>5} {'CPU':>5}\n"
          f"{'Hz':>5} {'':<20} {'':>6} {'med':>6} {'p99':>6}  {'med':>6} {'p99':>6}  "
          f"{'med':>6} {'p99':>7} {'max':>8}  {'all':>7} {'no stl':>7} {'>20':>4}  "
          f"{'ctrl':>5} {'plant':>5}")


def units_table(runs: list[LoopRun], unit_us: float) -> list[str]:
    """The executive's costs as multiples of this run's machine-speed unit (`u`), next to µs:
    figures that carry over to a machine of another speed."""
    lines = [f"  in machine units (u = {unit_us:.2f} µs, benchmarks/machine_speed.py):",
             f"  {'rate':>5} {'loop':<20} {'cycle med':>15} {'cycle p99':>15} "
             f"{'update med':>15} {'update p99':>15}"]
    for run in runs:
        if not run.update:
            continue
        cells = [f"{_us(samples, q):7.1f} {in_units(_us(samples, q), unit_us):>7}"
                 for samples, q in ((run.compute, 50), (run.compute, 99), (run.update, 50),
                                    (run.update, 99))]
        lines.append(f"  {run.rate_hz:>5.0f} {run.name:<20} {' '.join(cells)}")
    return lines


def plant_note(run: LoopRun) -> str:
    plant = run.plant
    if not plant:
        return f"  {run.rate_hz:.0f} Hz: no plant report"
    ticks = plant["ticks"] + plant["missed_ticks"]
    return (f"  {run.rate_hz:>4.0f} Hz {run.name}: plant {plant['ticks']:.0f} ticks of 1 ms, "
            f"{1e4 * plant['missed_ticks'] / max(ticks, 1):.0f} missed/10k ticks, "
            f"{plant['send_errors']:.0f} send errors; executive ended in {run.final_state}"
            f" (fault {run.fault}); telemetry dropped {run.telemetry_dropped}; faults then"
            f" RESET: {', '.join(run.faults) or 'none'}"
            + (f"; ERROR {run.error}" if run.error else ""))


def verdict(runs: list[LoopRun]) -> list[str]:
    executive = [r for r in runs if r.name == "executive" and r.rate_hz == TARGET_RATE_HZ]
    if not executive:
        return ["  target (1 kHz): not measured in this run"]
    run = executive[0]
    every, outside, _ = missed_per_10k(run)
    p99 = _us(run.update, 99)
    update_ok = p99 <= TARGET_UPDATE_P99_US
    missed_ok = every <= TARGET_MISSED_PER_10K
    bare = [r for r in runs if r.name == "bare timer" and r.rate_hz == TARGET_RATE_HZ]
    relative = []
    if bare:
        bare_every = missed_per_10k(bare[0])[0]
        # A bare loop that missed nothing counts as 1 per 10,000 (the absolute target).
        ratio = every / max(bare_every, TARGET_MISSED_PER_10K)
        relative = [f"  target at 1 kHz, misses within {TARGET_MISSED_VS_BARE:g}x of the bare "
                    f"timer loop's in this run: {every:.1f} vs {bare_every:.1f} per 10,000, "
                    f"{ratio:.2f}x (bare floored at {TARGET_MISSED_PER_10K:g}), "
                    f"{'met' if ratio <= TARGET_MISSED_VS_BARE else 'NOT met'}"]
    return [*relative,
        f"  target at 1 kHz, controller update p99 <= {TARGET_UPDATE_P99_US:g} µs: "
        f"{p99:.1f} µs, {'met' if update_ok else 'NOT met'}",
        f"  target at 1 kHz, <= {TARGET_MISSED_PER_10K:g} missed deadline per 10,000: "
        f"{every:.1f} ({outside:.1f} outside stalls), {'met' if missed_ok else 'NOT met'}"
        + ("" if missed_ok else " (the issue asks for an idle machine: see the load above)"),
    ]


def profile_table(run: LoopRun, unit_us: float) -> list[str]:
    """Each timed part of the cycle: median, p99, mean and share of the mean cycle; the median
    and mean also in machine units."""
    cycle_mean = float(np.mean(run.compute)) * 1e6 if run.compute else float("nan")
    lines = [f"  profile at {run.rate_hz:.0f} Hz, {len(run.starts)} RUN cycles "
             f"(cycle compute mean {cycle_mean:.1f} µs = {in_units(cycle_mean, unit_us)}; "
             f"nested parts indented; u = {unit_us:.2f} µs)",
             f"  {'part of Executive.cycle':<36} {'med µs':>8} {'p99 µs':>8} {'mean µs':>8} "
             f"{'share':>6} {'med u':>7} {'mean u':>7}"]
    nested = {"inverse statics update", "controller.update"}
    top_level = 0.0
    sections = {CYCLE_CPU_LABEL: run.sections.get(CYCLE_CPU_LABEL, []),
                **{label: samples for label, samples in run.sections.items()
                   if label != CYCLE_CPU_LABEL}}
    for label, samples in [*sections.items(), ("controller.update", run.update)]:
        if not samples:
            continue
        mean = float(np.mean(samples)) * 1e6
        if label == CYCLE_CPU_LABEL:
            lines.append(f"  {label:<36} {_us(samples, 50):8.1f} {_us(samples, 99):8.1f} "
                         f"{mean:8.1f} {'':>6} {in_units(_us(samples, 50), unit_us):>7} "
                         f"{in_units(mean, unit_us):>7}")
            continue
        # A part that runs in some cycles only (the 10 Hz heartbeat): its times are of the
        # cycles that ran it, its share is of all cycles.
        per_cycle = float(np.sum(samples)) * 1e6 / max(len(run.starts), len(samples))
        if label not in nested:
            top_level += per_cycle
        name = f"    {label}" if label in nested else label
        if len(samples) < len(run.starts):
            name = f"{name} ({len(samples)} cycles)"
        lines.append(f"  {name:<36} {_us(samples, 50):8.1f} {_us(samples, 99):8.1f} "
                     f"{mean:8.1f} {per_cycle / cycle_mean:6.1%} "
                     f"{in_units(_us(samples, 50), unit_us):>7} {in_units(mean, unit_us):>7}")
    rest = cycle_mean - top_level
    lines.append(f"  {'rest (reports, tensions, glue)':<36} {'':>8} {'':>8} "
                 f"{rest:8.1f} {rest / cycle_mean:6.1%} {'':>7} {in_units(rest, unit_us):>7}")
    return lines


def _machine_busy() -> tuple[int, int]:
    """(busy, total) jiffies of all CPUs from /proc/stat (0, 0 where there is none)."""
    try:
        with open("/proc/stat", encoding="ascii") as handle:
            values = [int(v) for v in handle.readline().split()[1:]]
    except OSError:
        return 0, 0
    idle = values[3] + values[4]
    return sum(values[:8]) - idle, sum(values[:8])


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0,
                        help="measured window per loop and rate (default 10)")
    parser.add_argument("--rates", default="500,1000,2000", help="Hz, comma separated")
    parser.add_argument("--rt", action="store_true",
                        help="apply SCHED_FIFO, mlockall, CPU affinity and gc.freeze")
    parser.add_argument("--profile-seconds", type=float, default=5.0,
                        help="window of the 1 kHz profile runs (0: no profile)")
    parser.add_argument("--cprofile", action="store_true",
                        help="also cProfile Executive.cycle at 1 kHz (top functions)")
    args = parser.parse_args(argv)
    rates = [float(text) for text in args.rates.split(",") if text.strip()]
    print(f"== bench_loop: {datetime.date.today().isoformat()}, window {args.seconds:g} s per "
          f"loop and rate, {'--rt' if args.rt else 'no real-time settings'} ==")
    for line in _header():
        print(f"  {line}")
    load = os.getloadavg()
    print(f"  load average at start {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
          f"(2 cores: above ~0.3 the machine is not idle)")
    print(f"  relaxed for this machine's stalls: freshness/watchdog windows {RELAXED_STALE_S} s,"
          " no overrun-streak fault (benchmarks/loop_harness.py relaxed_configs)")
    unit_start_us = speed_unit_us()
    busy0 = _machine_busy()
    runs: list[LoopRun] = []
    for rate in rates:
        runs.append(run_bare(rate, args.seconds, args.rt))
        runs.append(run_executive(rate, args.seconds, args.rt))
    profile: list[LoopRun] = []
    profiler = cProfile.Profile() if args.cprofile else None
    if args.profile_seconds > 0:
        profile.append(run_executive(TARGET_RATE_HZ, args.profile_seconds, args.rt,
                                     sections=True, profiler=profiler))
        profile.append(run_executive(TARGET_RATE_HZ, args.profile_seconds, args.rt,
                                     telemetry=False))
    busy1 = _machine_busy()
    unit_end_us = speed_unit_us()
    unit_us = 0.5 * (unit_start_us + unit_end_us)
    print(f"  machine speed unit u: {unit_start_us:.2f} µs before the runs, {unit_end_us:.2f} µs"
          f" after; costs in u use their mean {unit_us:.2f} µs")
    print()
    print(HEADER)
    for run in runs + profile[1:]:
        print(row(run))
    print()
    for run in runs + profile:
        if run.name != "bare timer":
            print(plant_note(run))
    shown: set[str] = set()
    for run in runs:
        for line in run.realtime if run.name == "executive" else ():
            if line not in shown:
                shown.add(line)
                print(f"  --rt {line}")
    if busy1[1] > busy0[1]:
        share = (busy1[0] - busy0[0]) / (busy1[1] - busy0[1])
        print(f"  whole machine busy {share:.0%} of 2 cores during the run (ours included)")
    print()
    for line in units_table(runs + profile[1:], unit_us):
        print(line)
    print()
    for line in verdict(runs):
        print(line)
    if profile:
        print()
        for line in profile_table(profile[0], unit_us):
            print(line)
    if profiler is not None:
        text = io.StringIO()
        pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(18)
        print("\n  cProfile of Executive.cycle (tottime):")
        print("\n".join(f"  {line}" for line in text.getvalue().splitlines()[4:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
