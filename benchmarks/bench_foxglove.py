"""What MCAP logging and the live Foxglove server cost the real-time loop.

Run: `python -m benchmarks.bench_foxglove [--seconds S] [--rate HZ] [--repeat N] [--timer]`.
`--timer`: instead, a bare timer loop (bench_loop's `run_bare`) recording a synthetic record
each cycle into no sink, the CSV writer, or the Foxglove sink (MCAP + server) with and without
its GIL hand-over: the lateness the sink's thread alone adds, without the plant's noise.

Default: the same
two-process run as `benchmarks.bench_loop` (plant in a forked child, the executive here through
`run_loop`), alternating in one invocation: the CSV writer alone (as `wirearm run`), and the
CSV writer plus the MCAP file and the live server (`--log-format both --foxglove
127.0.0.1:0`, no client connected). Prints lateness and missed deadlines per run; never fails
(this machine is shared: compare the rows of one invocation, not across days).
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.bench_loop import HEADER, missed_per_10k, row
from benchmarks.loop_harness import (
    WARMUP_LIMIT_S,
    LoopRun,
    _plant_main,
    _run_controller,
    relaxed_configs,
)
from firmware_host.apps.foxglove.mcap_log import TelemetryTee
from firmware_host.apps.foxglove.telemetry import FoxgloveTelemetry
from firmware_host.core.telemetry import TelemetryWriter
from firmware_host.core.timing import DeadlineSchedule, RealClock
from sim.ipc_bus import IpcBus


def _record(time_s: float) -> tuple[float | int | str, ...]:
    wave = math.sin(2.0 * time_s)
    return (time_s, 1e-5, 6e-5, "RUN", 0, 0.3 * wave, 0.3 * wave, math.nan,
            3.0 + wave, 2.0, 3.0 + wave, 2.0, 0.1 * wave, -0.1 * wave, 0.1 * wave, -0.1 * wave,
            0.1, -0.1, 0.0, 0.0, 0, 0.3 * wave)


def timer_run(name: str, sink: Any, rate_hz: float, seconds: float) -> str:
    clock = RealClock()
    schedule = DeadlineSchedule(clock, 1.0 / rate_hz)
    end = clock.now() + seconds
    cpu0 = time.process_time()
    while (deadline := schedule.wait_next()) < end:
        if sink is not None:
            sink.record(_record(deadline))
    cpu = (time.process_time() - cpu0) / seconds
    late = np.asarray(schedule.timing.lateness_s) * 1e6
    dropped = 0 if sink is None else sink.dropped
    return (f"{name:<30} {len(late):>6} {np.median(late):7.1f} {np.percentile(late, 99):8.1f} "
            f"{np.max(late):8.0f} {schedule.timing.missed_deadlines:>6} {cpu:5.0%} {dropped:>5}")


def timer_runs(rate_hz: float, seconds: float, repeat: int) -> None:
    from controller.config import load_arm_config
    from firmware_host.apps.foxglove.telemetry import YIELD_EVERY_S

    arm = load_arm_config(Path(__file__).resolve().parent.parent / "configs" / "arm.yaml")
    print(f"{'sink':<30} {'cycles':>6} {'late µs med':>7} {'p99':>8} {'max':>8} {'missed':>6} "
          f"{'CPU':>5} {'drop':>5}")
    for _ in range(repeat):
        print(timer_run("none", None, rate_hz, seconds))
        with tempfile.TemporaryDirectory() as folder:
            with TelemetryWriter(Path(folder) / "t.csv") as csv:
                print(timer_run("csv", csv, rate_hz, seconds))
            for label, every in (("mcap + live, GIL hand-over", YIELD_EVERY_S),
                                 ("mcap + live, no hand-over", math.inf)):
                sink = FoxgloveTelemetry(arm, mcap_path=Path(folder) / f"{every}.mcap",
                                         server_at=("127.0.0.1", 0))
                sink.yield_every_s = every
                try:
                    print(timer_run(label, sink, rate_hz, seconds))
                finally:
                    sink.close()


def run_once(rate_hz: float, seconds: float, foxglove: bool) -> LoopRun:
    configs = relaxed_configs(rate_hz)
    run = LoopRun("csv + mcap + live" if foxglove else "csv only", rate_hz)
    context = multiprocessing.get_context("fork")
    controller_bus, plant_bus = IpcBus.pair()
    stop_plant = context.Event()
    receive, send = context.Pipe(duplex=False)
    child = context.Process(target=_plant_main, daemon=True, args=(
        plant_bus, controller_bus, configs, WARMUP_LIMIT_S + seconds + 5.0, stop_plant, send,
        False))
    child.start()
    plant_bus.shutdown()
    send.close()
    try:
        with tempfile.TemporaryDirectory() as folder:
            csv = TelemetryWriter(Path(folder) / "telemetry.csv")
            sinks: list[TelemetryWriter | FoxgloveTelemetry] = [csv]
            if foxglove:
                sinks.append(FoxgloveTelemetry(configs.arm, mcap_path=Path(folder) / "t.mcap",
                                               server_at=("127.0.0.1", 0)))
            try:
                _run_controller(configs, controller_bus, TelemetryTee(sinks),  # type: ignore[arg-type]
                                run, seconds, False, False, None)
            finally:
                for sink in sinks:
                    sink.close()
            run.telemetry_dropped = max(sink.dropped for sink in sinks)
    finally:
        stop_plant.set()
        if receive.poll(10.0):
            run.plant = receive.recv()
        child.join(10.0)
        if child.is_alive():
            child.kill()
            child.join()
        controller_bus.shutdown()
    return run


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--repeat", type=int, default=1, help="pairs of runs, alternating")
    parser.add_argument("--timer", action="store_true",
                        help="bare timer loop + sink only (see the module doc)")
    args = parser.parse_args(argv)
    if args.timer:
        timer_runs(args.rate, args.seconds, args.repeat)
        return 0
    runs = []
    for _ in range(args.repeat):
        for foxglove in (False, True):
            runs.append(run_once(args.rate, args.seconds, foxglove))
    print(HEADER)
    for run in runs:
        print(row(run))
    for run in runs:
        every, outside, stalls = missed_per_10k(run)
        print(f"  {run.name}: missed/10k {every:.1f} ({outside:.1f} outside {stalls} stalls), "
              f"telemetry dropped {run.telemetry_dropped}, ended in {run.final_state}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
