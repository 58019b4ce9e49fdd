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
import dataclasses
import enum
import json
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import can

from drivers import (
    wirearm_codec as codec,
)
from drivers.bus import open_bus
from drivers.config import BusConfig, FrameIds
from drivers.errors import DriverError, FrameError
from drivers.frame_supervisor import (
    CounterCheck,
)
from firmware_host.commands.common import (
    add_bus_arguments,
    add_config_option,
    bus_config_from_args,
)
from firmware_host.errors import UserError

_DECODERS: Mapping[str, Callable[[can.Message], Any]] = {
    "EStop": codec.decode_estop, "DriveCommand": codec.decode_drive_command,
    "Jog": codec.decode_jog, "Target": codec.decode_target,
    "ControllerCommand": codec.decode_controller_command, "Tension": codec.decode_tension,
    "DriveStatus": codec.decode_drive_status, "Heartbeat": codec.decode_heartbeat,
    "TruthTipAngle": codec.decode_truth_tip_angle,
    "TruthTipPosition": codec.decode_truth_tip_position,
}


@dataclasses.dataclass
class _IdStats:
    name: str
    count: int = 0
    latest: dict[str, Any] | None = None
    counter: CounterCheck | None = None


class BusMonitor:
    """Decodes and tallies frames; `report(elapsed_s)` is a JSON-ready summary."""

    def __init__(self, config: BusConfig) -> None:
        self._stats: dict[int, _IdStats] = {}
        self._decoders: dict[int, Callable[[can.Message], Any]] = {}
        for name, frame_id in FrameIds(config).named_ids().items():
            self._decoders[frame_id] = _DECODERS[name.rstrip("0123456789")]
            self._stats[frame_id] = _IdStats(name, counter=CounterCheck(
                config.timing.max_counter_step))
        self.rejected: dict[str, int] = {}
        self.frames = 0

    def observe(self, msg: can.Message) -> None:
        self.frames += 1
        reason = self._decode(msg)
        if reason is not None:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _decode(self, msg: can.Message) -> str | None:
        if msg.is_error_frame:
            return "error_frame"
        if msg.is_remote_frame or msg.is_extended_id:
            return "remote_frame" if msg.is_remote_frame else "extended_id"
        stats = self._stats.get(msg.arbitration_id)
        if stats is None:
            stats = self._stats[msg.arbitration_id] = _IdStats("unknown")
        stats.count += 1
        decode = self._decoders.get(msg.arbitration_id)
        if decode is None:
            return "unknown_id"
        try:
            value = decode(msg)
        except FrameError as err:
            return err.reason.value
        stats.latest = _plain(dataclasses.asdict(value))
        counter = getattr(value, "counter", None)
        if counter is not None and stats.counter is not None:
            problem = stats.counter.check(counter, msg.timestamp)
            return None if problem is None else problem.value
        return None

    def report(self, elapsed_s: float) -> dict[str, Any]:
        per_s = 1.0 / elapsed_s if elapsed_s > 0 else 0.0
        return {
            "duration_s": round(elapsed_s, 3), "frames": self.frames,
            "frames_per_s": round(self.frames * per_s, 1),
            "ids": {f"0x{frame_id:03X}": {"name": s.name, "count": s.count,
                                          "rate_hz": round(s.count * per_s, 1),
                                          "latest": s.latest}
                    for frame_id, s in sorted(self._stats.items()) if s.count},
            "rejected": dict(sorted(self.rejected.items())),
        }


def _plain(values: dict[str, Any]) -> dict[str, Any]:
    # Enum and flag values by name ("OVERCURRENT|COMMAND_TIMEOUT"), raw value if unnamed.
    return {k: ((v.name or v.value) if isinstance(v, enum.Enum) else v)
            for k, v in values.items()}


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

    decoders = {frame_id: (name, _DECODERS[name.rstrip("0123456789")])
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
