"""The executive's cycle alone, in this thread's CPU time, on the lock-step loop.

Run: `python -m benchmarks.bench_cycle [--cycles 3000] [--runs 1] [--sections]`. The
`bench_loop` configs and jog script (`benchmarks.loop_harness`) through
`firmware_host.apps.lockstep_loop.LockstepLoop`: plant, pendant and executive in one thread on
a simulated clock, frames over the harness's in-process bus. The loop is stepped into RUN
and 0.5 s further, then each `Executive.cycle` of the next `--cycles` RUN cycles is timed
with `time.thread_time_ns` (the plant's step between two cycles is not timed). Median and
p99 in µs and in this run's machine unit u (`machine_speed`).

Why next to `bench_loop`: no second process, socket or scheduler in the measurement, so a
code change shows with less of the machine's noise; the transport here is the in-process hub,
whose receive is cheaper than `bench_loop`'s socket pair. To compare two checkouts side by
side, run this file by its path with the other tree first on PYTHONPATH (it only imports
`benchmarks.loop_harness`, `benchmarks.machine_speed` and the project's packages).
Not a test: it prints and never fails.
"""

from __future__ import annotations

import argparse
import gc
import statistics
import time
from collections.abc import Sequence

from benchmarks.loop_harness import JOG_SCRIPT, SectionTimer, relaxed_configs
from benchmarks.machine_speed import speed_unit_us
from drivers.config import FrameIds
from drivers.teleop_script import OperatorFrames, parse_jog_script, scheduled_frames
from firmware_host.apps.lockstep_loop import LockstepLoop
from firmware_host.core.executive import Executive
from firmware_host.core.state_machine import State

RATE_HZ = 1000.0
SETTLE_CYCLES = 500  # in RUN this long before the timed cycles
WARMUP_LIMIT_CYCLES = 20000  # no RUN by then: the run is reported as failed


def time_cycles(cycles: int, timer: SectionTimer | None = None) -> list[int]:
    """Thread CPU ns of `cycles` consecutive RUN cycles of a fresh lock-step loop; with
    `timer`, each part of the cycle (`_wrap_sections`) is timed too (thread CPU s)."""
    configs = relaxed_configs(RATE_HZ)
    steps = parse_jog_script(JOG_SCRIPT, configs.bus.limits)
    frames = list(scheduled_frames(steps, OperatorFrames(FrameIds(configs.bus))))
    with LockstepLoop(configs.arm, configs.control, configs.bus, configs.sim,
                      operator_frames=frames) as loop:
        executive = loop.executive
        while executive.machine.state is not State.RUN:
            if loop.cycle_index > WARMUP_LIMIT_CYCLES:
                raise RuntimeError(f"no RUN after {WARMUP_LIMIT_CYCLES} cycles: "
                                   f"{executive.machine.state.name}")
            loop.step()
        for _ in range(SETTLE_CYCLES):
            loop.step()
        if timer is not None:
            _wrap_sections(executive, timer)
        gc.collect()
        gc.freeze()  # as `--rt` runs do: no collection of the warm-up's objects in the window
        clock = time.thread_time_ns
        samples: list[int] = []
        for _ in range(cycles):
            loop.cycle_index += 1
            now = loop.cycle_index * loop.period_s
            loop.advance_world(now)
            start = clock()
            executive.cycle(now, loop.period_s)
            samples.append(clock() - start)
        gc.unfreeze()
        if executive.machine.state is not State.RUN:
            raise RuntimeError(f"left RUN: {executive.machine.fault_reason.name}")
    return samples


def _wrap_sections(executive: Executive, timer: SectionTimer) -> None:
    """The parts `bench_loop`'s profile run times, here in thread CPU time. The wrappers cost
    a few µs of their own, so the whole cycle reads higher with them than without."""
    for owner, attribute, label in (
            (executive.reader, "drain", "drain + decode (BusReader.drain)"),
            (executive, "_snapshot", "health snapshot"),
            (executive.supervisor, "supervise", "watchdog + state machine"),
            (executive, "_update", "control (targets + update)"),
            (executive.controller, "update", "    controller.update"),
            (executive.controller.inverse, "update", "    inverse statics update"),
            (executive, "_command_frames", "encode commands"),
            (executive.writer, "send_all", "send (BusWriter.send_all)")):
        timer.wrap(owner, attribute, label, clock=time.thread_time)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=3000, help="timed RUN cycles per run")
    parser.add_argument("--runs", type=int, default=1, help="fresh loops, one after another")
    parser.add_argument("--sections", action="store_true",
                        help="also time the cycle's parts (median µs and u per part)")
    args = parser.parse_args(argv)
    print(f"== bench_cycle: Executive.cycle at {RATE_HZ:g} Hz, thread CPU time, "
          f"{args.cycles} RUN cycles per run ==")
    for run in range(1, args.runs + 1):
        timer = SectionTimer() if args.sections else None
        samples = sorted(time_cycles(args.cycles, timer))
        unit = speed_unit_us()
        median = samples[len(samples) // 2] / 1e3
        p99 = samples[min(len(samples) - 1, int(0.99 * len(samples)))] / 1e3
        print(f"  run {run}: median {median:6.1f} µs ({median / unit:5.1f}u)   p99 {p99:6.1f} µs "
              f"({p99 / unit:5.1f}u)   u = {unit:.2f} µs")
        for label, seconds in ({} if timer is None else timer.samples).items():
            part = statistics.median(seconds) * 1e6
            print(f"    {label:36s} {part:6.1f} µs ({part / unit:5.1f}u)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
