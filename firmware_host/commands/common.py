"""Arguments and config loading shared by `run`, `demo` and friends."""

from __future__ import annotations

import argparse
import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path

from controller.config import ArmConfig, load_arm_config
from controller.config.paths import shipped_root
from controller.control_config import ControlConfig, load_control_config
from drivers import BusConfig, load_bus_config
from firmware_host.errors import UserError

CONFIG_DIR = shipped_root() / "configs"


@dataclass(frozen=True)
class LoopConfigs:
    arm: ArmConfig
    control: ControlConfig
    bus: BusConfig


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("configuration")
    group.add_argument("--config", type=Path, default=CONFIG_DIR / "arm.yaml", metavar="YAML",
                       help="arm model (default: configs/arm.yaml)")
    group.add_argument("--control-config", type=Path, default=CONFIG_DIR / "control.yaml",
                       metavar="YAML", help="control loop (default: configs/control.yaml)")
    group.add_argument("--bus-config", type=Path, default=CONFIG_DIR / "bus.yaml",
                       metavar="YAML", help="CAN ids, timing, limits (default: configs/bus.yaml)")
    group.add_argument("--rate", type=float, metavar="HZ",
                       help="override loop_rate_hz of the control config")


def add_bus_arguments(parser: argparse.ArgumentParser, default_interface: str | None) -> None:
    group = parser.add_argument_group("bus")
    group.add_argument("--bus", dest="interface", default=default_interface, metavar="INTERFACE",
                       help="python-can interface: socketcan, virtual, ... (default: bus.yaml)")
    group.add_argument("--channel", help="can0, vcan0, ... (default: bus.yaml)")


def add_realtime_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("real-time settings")
    group.add_argument("--rt", action="store_true",
                       help="apply SCHED_FIFO, mlockall, a 0 us wake-up latency request and "
                       "gc.freeze where permitted (each reported)")
    group.add_argument("--cpu", type=int, metavar="N",
                       help="with --rt, pin the control loop's thread to CPU N (the "
                       "telemetry thread keeps the process's CPUs)")


def realtime_cpu(args: argparse.Namespace) -> int | None:
    """The --cpu asked for, checked against the CPUs this process may use."""
    if args.cpu is None:
        return None
    if not args.rt:
        raise UserError(f"--cpu {args.cpu} needs --rt")
    allowed = sorted(os.sched_getaffinity(0))
    if args.cpu not in allowed:
        raise UserError(f"--cpu must be one of the CPUs this process may use {allowed}, "
                        f"got {args.cpu}")
    cpu: int = args.cpu
    return cpu


def load_loop_configs(args: argparse.Namespace) -> LoopConfigs:
    """Load and check the three configs, applying command-line overrides (re-validated)."""
    arm = load_arm_config(args.config)
    control = load_control_config(args.control_config)
    if args.rate is not None:
        from controller.config.schema import load_section

        fields = {f.name: getattr(control, f.name) for f in dataclasses.fields(control)}
        control = load_section(ControlConfig, {**fields, "loop_rate_hz": args.rate},
                               source="--rate")
    bus = load_bus_config(args.bus_config)
    interface = getattr(args, "interface", None)
    channel = getattr(args, "channel", None)
    if interface is not None or channel is not None:
        bus_section = dataclasses.replace(
            bus.bus, interface=interface or bus.bus.interface, channel=channel or bus.bus.channel)
        bus = dataclasses.replace(bus, bus=bus_section)
    return LoopConfigs(arm, control, bus)
