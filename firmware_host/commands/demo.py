"""`wirearm demo`: controller and simulated plant together on the embedded virtual bus.

`--json` prints one JSON object (keys documented in docs/controller.md; a public contract).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

from drivers import BusConfig
from drivers.config import DRIVE_PROTOCOLS
from drivers.drives.registry import (
    drive_protocol,
)
from firmware_host.apps.demo import (
    DEMO_SCRIPT,
    DemoSettings,
    run_demo,
    summarize,
)
from firmware_host.apps.plot import (
    plot_telemetry,
)
from firmware_host.commands.common import (
    add_config_arguments,
    add_config_option,
    add_realtime_arguments,
    load_loop_configs,
    realtime_cpu,
)
from firmware_host.commands.telemetry_options import add_telemetry_arguments, open_telemetry
from firmware_host.core.executive import CycleReport
from firmware_host.errors import UserError
from sim.config import load_sim_config
from sim.faults import FaultSpec, fault_kinds, parse_fault

STATUS_INTERVAL_S = 0.25


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "demo", help="closed loop with the simulated plant on the virtual bus (no hardware)")
    parser.add_argument("--duration", type=float, default=14.0, metavar="S",
                        help="seconds to run (default 14: the whole scripted sequence)")
    parser.add_argument("--lockstep", action="store_true",
                        help="run plant and controller on one simulated clock (deterministic)")
    parser.add_argument("--json", action="store_true", help="print one JSON summary object")
    parser.add_argument("--inject", action="append", default=[], metavar="FAULT[@T]",
                        help="inject a plant fault, e.g. wire-break@8 (repeatable); kinds: "
                        + ", ".join(fault_kinds()))
    parser.add_argument("--script", type=Path, metavar="FILE",
                        help="jog script instead of the built-in sequence (wirearm jog syntax)")
    parser.add_argument("--no-weight", action="store_true",
                        help="do not hang the 10 g tip weight at t = 6 s")
    parser.add_argument("--no-feedback", action="store_true",
                        help="feedforward only (to see what the feedback buys)")
    parser.add_argument("--drive", choices=DRIVE_PROTOCOLS, default=None,
                        help="motor drive protocol for both drives (default: bus.yaml); the "
                        "plant emulates it")
    add_realtime_arguments(parser)
    parser.add_argument("--out", type=Path, default=Path("out/demo"), metavar="DIR",
                        help="telemetry.csv and demo.png go here (default: out/demo)")
    parser.add_argument("--no-plot", action="store_true", help="skip the PNG")
    add_config_option(parser, "sim")
    add_config_arguments(parser)
    add_telemetry_arguments(parser)
    parser.set_defaults(func=run)


def _settings(args: argparse.Namespace) -> DemoSettings:
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise UserError(f"--duration must be a positive number of seconds, got {args.duration}")
    faults: list[FaultSpec] = []
    for text in args.inject:
        try:
            faults.append(parse_fault(text))
        except ValueError as err:
            raise UserError(f"--inject {text}: {err}") from err
    script = DEMO_SCRIPT
    if args.script is not None:
        try:
            script = args.script.read_text(encoding="utf-8")
        except OSError as err:
            raise UserError(f"--script {args.script}: {err.strerror}") from err
    base = DemoSettings()
    return DemoSettings(duration_s=args.duration, lockstep=args.lockstep, faults=tuple(faults),
                        script=script, tip_weight=None if args.no_weight else base.tip_weight,
                        realtime_settings=args.rt, realtime_cpu=realtime_cpu(args))


def run(args: argparse.Namespace) -> int:
    settings = _settings(args)
    configs = load_loop_configs(args)
    control = configs.control
    if args.no_feedback:
        control = dataclasses.replace(control, feedback_enabled=False)
    sim_config = load_sim_config(args.sim_config)
    bus_config = configs.bus if args.drive is None else with_drive_protocol(configs.bus,
                                                                           args.drive)
    log_path = args.out / "telemetry.csv"
    show_status = not args.json or sys.stderr.isatty()
    status = _StatusLine(enabled=show_status)
    paths = (args.arm_config, args.control_config, args.bus_config, args.sim_config)
    with open_telemetry(args, log_path, arm=configs.arm, control=control, bus=bus_config,
                        config_paths=paths, metadata={"command": "demo"}) as telemetry:
        remote = telemetry.remote_jog
        result = run_demo(settings, configs.arm, control, bus_config, sim_config,
                          telemetry=telemetry.sink, on_cycle=status.update,
                          remote_jog=remote if remote and remote.allowed else None)
    status.finish()
    summary = summarize(result, settings)
    summary["drive"] = bus_config.drives[0].protocol
    summary["telemetry_path"] = None if telemetry.log_path is None else str(telemetry.log_path)
    summary["telemetry_dropped"] = telemetry.dropped
    summary.update(telemetry.summary())
    if not args.no_plot and telemetry.log_path is not None:
        summary["plot_path"] = str(plot_telemetry(telemetry.log_path, args.out / "demo.png"))
    if args.json:
        print(json.dumps(summary))
    else:
        _print_table(summary)
    return 0


def with_drive_protocol(bus: BusConfig, protocol: str) -> BusConfig:
    """Both drives on `protocol`, at node ids that fit beside our frames (re-validated)."""
    node_ids = drive_protocol(protocol).default_node_ids
    first, second = (drive.on_protocol(protocol, node)
                     for drive, node in zip(bus.drives, node_ids, strict=True))
    drives = (first, second)
    candidate = dataclasses.replace(bus, drives=drives)
    for key, value, allowed in candidate.validate():
        raise UserError(f"--drive {protocol}: {key} = {value}: {allowed}")
    return candidate


class _StatusLine:
    """A live one-line status on stderr, a few times a second."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._next_s = 0.0
        self._start_s: float | None = None

    def update(self, report: CycleReport, truth_rad: float) -> None:
        if not self.enabled:
            return
        if self._start_s is None:
            self._start_s = report.time_s
        elapsed = report.time_s - self._start_s
        if elapsed < self._next_s:
            return
        self._next_s = elapsed + STATUS_INTERVAL_S
        output = report.output
        tensions = " ".join("  --  " if t is None else f"{t:5.2f}" for t in report.tension_n)
        target = "  --  " if output is None else f"{math.degrees(output.target_tip_angle_rad):6.1f}"
        line = (f"t {elapsed:6.2f} s  {report.state.name:12s} target {target} deg  "
                f"truth {math.degrees(truth_rad):6.1f} deg  T {tensions} N  "
                f"fault {report.fault.name}")
        sys.stderr.write("\r" + line[:118].ljust(118))
        sys.stderr.flush()

    def finish(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def _print_table(summary: dict[str, Any]) -> None:
    def value(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        if isinstance(v, list):
            return ", ".join(value(x) for x in v)
        return "--" if v is None else str(v)

    rows = [
        ("mode", summary["mode"]), ("cycles (in RUN)", f"{summary['cycles']} "
                                                       f"({summary['run_cycles']})"),
        ("final state", summary["final_state"]),
        ("tension RMS error T1, T2 (N)", summary["tension_rms_error_n"]),
        ("tension chatter T1, T2 (N)", summary.get("tension_chatter_n")),
        ("tip angle RMS error vs truth (rad)", summary["tip_angle_rms_error_rad"]),
        ("tip angle max error vs truth (rad)", summary["tip_angle_max_error_rad"]),
        ("tip estimate error vs truth, RMS / mean (rad)",
         [summary["tip_estimate_rms_error_rad"], summary["tip_estimate_mean_error_rad"]]),
        ("max measured tension (N)", summary["max_tension_n"]),
        ("missed deadlines", summary["missed_deadlines"]),
    ]
    for key in ("lateness_median_us", "lateness_p99_us", "lateness_max_us",
                "compute_median_us", "compute_p99_us"):
        if key in summary:
            rows.append((key.replace("_", " "), summary[key]))
    for key in ("plant_ticks", "plant_missed_ticks", "plant_tick_median_us",
                "process_stalls", "process_stall_max_ms", "fault_injected", "fault_reason",
                "fault_detected_after_ms", "realtime_verdict"):
        if key in summary:
            rows.append((key.replace("_", " "), summary[key]))
    rows += [("telemetry", summary["telemetry_path"]), ("plot", summary.get("plot_path"))]
    width = max(len(name) for name, _ in rows)
    for name, v in rows:
        print(f"{name.ljust(width)}  {value(v)}")
