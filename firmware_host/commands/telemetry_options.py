"""The telemetry options of `run`, `demo` and `sim`: log formats, the live Foxglove view, remote
jog. One meaning in every command (docs/telemetry.md).

    --log-format csv|mcap|both   what the run writes (default csv: the CSV as before)
    --mcap PATH                  the MCAP's path (implies mcap when --log-format is not given)
    --foxglove [HOST:]PORT       serve the live view (host 127.0.0.1 unless given)
    --allow-remote-jog           accept jog from Foxglove's Teleop panel (needs --foxglove;
                                 refused while bus.yaml's auth.enabled: its messages are not
                                 authenticated)
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.config import ArmConfig
from controller.control_config import ControlConfig
from controller.statics import TipLoad
from drivers import BusConfig
from firmware_host.apps.foxglove.channels import TELEOP_TOPIC
from firmware_host.apps.foxglove.mcap_log import TelemetryTee
from firmware_host.apps.foxglove.remote_jog import RemoteJog, TeleopListener
from firmware_host.core.telemetry import TelemetrySink, TelemetryWriter
from firmware_host.errors import UserError

LOOPBACK = "127.0.0.1"
LOG_FORMATS = ("csv", "mcap", "both")


def add_telemetry_arguments(parser: argparse.ArgumentParser, *, jog: bool = True,
                            csv: bool = True) -> None:
    """The options; `jog=False` without remote jog, `csv=False` for a program with no CSV
    (`wirearm sim`: only --mcap and --foxglove)."""
    group = parser.add_argument_group("telemetry and Foxglove (the foxglove extra)")
    if csv:
        group.add_argument("--log-format", choices=LOG_FORMATS, default=None,
                           help="csv (default), mcap, or both side by side")
    group.add_argument("--mcap", type=Path, metavar="PATH",
                       help="MCAP log path" + (" (default: the CSV's with .mcap)" if csv else ""))
    group.add_argument("--foxglove", metavar="[HOST:]PORT",
                       help="serve the live view over the Foxglove WebSocket protocol (host "
                       f"{LOOPBACK} unless given; port 0 picks a free one)")
    if jog:
        group.add_argument("--allow-remote-jog", action="store_true",
                           help=f"jog from Foxglove's Teleop panel ({TELEOP_TOPIC}, angular.z "
                           "in rad/s); needs --foxglove; refused with auth.enabled")


def parse_address(text: str) -> tuple[str, int]:
    """[HOST:]PORT -> (host, port); the host is loopback unless given."""
    host, _, port_text = text.rpartition(":")
    host = host.strip("[]") or LOOPBACK
    try:
        port = int(port_text)
    except ValueError:
        raise UserError(f"--foxglove {text}: the port must be a number, got {port_text!r}"
                        ) from None
    if not 0 <= port <= 65535:
        raise UserError(f"--foxglove {text}: the port must be in 0..65535, got {port}")
    return host, port


@dataclass
class Telemetry:
    """What `open_telemetry` built: the sink to hand the executive, and its parts."""

    sink: TelemetrySink | None
    csv: TelemetryWriter | None = None
    foxglove: Any = None   # FoxgloveTelemetry when --mcap/--log-format mcap/--foxglove
    remote_jog: RemoteJog | None = None
    lines: list[str] = field(default_factory=list)  # what was opened, for stderr

    @property
    def log_path(self) -> Path | None:
        """The CSV where one is written, else the MCAP (what `wirearm plot` is given)."""
        if self.csv is not None:
            return self.csv.path
        return None if self.foxglove is None else self.foxglove.mcap_path

    @property
    def dropped(self) -> int:
        """Records lost by the log at `log_path`."""
        log = self.csv if self.csv is not None else self.foxglove
        return 0 if log is None else int(log.dropped)

    def summary(self) -> dict[str, object]:
        """Keys added to a command's JSON summary (docs/telemetry.md)."""
        out: dict[str, object] = {}
        sink = self.foxglove
        if sink is not None and sink.mcap_path is not None:
            out.update({"mcap_path": str(sink.mcap_path), "mcap_dropped": sink.dropped})
        if sink is not None and sink.live_port is not None:
            out["foxglove_port"] = sink.live_port
        if self.remote_jog is not None:
            out["remote_jog"] = self.remote_jog.status()
        return out


def _formats(args: argparse.Namespace) -> tuple[bool, bool]:
    chosen = args.log_format or ("mcap" if args.mcap is not None else "csv")
    return chosen in ("csv", "both"), chosen in ("mcap", "both")


