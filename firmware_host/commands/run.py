"""`wirearm run`: the controller against real drives and load cells (or vcan0 + `wirearm sim`)."""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
from pathlib import Path
from types import FrameType
from typing import Any

from drivers import BusOpenError, open_bus
from drivers.config import FrameIds
from firmware_host.commands.common import (
    add_bus_arguments,
    add_config_arguments,
    add_realtime_arguments,
    load_loop_configs,
    realtime_cpu,
)
from firmware_host.commands.telemetry_options import add_telemetry_arguments, open_telemetry
from firmware_host.core.executive import CycleReport, Executive
from firmware_host.core.realtime_loop import (
    apply_helper_thread_settings,
    apply_realtime_settings,
    release_realtime_settings,
    run_loop,
)
from firmware_host.core.timing import RealClock
from firmware_host.errors import UserError


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("run", help="run the controller on a CAN bus")
    add_bus_arguments(parser, default_interface=None)
    add_config_arguments(parser)
    parser.add_argument("--duration", type=float, metavar="S",
                        help="stop after S seconds (default: until Ctrl-C)")
    parser.add_argument("--log", type=Path, default=Path("out/run/telemetry.csv"),
                        metavar="CSV", help="telemetry log (default: out/run/telemetry.csv)")
    add_realtime_arguments(parser)
    add_telemetry_arguments(parser)
    parser.add_argument("--json", action="store_true",
                        help="print a JSON summary (timing, final state) at the end")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise UserError(f"--duration must be a positive number of seconds, got {args.duration}")
    cpu = realtime_cpu(args)
    configs = load_loop_configs(args)
    try:
        bus = open_bus(configs.bus.bus, FrameIds(configs.bus).controller_receive_ids())
    except BusOpenError as err:
        raise UserError(str(err)) from err
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        del signum, frame
        stop.set()

    # SIGTERM (systemd, a supervisor, `kill`) stops like Ctrl-C: the loop ends at a cycle
    # boundary and the drives get their hold/disable frames, instead of silence.
    previous = {signum: signal.signal(signum, on_signal)
                for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        paths = (args.arm_config, args.control_config, args.bus_config)
        with open_telemetry(args, args.log, arm=configs.arm, control=configs.control,
                            bus=configs.bus, config_paths=paths,
                            metadata={"command": "run"}) as telemetry:
            remote = telemetry.remote_jog
            executive = Executive(bus, configs.arm, configs.control, configs.bus,
                                  telemetry=telemetry.sink,
                                  remote_jog=remote if remote and remote.allowed else None)
            # After the telemetry thread exists, so only the loop's thread is pinned.
            realtime = apply_realtime_settings(cpu=cpu) if args.rt else None
            if realtime is not None and telemetry.csv is not None:
                # The writer shares the loop's GIL: preempted while holding it, it would hold
                # off the loop for a whole time slice of another process.
                apply_helper_thread_settings(realtime, telemetry.csv.thread_id, cpu,
                                             name="telemetry thread")
            if realtime is not None:
                for line in realtime.lines():
                    print(line, file=sys.stderr)
            try:
                timing = run_loop(executive, RealClock(), configs.control.period_s,
                                  duration_s=args.duration, stop=stop,
                                  on_cycle=_status_printer(configs.control.period_s))
            finally:
                if realtime is not None:
                    release_realtime_settings(realtime)
                executive.shutdown(RealClock().now())
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        bus.shutdown()
    sys.stderr.write("\n")
    summary = {"cycles": timing.cycles, "missed_deadlines": timing.missed_deadlines,
               "final_state": executive.machine.state.name,
               "fault_reason": executive.machine.fault_reason.name,
               "telemetry_path": None if telemetry.log_path is None else str(telemetry.log_path),
               "telemetry_dropped": telemetry.dropped, **telemetry.summary(),
               **{k: v for k, v in timing.summary().items() if k.endswith("_us")},
               "rejections": executive.rejections(RealClock().now())}
    print(json.dumps(summary) if args.json else
          "\n".join(f"{key}: {value}" for key, value in summary.items()))
    return 0


def _status_printer(period_s: float) -> Any:
    every = max(1, round(0.25 / period_s))

    def show(report: CycleReport) -> None:
        if round(report.time_s / period_s) % every:
            return
        tensions = " ".join("--" if t is None else f"{t:5.2f}" for t in report.tension_n)
        sys.stderr.write(f"\r{report.state.name:12s} fault {report.fault.name:18s} "
                         f"T {tensions} N")
        sys.stderr.flush()

    return show
