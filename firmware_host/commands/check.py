"""`wirearm check`: pre-flight of the bus and its devices before the first `wirearm run`.

    wirearm check [--bus socketcan --channel can0] [--listen S] [--probe] [--json]
                  [--bus-config YAML] [--control-config YAML] [--config YAML]

Listens for `--listen` seconds (and with `--probe` reads identity and state of each CiA 402
drive by SDO, reads only, and sends DISABLE commands to drives of our protocol to time their
answer: nothing that enables or moves), then prints one line per finding and
a verdict. Exit code: 0 ready, 1 not ready, 2 could not look (no interface, interface down, the
bus would not open, a bad config). The JSON keys are documented in docs/hardware.md.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import can

from drivers import BusOpenError, open_bus
from firmware_host.apps.preflight import Report, RigConfigs, build_report
from firmware_host.apps.preflight.findings import error
from firmware_host.apps.preflight.interface import LinkState, read_link_state
from firmware_host.apps.preflight.listen import listen, probe_cia402, probe_wirearm
from firmware_host.apps.preflight.sdo import NodeProbe
from firmware_host.apps.preflight.traffic import Heard
from firmware_host.commands.common import add_bus_arguments, add_config_arguments, load_loop_configs
from firmware_host.errors import UserError

DEFAULT_LISTEN_S = 2.0


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "check", help="pre-flight: is the bus and every configured device ready for run?",
        description=__doc__.split("\n\n")[0] if __doc__ else None)
    add_bus_arguments(parser, default_interface=None)
    add_config_arguments(parser)
    parser.add_argument("--listen", type=float, default=DEFAULT_LISTEN_S, metavar="S",
                        help=f"listening window in seconds (default {DEFAULT_LISTEN_S:g})")
    parser.add_argument("--probe", action="store_true",
                        help="also read each CiA 402 drive's identity and state by SDO "
                        "(reads only: no NMT, no PDO) and send DISABLE commands to drives of "
                        "our protocol (no enable, no motion)")
    parser.add_argument("--json", action="store_true",
                        help="print the report as one JSON object (docs/hardware.md)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not (args.listen > 0 and math.isfinite(args.listen)):
        raise UserError(f"--listen must be a positive number of seconds, got {args.listen}")
    configs = load_loop_configs(args)
    rig = RigConfigs(configs.bus, configs.control, configs.arm)
    report = check_bus(rig, listen_s=args.listen, probe=args.probe)
    print(json.dumps(report.to_json()) if args.json else report.text())
    return report.verdict.exit_code


def check_bus(rig: RigConfigs, *, listen_s: float, probe: bool) -> Report:
    """Look at the configured bus: the interface first (socketcan), then listen and probe."""
    interface = rig.bus.bus
    link: LinkState | None = None
    problem = ""
    if interface.interface == "socketcan":
        link, problem = read_link_state(interface.channel)
        if link is None or not link.up:
            return build_report([], 0.0, 0.0, rig, link=link, link_problem=problem,
                                interface=interface.interface, channel=interface.channel)
    try:
        bus = open_bus(interface)  # no filters: check wants to hear every id
    except BusOpenError as err:
        return Report((error("bus-open-failed", "interface", str(err),
                             "check --bus/--channel and the adapter (docs/hardware.md)"),),
                      could_not_look=True, listen_s=0.0, probed=probe)
    try:
        start = time.time()
        heard = listen(bus, listen_s)
        probes, sent = None, None
        if probe:
            probes, sent = _probe(bus, rig, heard)
        end = time.time()
    finally:
        bus.shutdown()
    return build_report(heard, start, end, rig, probes=probes, commands_sent=sent, link=link,
                        interface=interface.interface, channel=interface.channel)


def _probe(bus: can.BusABC, rig: RigConfigs, heard: list[Heard],
           ) -> tuple[dict[int, NodeProbe], dict[int, list[tuple[float, int]]] | None]:
    """SDO reads of the CiA 402 drives; DISABLE commands to our protocol's drives, unless
    another controller was heard (it commands them: ours would fight its commands)."""
    drives = rig.bus.drives
    cia402 = [d.node_id for d in drives if d.protocol == "cia402"]
    timeout = max((d.settings.sdo_timeout_s for d in drives if d.protocol == "cia402"),
                  default=0.3)
    probes, more = probe_cia402(bus, cia402, timeout)
    heard.extend(more)
    ids = rig.ids
    others = {ids.heartbeat, *ids.drive_command}
    if any(msg.arbitration_id in others for _, msg in heard):
        return probes, None
    ours = {i: ids.drive_command[i] for i, d in enumerate(drives) if d.protocol == "wirearm"}
    if not ours:
        return probes, None
    sent, more = probe_wirearm(bus, ours)
    heard.extend(more)
    return probes, sent
