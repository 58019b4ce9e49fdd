"""`wirearm monitor`: a live, decoded view of the bus, optionally recorded to a log file.

Every frame is decoded with the same codec the drivers and the plant use; per ID it shows the
frame rate and the latest values, and it counts rejections (unknown ID, bad CRC, counter jumps,
...) by reason. `--duration S --json` makes it a non-interactive tool for tests and scripts.
`--record FILE` writes every received frame through python-can's own loggers (`.blf`, `.asc`,
`.log`, `.csv` by suffix) for replay (`python -m can.player`) and standard tools, or the
decoded frames as MCAP (`.mcap`, the foxglove extra: `firmware_host.apps.foxglove.mcap_bus`).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import can

from drivers.bus import open_bus
from drivers.bus_monitor import DECODERS, BusMonitor
from drivers.config import BusConfig, FrameIds
from drivers.errors import DriverError
from firmware_host.commands.common import (
    add_bus_arguments,
    add_config_option,
    bus_config_from_args,
)
from firmware_host.errors import UserError


def format_report(report: Mapping[str, Any]) -> str:
    lines = [f"{report['frames']} frames in {report['duration_s']} s "
             f"({report['frames_per_s']} /s); rejected: {report['rejected'] or 'none'}"]
    for frame_id, entry in report["ids"].items():
        latest = entry["latest"] or {}
        values = " ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}"
                          for k, v in latest.items())
        lines.append(f"  {frame_id} {entry['name']:<16} {entry['rate_hz']:>8.1f}/s  {values}")
    return "\n".join(lines)


def run_monitor(bus: can.BusABC, monitor: BusMonitor, *, duration_s: float | None,
                refresh_s: float | None = None,
                listeners: tuple[Callable[[can.Message], None], ...] = (),
                on_refresh: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Receive until `duration_s` (None: until Ctrl-C); return the final report."""
    start = time.monotonic()
    next_refresh = start + refresh_s if refresh_s else None
    try:
        while duration_s is None or time.monotonic() - start < duration_s:
            msg = bus.recv(timeout=0.05)  # a tool, not the loop: blocking briefly is fine
            if msg is not None:
                for listener in listeners:
                    listener(msg)
                monitor.observe(msg)
            if next_refresh is not None and on_refresh and time.monotonic() >= next_refresh:
                on_refresh(monitor.report(time.monotonic() - start))
                next_refresh += refresh_s or 0.0
    except KeyboardInterrupt:
        pass  # Ctrl-C ends a live session normally, with the summary
    return monitor.report(time.monotonic() - start)


class _Recorder:
    """A python-can file logger fed frames whose channel is a number or None.

    BLF/ASC store a channel number, and python-can derives it from the digits of a channel
    name: a virtual channel called "rig-70000" would overflow BLF's 16-bit field and stop the
    recording. So only integer channels are kept.
    """

    def __init__(self, path: Path) -> None:
        self._writer = can.Logger(path)

    def __call__(self, msg: can.Message) -> None:
        if not isinstance(msg.channel, int):
            msg = copy.copy(msg)
            msg.channel = None
        self._writer(msg)

    def stop(self) -> None:
        self._writer.stop()


def _recorder(path: Path, config: BusConfig) -> _Recorder | Any:
    if path.suffix.lower() != ".mcap":
        return _Recorder(path)
    from firmware_host.apps.foxglove.mcap_bus import McapBusRecorder

    decoders = {frame_id: (name, DECODERS[name.rstrip("0123456789")])
                for name, frame_id in FrameIds(config).named_ids().items()}
    return McapBusRecorder(path, decoders)


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("monitor", help="live decoded view of the CAN bus",
                                   description=__doc__.split("\n\n")[0] if __doc__ else None)
    add_config_option(parser, "bus", ["--config"])
    add_bus_arguments(parser)
    parser.add_argument("--duration", type=float, help="stop after S seconds (default: Ctrl-C)")
    parser.add_argument("--once", action="store_true",
                        help="print one summary and exit (after --duration, default 1 s)")
    parser.add_argument("--json", action="store_true", help="final summary as one JSON object")
    parser.add_argument("--record", type=Path, metavar="FILE",
                        help="also record every frame (.blf, .asc, .log, .csv; .mcap: decoded)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    config = bus_config_from_args(args)
    interface = config.bus
    duration = args.duration if args.duration is not None else (1.0 if args.once else None)
    if duration is not None and duration <= 0:
        raise UserError(f"--duration must be positive, got {duration}")
    try:
        bus = open_bus(interface)  # no filters: the monitor wants to see everything
    except DriverError as err:
        raise UserError(str(err)) from err
    recorder = _recorder(args.record, config) if args.record else None
    live = not (args.json or args.once)
    try:
        report = run_monitor(
            bus, BusMonitor(config), duration_s=duration, refresh_s=1.0 if live else None,
            listeners=(recorder,) if recorder else (),
            on_refresh=lambda r: print(format_report(r) + "\n", flush=True))
    finally:
        if recorder is not None:
            recorder.stop()
        bus.shutdown()
    print(json.dumps(report) if args.json else format_report(report), file=sys.stdout)
    return 0
