"""`build_report`: the heard frames (+ the interface, + the probe) against the rig, one report.

Pure: no bus, no clock, no subprocess. `firmware_host.commands.check` listens, probes and
reads `ip`, then calls this; tests call it with recorded frames and chosen timestamps.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from drivers.busload import HEARTBEAT_RATE_HZ, bus_load, classic_frame_bits
from drivers.layout import DRIVE_COMMAND, HEARTBEAT
from firmware_host.apps.preflight.drives import check_drives
from firmware_host.apps.preflight.findings import Finding, Report, error, ok, warning
from firmware_host.apps.preflight.interface import LinkState, link_findings
from firmware_host.apps.preflight.rig import DeviceResult, RigConfigs
from firmware_host.apps.preflight.sdo import NodeProbe
from firmware_host.apps.preflight.sensors import (
    check_controller,
    check_load_cells,
    check_operator,
    check_truth,
)
from firmware_host.apps.preflight.traffic import Heard, Traffic, collect
from firmware_host.apps.preflight.unexpected import check_bus_frames, check_unexpected, probe_note

LOAD_WARNING_PERCENT = 50.0  # the usual ceiling for bounded latency on classic CAN
LOAD_ERROR_PERCENT = 80.0  # an error frame and its retransmission then push past deadlines
# Frames a CiA 402 drive adds per cycle once started (TPDO1 6 bytes, TPDO2 6), and the
# controller's own per cycle per protocol: DriveCommand 8, RPDO1 6, Set_Input_Pos 8.
_STARTED_DRIVE_BYTES = {"cia402": (6, 6)}  # TPDO1, TPDO2 (with 0x6077)
_COMMAND_BYTES = {"wirearm": DRIVE_COMMAND.dlc, "cia402": 6, "odrive": 8}


def build_report(frames: Iterable[Heard], start_s: float, end_s: float, rig: RigConfigs, *,
                 probes: dict[int, NodeProbe] | None = None,
                 commands_sent: dict[int, list[tuple[float, int]]] | None = None,
                 link: LinkState | None = None, link_problem: str = "",
                 interface: str = "socketcan", channel: str = "") -> Report:
    """Everything heard between `start_s` and `end_s` (probe traffic included), judged.

    `probes`: the SDO answers per CiA 402 node id (None: no probe was made);
    `commands_sent`: the probe's DISABLE commands per wirearm drive index. `link`: the
    socketcan interface's state (None with `link_problem` saying why, on socketcan only).
    """
    traffic = collect(frames, start_s, end_s)
    probed = probes is not None or commands_sent is not None
    findings: list[Finding] = []
    link_json = _interface_json(interface, channel, link, link_problem)
    if interface == "socketcan":
        if link is None:
            findings.append(error("interface-missing", "interface",
                                  f"{channel}: {link_problem or 'no such interface'}",
                                  "check the adapter is plugged in and its driver loaded "
                                  "(dmesg, `ip link`); docs/hardware.md"))
            return Report(tuple(findings), interface=link_json, listen_s=end_s - start_s,
                          probed=probed, could_not_look=True)
        link_lines, could_look = link_findings(link, rig.bus.bus.bitrate)
        findings.extend(link_lines)
        if not could_look:
            return Report(tuple(findings), interface=link_json, listen_s=end_s - start_s,
                          probed=probed, could_not_look=True)
    devices = DeviceResult()
    for part in (check_drives(traffic, rig, probes, commands_sent),
                 check_load_cells(traffic, rig),
                 check_operator(traffic, rig), check_controller(traffic, rig),
                 check_truth(traffic, rig)):
        devices.extend(part)
    missing = {f.device for f in devices.findings
               if f.code in ("device-missing", "device-unconfirmed")}
    unexpected = check_unexpected(traffic, rig, devices.claimed, missing)
    wrong = {f.device for f in unexpected.findings if f.code == "wrong-node-id"}
    # A device found at another node id replaces its plain "missing" line.
    devices.findings = [f for f in devices.findings
                        if not (f.device in wrong
                                and f.code in ("device-missing", "device-unconfirmed"))]
    devices.extend(unexpected)
    findings.extend(check_bus_frames(traffic))
    findings.extend(probe_note(probed))
    bitrate = link.bitrate if link is not None and link.bitrate else rig.bus.bus.bitrate
    load, load_findings = bus_load_findings(traffic, rig, bitrate)
    findings.extend(load_findings)
    findings.extend(devices.findings)
    return Report(tuple(findings), nodes=tuple(sorted(devices.nodes, key=lambda n: n["id"])),
                  bus_load=load, interface=link_json, listen_s=round(end_s - start_s, 3),
                  probed=probed)


def controller_bits_per_s(rig: RigConfigs) -> float:
    """What `wirearm run` adds to an idle rig's traffic: its commands every cycle (and the
    SYNC), the TPDOs a started CiA 402 drive answers with, its 10 Hz heartbeat."""
    rate = rig.control.loop_rate_hz
    per_cycle = 0
    protocols = [d.protocol for d in rig.bus.drives]
    for protocol in protocols:
        per_cycle += classic_frame_bits(_COMMAND_BYTES[protocol])
        per_cycle += sum(classic_frame_bits(n) for n in _STARTED_DRIVE_BYTES.get(protocol, ()))
    if "cia402" in protocols:
        per_cycle += classic_frame_bits(0)  # SYNC
    return rate * per_cycle + HEARTBEAT_RATE_HZ * classic_frame_bits(HEARTBEAT.dlc)


def bus_load_findings(traffic: Traffic, rig: RigConfigs,
                      bitrate: int) -> tuple[dict[str, Any], list[Finding]]:
    """Measured load (worst-case stuffing, as docs/bus.md), the planned loop's, and the
    projection: what was heard plus what `wirearm run` will add."""
    measured = traffic.bits / traffic.duration_s
    projected = measured + controller_bits_per_s(rig)
    planned = bus_load(rig.control.loop_rate_hz, bitrate)
    percent = 100.0 / bitrate
    load = {"bitrate": bitrate,
            "frames_per_s": round(traffic.data_frames / traffic.duration_s, 1),
            "measured_bits_per_s": round(measured),
            "measured_percent": round(measured * percent, 2),
            "loop_rate_hz": rig.control.loop_rate_hz,
            "expected_percent": round(planned.percent_of_bitrate, 2),
            "projected_percent": round(projected * percent, 2)}
    text = (f"bus load {load['measured_percent']:.1f} % heard ({load['frames_per_s']:g} "
            f"frames/s at {bitrate} bit/s, worst-case stuffing); with `wirearm run` at "
            f"{rig.control.loop_rate_hz:g} Hz about {load['projected_percent']:.1f} % "
            f"(docs/bus.md plans {load['expected_percent']:.1f} % for our protocol)")
    advice = ("lower loop_rate_hz (control.yaml) or the devices' own rates (status, "
              "encoder, heartbeat), or a higher bitrate; see docs/bus.md")
    if projected * percent > LOAD_ERROR_PERCENT:
        return load, [error("bus-load", "bus", text, advice)]
    if projected * percent > LOAD_WARNING_PERCENT:
        return load, [warning("bus-load", "bus", text, advice)]
    return load, [ok("bus-load", "bus", text)]


def _interface_json(interface: str, channel: str, link: LinkState | None,
                    problem: str) -> dict[str, Any]:
    state = link.to_json() if link is not None else None
    return {"interface": interface, "channel": channel, "link": state,
            "problem": problem or None}
