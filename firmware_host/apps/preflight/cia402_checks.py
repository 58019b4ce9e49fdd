"""A CiA 402 drive before start-up: boot-up, heartbeat, EMCY, stray PDOs, and the probe's SDO
reads (device type, identity, error code, statusword, position)."""

from __future__ import annotations

import struct

from drivers.config import DriveConfig
from drivers.drives.cia402.codec import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    SDO_RESPONSE_BASE,
    TPDO1_BASE,
    TPDO2_BASE,
    NmtState,
    decode_emcy,
    decode_heartbeat,
    describe_emcy,
    rad_from_increments,
)
from drivers.drives.cia402.states import State402, state_from_statusword
from drivers.errors import FrameError
from firmware_host.apps.preflight.drive_common import (
    RESET_ADVICE,
    heartbeat_timing,
    position_findings,
)
from firmware_host.apps.preflight.findings import Finding, error, info, ok, warning
from firmware_host.apps.preflight.rig import DeviceResult, RigConfigs, drive_name
from firmware_host.apps.preflight.sdo import NodeProbe
from firmware_host.apps.preflight.streams import decode_findings
from firmware_host.apps.preflight.traffic import Traffic


def check_cia402(traffic: Traffic, rig: RigConfigs, index: int, drive: DriveConfig,
            probe: NodeProbe | None, probed: bool) -> DeviceResult:
    result = DeviceResult()
    device, node = drive_name(index), drive.node_id
    label = f"CiA 402 node {node}"
    ids = {"Heartbeat": HEARTBEAT_BASE + node, "EMCY": EMCY_BASE + node,
           "TPDO1": TPDO1_BASE + node, "TPDO2": TPDO2_BASE + node,
           "SDO response": SDO_RESPONSE_BASE + node}
    for name, cob_id in ids.items():
        result.node(traffic, cob_id, name, device, "cia402")
    heard = [name for name, cob_id in ids.items() if traffic.heard(cob_id) is not None]
    result.findings.extend(_nmt(traffic, device, drive, ids["Heartbeat"]))
    result.findings.extend(_emcy(traffic, device, ids["EMCY"]))
    if any(name.startswith("TPDO") for name in heard):
        result.findings.append(warning(
            "pdo-before-start", device, f"{label}: PDOs flow before our start-up",
            "another CANopen master (SYNC, NMT start) runs this drive: stop it"))
    if probe is not None and probe.answered:
        result.findings.extend(_probe_findings(device, label, probe, drive, rig))
    elif probe is not None and probe.send_error:
        result.findings.append(error(
            "probe-send-failed", device, f"{label}: the SDO request could not be sent "
            f"({probe.send_error})",
            "no other node acknowledges our frames (no ACK: wiring, termination, bitrate), "
            "or the transmit queue is full"))
    elif probed:
        result.findings.append(error(
            "device-missing", device, f"{label}: no answer to SDO reads of 0x1000",
            f"power, wiring, bitrate and the drive's node id against drives[{index}]."
            f"node_id = {node} (set on the drive: DIP switches, its tool, or LSS)"))
    elif not heard:
        result.findings.append(error(
            "device-unconfirmed", device,
            f"{label}: nothing heard in {traffic.duration_s:.1f} s (a CiA 402 drive with "
            "heartbeat 0x1017 = 0 stays silent until configured)",
            "run `wirearm check --probe` to ask it by SDO (reads only)"))
    else:
        result.findings.append(ok("device-present", device,
                                  f"{label}: heard ({', '.join(heard)}); --probe reads its "
                                  "identity and state"))
    return result


def _nmt(traffic: Traffic, device: str, drive: DriveConfig, cob_id: int) -> list[Finding]:
    heard = traffic.heard(cob_id)
    if heard is None:
        return []
    values, failures = heard.decoded(decode_heartbeat, (FrameError,))
    findings = decode_findings(failures, heard.count, cob_id, device, "NMT heartbeat")
    states = [state for _, state in values]
    if NmtState.BOOT_UP in states:
        findings.append(info("boot-up", device, "boot-up message heard: the drive just "
                             "powered up or reset"))
    cyclic = [s for s in states if s is not NmtState.BOOT_UP]
    if cyclic and cyclic[-1] is NmtState.OPERATIONAL:
        findings.append(warning("nmt-operational", device,
                                "NMT OPERATIONAL before our start-up: another master started "
                                "it", "stop the other master; start-up puts it through "
                                "pre-operational again"))
    if len(cyclic) > 3:
        findings.extend(heartbeat_timing(traffic, cob_id, device, drive, "cia402"))
    return findings


def _emcy(traffic: Traffic, device: str, cob_id: int) -> list[Finding]:
    heard = traffic.heard(cob_id)
    if heard is None:
        return []
    values, _ = heard.decoded(decode_emcy, (FrameError, struct.error))
    if not values or values[-1][1].error_code == 0:
        return []
    emcy = values[-1][1]
    return [error("drive-fault", device,
                  f"EMCY 0x{emcy.error_code:04X} ({describe_emcy(emcy.error_code)}), error "
                  f"register 0x{emcy.error_register:02X}", RESET_ADVICE)]


def _probe_findings(device: str, label: str, probe: NodeProbe, drive: DriveConfig,
                    rig: RigConfigs) -> list[Finding]:
    findings: list[Finding] = []
    if probe.duplicated():
        findings.append(error("duplicate-node", device,
                              f"{label}: two answers to one SDO request: two nodes share "
                              f"node id {probe.node_id}",
                              "give each drive its own node id"))
    device_type = probe.value(0x1000)
    if device_type is not None and device_type & 0xFFFF != 402:
        findings.append(error("device-type", device,
                              f"{label}: device type 0x{device_type:08X} is not CiA 402",
                              "another device has this node id: check every node's id"))
    identity = [probe.value(0x1018, sub) for sub in (1, 2, 3, 4)]
    findings.append(ok("device-present", device,
                       f"{label}: device type {_hex(device_type)}, vendor {_hex(identity[0])}, "
                       f"product {_hex(identity[1])}, revision {_hex(identity[2])}, serial "
                       f"{_hex(identity[3])}"))
    error_code = probe.value(0x603F)
    if error_code:
        findings.append(error("drive-fault", device,
                              f"error code 0x603F = 0x{error_code:04X} "
                              f"({describe_emcy(error_code)})", RESET_ADVICE))
    statusword = probe.value(0x6041)
    if statusword is not None:
        state = state_from_statusword(statusword)
        if state in (State402.FAULT, State402.FAULT_REACTION_ACTIVE) and not error_code:
            findings.append(error("drive-fault", device,
                                  f"statusword 0x{statusword:04X}: {state.value}",
                                  RESET_ADVICE))
        elif state is State402.OPERATION_ENABLED:
            findings.append(error("drive-enabled", device,
                                  "statusword shows operation enabled before `wirearm run`",
                                  "another master runs this drive: stop it"))
    position = probe.value(0x6064)
    if position is not None:
        increments = position - (1 << 32) if position & 0x80000000 else position
        findings.extend(position_findings(device, rad_from_increments(
            increments, drive.settings.counts_per_rev, drive.settings.gear_ratio), None, rig))
    for answer in probe.failed():
        findings.append(info("sdo-refused", device, f"0x{answer.index:04X}:{answer.subindex} "
                             f"{answer.describe()}"))
    return findings


def _hex(value: int | None) -> str:
    return "?" if value is None else f"0x{value:X}"