@contextlib.contextmanager
def open_telemetry(args: argparse.Namespace, csv_path: Path | None, *, arm: ArmConfig,
                   control: ControlConfig, bus: BusConfig | None,
                   config_paths: Sequence[Path] = (),
                   metadata: Mapping[str, str] | None = None) -> Iterator[Telemetry]:
    """The sinks the options ask for, closed on exit (also on Ctrl-C or an error)."""
    want_csv, want_mcap = _formats(args)
    if args.mcap is not None and not want_mcap:
        raise UserError(f"--mcap {args.mcap} with --log-format csv: pick mcap or both")
    want_csv = want_csv and csv_path is not None
    address = parse_address(args.foxglove) if args.foxglove else None
    allow_jog = bool(getattr(args, "allow_remote_jog", False))
    if allow_jog and address is None:
        raise UserError("--allow-remote-jog needs --foxglove [HOST:]PORT to jog through")
    if allow_jog and bus is not None and bus.auth.enabled:
        raise UserError("--allow-remote-jog with auth.enabled (bus.yaml): Foxglove's Teleop "
                        "messages carry no tag, so they would bypass the authenticated "
                        "operator frames; remote jog is refused while auth is on "
                        "(docs/safety.md)")
    mcap_path = None
    if want_mcap:
        mcap_path = args.mcap or (csv_path.with_suffix(".mcap") if csv_path else None)
        if mcap_path is None:
            raise UserError("--log-format mcap needs --mcap PATH here")
    result = Telemetry(sink=None)
    with contextlib.ExitStack() as stack:
        sinks: list[TelemetrySink] = []
        if want_csv and csv_path is not None:
            result.csv = stack.enter_context(TelemetryWriter(csv_path))
            sinks.append(result.csv)
        if mcap_path is not None or address is not None:
            from firmware_host.apps.foxglove.telemetry import FoxgloveTelemetry

            listener = None
            if address is not None and bus is not None:
                result.remote_jog = RemoteJog(
                    allowed=allow_jog, jog_rate_limit_rad_s=bus.limits.jog_rate_limit_rad_s,
                    stale_after_s=bus.timing.jog_stale_after_s)
                listener = TeleopListener(result.remote_jog)
            sink = FoxgloveTelemetry(
                arm, mcap_path=mcap_path, server_at=address, listener=listener,
                remote_status=result.remote_jog.status if result.remote_jog else None,
                known_load=TipLoad(control.known_tip_fex_n, control.known_tip_fey_n,
                                   control.known_tip_me_nm),
                attachments=[p for p in config_paths if p.is_file()],
                metadata={"loop_rate_hz": f"{control.loop_rate_hz:g}", **(metadata or {})})
            stack.callback(sink.close)
            result.foxglove = sink
            sinks.append(sink)
            if mcap_path is not None:
                result.lines.append(f"MCAP log: {mcap_path}")
            if address is not None:
                result.lines.append(_listening_line(address[0], sink.live_port, allow_jog))
        result.sink = sinks[0] if len(sinks) == 1 else (TelemetryTee(sinks) if sinks else None)
        for line in result.lines:
            print(f"wirearm: {line}", file=sys.stderr)
        yield result


def _listening_line(host: str, port: int | None, allow_jog: bool | None) -> str:
    where = (f"ws://{host}:{port}" if host in (LOOPBACK, "localhost")
             else f"ws://{host}:{port} -- NOT loopback: reachable from other machines")
    if allow_jog is None:  # the simulator: nothing to jog
        return f"Foxglove live view on {where}"
    jog = (f"remote jog ON ({TELEOP_TOPIC})" if allow_jog
           else "remote jog off (--allow-remote-jog)")
    return f"Foxglove live view on {where}; {jog}"


@contextlib.contextmanager
def open_plant_telemetry(args: argparse.Namespace, arm: ArmConfig,
                         config_paths: Sequence[Path]) -> Iterator[Any]:
    """`wirearm sim`: the plant's truth as MCAP / live (`firmware_host.apps.foxglove.plant`), or
    None when neither is asked for (the plant writes no CSV)."""
    want_mcap = args.mcap is not None
    address = parse_address(args.foxglove) if args.foxglove else None
    if not want_mcap and address is None:
        yield None
        return
    from firmware_host.apps.foxglove.plant import PlantTelemetry

    with PlantTelemetry(arm, mcap_path=args.mcap if want_mcap else None, server_at=address,
                        attachments=[p for p in config_paths if p.is_file()]) as telemetry:
        if want_mcap:
            print(f"wirearm: MCAP log: {args.mcap}", file=sys.stderr)
        if address is not None:
            print(f"wirearm: {_listening_line(address[0], telemetry.live_port, None)}",
                  file=sys.stderr)
        yield telemetry
