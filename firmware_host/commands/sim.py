"""`wirearm sim`: the simulated plant (drives, load cells, arm) in real time on a bus.

    wirearm sim --bus socketcan --channel vcan0 [--config configs/sim.yaml] [--duration S]
                [--scenario SCENARIO.yaml] [--inject wire-break@3 ...]

Runs until `--duration` (default: until Ctrl-C). A status line every `--status-interval` s on
stderr; a one-line summary at the end. For closed-loop tests in one process use the lock-step
harness `sim.lockstep.LockstepBus` instead.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from controller.config import load_yaml
from drivers.bus import open_bus
from drivers.config import BusConfig
from drivers.errors import BusOpenError
from firmware_host.commands.common import add_bus_arguments, add_config_option, bus_config_from_args
from firmware_host.commands.telemetry_options import (
    add_telemetry_arguments,
    open_plant_telemetry,
)
from firmware_host.errors import UserError
from sim.config import ScenarioConfig, SimConfig, load_sim_config
from sim.faults import fault_kinds, parse_fault
from sim.plant import Plant
from sim.realtime import run_realtime


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "sim", help="simulated plant: drives, load cells and arm physics on a CAN bus")
    add_bus_arguments(parser)
    add_config_option(parser, "bus")
    add_config_option(parser, "sim", ["--config"])
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (default: run until interrupted)")
    parser.add_argument("--scenario", type=Path, default=None, metavar="YAML",
                        help="scenario file (tip_loads, faults) replacing the config's")
    parser.add_argument("--inject", action="append", default=[], metavar="FAULT[@T]",
                        help="add a fault, e.g. wire-break@3 (kinds: "
                        + ", ".join(fault_kinds()) + ")")
    parser.add_argument("--status-interval", type=float, default=1.0, metavar="S",
                        help="seconds between status lines on stderr (0: none)")
    add_telemetry_arguments(parser, jog=False, csv=False)
    parser.set_defaults(func=run_sim)


def build_plant(args: argparse.Namespace, bus_config: BusConfig) -> Plant:
    config: SimConfig = load_sim_config(args.sim_config)
    if args.scenario is not None:
        config = dataclasses.replace(config, scenario=load_yaml(ScenarioConfig, args.scenario))
    faults = [*config.scenario.fault_specs(), *(parse_fault(text) for text in args.inject)]
    return Plant(config, bus_config, faults=faults)


def run_sim(args: argparse.Namespace) -> int:
    if args.duration is not None and not args.duration > 0.0:
        raise UserError(f"--duration must be > 0 s, got {args.duration}")
    bus_config = bus_config_from_args(args)
    interface = bus_config.bus
    plant = build_plant(args, bus_config)
    try:
        bus = open_bus(interface, receive_ids=plant.ids.plant_receive_ids())
    except BusOpenError as err:
        raise UserError(str(err)) from err
    printer = _StatusPrinter(args.status_interval)
    print(f"wirearm sim: {interface.interface}:{interface.channel}, faults: "
          + (", ".join(str(f) for f in plant.faults) or "none"), file=sys.stderr)
    try:
        with open_plant_telemetry(args, plant.config.arm,
                                  (args.sim_config, args.bus_config)) as telemetry:
            def on_tick(ticked: Plant) -> None:
                printer(ticked)
                if telemetry is not None:
                    telemetry.observe(ticked)

            stats = run_realtime(plant, bus, duration_s=args.duration, on_tick=on_tick)
    finally:
        bus.shutdown()
    print(f"wirearm sim: {stats.ticks} ticks, {stats.overruns} overruns "
          f"({stats.missed_ticks} ticks missed), {stats.frames_in} frames in, "
          f"{stats.frames_out} out, {stats.send_errors} send errors, "
          f"{plant.unconverged_steps} unconverged solves")
    return 0


class _StatusPrinter:
    """One status line per interval of plant time."""

    def __init__(self, interval_s: float) -> None:
        self.interval_s = interval_s
        self.next_s = interval_s

    def __call__(self, plant: Plant) -> None:
        if self.interval_s <= 0.0 or plant.time_s < self.next_s:
            return
        self.next_s += self.interval_s
        truth = plant.truth()
        states = "/".join(d.state.name for d in plant.drives)
        print(f"t={truth.time_s:7.2f} s  tip {truth.tip.angle_rad:+.4f} rad  "
              f"T_cell {truth.cell_tension_n[0]:6.2f} {truth.cell_tension_n[1]:6.2f} N  "
              f"drives {states}", file=sys.stderr)
