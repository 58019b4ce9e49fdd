"""What MCAP logging and the live Foxglove server cost the real-time loop.

Run: `python -m benchmarks.bench_foxglove [--seconds S] [--rate HZ] [--repeat N]`. The same
two-process run as `benchmarks.bench_loop` (plant in a forked child, the executive here through
`run_loop`), alternating in one invocation: the CSV writer alone (as `wirearm run`), and the
CSV writer plus the MCAP file and the live server (`--log-format both --foxglove
127.0.0.1:0`, no client connected). Prints lateness and missed deadlines per run; never fails
(this machine is shared: compare the rows of one invocation, not across days).
"""

from __future__ import annotations

import argparse
import multiprocessing
import tempfile
from collections.abc import Sequence
from pathlib import Path

from benchmarks.bench_loop import HEADER, missed_per_10k, row
from benchmarks.loop_harness import (
    WARMUP_LIMIT_S,
    LoopRun,
    _plant_main,
    _run_controller,
    relaxed_configs,
)
from firmware_host.foxglove_telemetry import FoxgloveTelemetry
from firmware_host.mcap_log import TelemetryTee
from firmware_host.telemetry import TelemetryWriter
from sim.ipc_bus import IpcBus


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
    args = parser.parse_args(argv)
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
