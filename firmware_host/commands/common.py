"""Command-line plumbing shared by every `wirearm` command (python-can's `can/cli.py` style).

One option means one thing everywhere: `--arm-config`, `--control-config`, `--bus-config` and
`--sim-config` name the four config files (defaults: the shipped ones, found by
`controller.config.paths.default_config_path`); `--bus` and `--channel` override bus.yaml's
interface (`bus_config_from_args`). Old spellings (`--config` for whichever file a command
took) keep working: `--help` marks them deprecated, and using one raises a
DeprecationWarning naming the new option.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.config import ArmConfig, load_arm_config
from controller.config.paths import default_config_path
from controller.control_config import ControlConfig, load_control_config
from drivers import BusConfig, load_bus_config
from firmware_host.errors import UserError

# The config files a command can take: option kind -> (shipped file, what it holds).
CONFIG_FILES = {
    "arm": ("arm.yaml", "arm model"),
    "control": ("control.yaml", "control loop"),
    "bus": ("bus.yaml", "CAN ids, timing, limits"),
    "sim": ("sim.yaml", "the simulated plant's truth and devices"),
}


@dataclass(frozen=True)
class LoopConfigs:
    arm: ArmConfig
    control: ControlConfig
    bus: BusConfig


class _ConfigPath(argparse.Action):
    """Stores the path; given by an old spelling, warns (DeprecationWarning, so a user's
    stderr keeps its one-line errors; `--help` says it too) which option replaces it."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        if option_string is not None and option_string != self.option_strings[0]:
            warnings.warn(f"{parser.prog}: {option_string} is deprecated here, use "
                          f"{self.option_strings[0]}", DeprecationWarning, stacklevel=2)
        setattr(namespace, self.dest, values)


def add_config_option(parser: Any, kind: str, old_spellings: Sequence[str] = ()) -> None:
    """`--{kind}-config YAML` (dest `{kind}_config`), defaulting to the shipped file;
    `old_spellings` (e.g. `--config`) still work, with a deprecation note."""
    name, what = CONFIG_FILES[kind]
    old = "".join(f"; {spelling} is its deprecated old spelling" for spelling in old_spellings)
    parser.add_argument(f"--{kind}-config", *old_spellings, dest=f"{kind}_config",
                        action=_ConfigPath, type=Path, default=default_config_path(name),
                        metavar="YAML", help=f"{what} (default: configs/{name}){old}")


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """The three configs of the control loop, and the loop rate override."""
    group = parser.add_argument_group("configuration")
    add_config_option(group, "arm", ["--config"])
    add_config_option(group, "control")
    add_config_option(group, "bus")
    group.add_argument("--rate", type=float, metavar="HZ",
                       help="override loop_rate_hz of the control config")


def add_bus_arguments(parser: argparse.ArgumentParser, default_interface: str | None = None,
                      ) -> None:
    """`--bus INTERFACE` and `--channel` (dests `interface`, `channel`), overriding bus.yaml."""
    group = parser.add_argument_group("bus")
    group.add_argument("--bus", dest="interface", default=default_interface, metavar="INTERFACE",
                       help="python-can interface: socketcan, virtual, ... (default: bus.yaml)")
    group.add_argument("--channel", help="can0, vcan0, ... (default: bus.yaml)")


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    """`--bus-config`, with `--bus`/`--channel` (where the command has them) applied."""
    bus = load_bus_config(args.bus_config)
    interface = getattr(args, "interface", None)
    channel = getattr(args, "channel", None)
    if interface or channel:
        bus_section = dataclasses.replace(
            bus.bus, interface=interface or bus.bus.interface, channel=channel or bus.bus.channel)
        bus = dataclasses.replace(bus, bus=bus_section)
    return bus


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
    arm = load_arm_config(args.arm_config)
    control = load_control_config(args.control_config)
    if args.rate is not None:
        from controller.config.schema import load_section

        fields = {f.name: getattr(control, f.name) for f in dataclasses.fields(control)}
        control = load_section(ControlConfig, {**fields, "loop_rate_hz": args.rate},
                               source="--rate")
    return LoopConfigs(arm, control, bus_config_from_args(args))
