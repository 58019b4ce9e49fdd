"""Ids nobody in the configuration owns, who might send them, and the bus-level frames.

An unexpected id is often a configured device on the wrong node id: a DriveStatus, Tension,
ODrive or CANopen heartbeat of the right kind at another node, while the configured one is
missing. That pairing is reported as `wrong-node-id` on the device, with both ids.
"""

from __future__ import annotations

import can

from drivers.drives.odrive.codec import Cmd, split_frame_id
from drivers.errors import FrameError
from drivers.wirearm_codec import (
    decode_tension,
)
from firmware_host.apps.preflight.findings import (
    Finding,
    error,
    info,
    warning,
)
from firmware_host.apps.preflight.rig import (
    DeviceResult,
    RigConfigs,
    cell_name,
    drive_name,
)
from firmware_host.apps.preflight.traffic import (
    Traffic,
)

# SocketCAN error classes (linux/can/error.h), in the error frame's id.
_ERROR_CLASSES = {0x001: "TX timeout", 0x002: "lost arbitration", 0x004: "controller problem",
                  0x008: "protocol violation", 0x010: "transceiver status", 0x020: "no ACK",
                  0x040: "bus-off", 0x080: "bus error", 0x100: "restarted"}


def who_might_send(frame_id: int, dlc: int, rig: RigConfigs) -> str:
    """Candidates for an id, by the predefined sets of the protocols on a wirearm bus."""
    ids, node = rig.bus.ids, frame_id & 0x7F
    guesses: list[str] = []
    if ids.drive_status_base < frame_id <= ids.drive_status_base + 15 and dlc == 8:
        guesses.append(f"a wirearm drive at node {frame_id - ids.drive_status_base}")
    if ids.tension_base < frame_id <= ids.tension_base + 15 and dlc == 6:
        guesses.append(f"a load cell at node {frame_id - ids.tension_base}")
    if ids.drive_command_base < frame_id <= ids.drive_command_base + 15 and dlc == 8:
        guesses.append(f"a controller commanding drive node {frame_id - ids.drive_command_base}")
    canopen = {0x000: "NMT (a CANopen master)", 0x080: "SYNC (a CANopen master)"}
    if frame_id in canopen:
        guesses.append(canopen[frame_id])
    elif node:
        function = {0x080: "EMCY", 0x180: "TPDO1", 0x280: "TPDO2", 0x380: "TPDO3",
                    0x480: "TPDO4", 0x200: "RPDO1 (to it, from a master)", 0x300: "RPDO2",
                    0x580: "SDO response", 0x600: "SDO request (to it, from a master)",
                    0x700: "NMT heartbeat/boot-up"}.get(frame_id & 0x780)
        if function is not None:
            guesses.append(f"CANopen node {node} {function}")
    odrive_node, cmd = split_frame_id(frame_id)
    if cmd in (Cmd.HEARTBEAT, Cmd.GET_ENCODER_ESTIMATES) and dlc == 8:
        guesses.append(f"ODrive node {odrive_node} {Cmd(cmd).name}")
    return " or ".join(guesses) if guesses else "no protocol of this project uses it"


def _wrong_node(frame_id: int, dlc: int, rig: RigConfigs,
                missing: set[str]) -> tuple[str, str] | None:
    """(device, what) if `frame_id` looks like a missing configured device at another node."""
    ids = rig.bus.ids
    for index, drive in enumerate(rig.bus.drives):
        device = drive_name(index)
        if device not in missing:
            continue
        if drive.protocol == "wirearm" and dlc == 8 and \
                ids.drive_status_base < frame_id <= ids.drive_status_base + 15:
            return device, f"a wirearm drive answers as node {frame_id - ids.drive_status_base}"
        odrive_node, cmd = split_frame_id(frame_id)
        if drive.protocol == "odrive" and cmd == Cmd.HEARTBEAT and dlc == 8:
            return device, f"an ODrive sends its heartbeat as node {odrive_node}"
        if drive.protocol == "cia402" and frame_id & 0x780 == 0x700 and dlc == 1:
            return device, f"a CANopen node {frame_id & 0x7F} sends heartbeats"
    for index, _ in enumerate(rig.bus.load_cell_node_ids):
        device = cell_name(index)
        if device in missing and dlc == 6 and ids.tension_base < frame_id <= ids.tension_base + 15:
            return device, f"a load cell sends Tension as node {frame_id - ids.tension_base}"
    return None


def check_unexpected(traffic: Traffic, rig: RigConfigs, claimed: set[int],
                     missing: set[str]) -> DeviceResult:
    result = DeviceResult()
    for frame_id, heard in sorted(traffic.by_id.items()):
        if frame_id in claimed:
            continue
        dlc = heard.dlcs.most_common(1)[0][0]
        result.node(traffic, frame_id, "unexpected", f"0x{frame_id:03X}", "unknown")
        guess = _wrong_node(frame_id, dlc, rig, missing)
        if guess is not None and guess[0] not in {f.device for f in result.findings}:
            device, what = guess
            result.findings.append(error(
                "wrong-node-id", device,
                f"{device} is not heard at its configured node, but {what} (0x{frame_id:03X}"
                f"{_crc_note(heard.frames[0], frame_id)})",
                "set the device's node id to the configured one, or bus.yaml to the "
                "device's: one of the two is wrong"))
            continue
        result.findings.append(warning(
            "unexpected-id", f"0x{frame_id:03X}",
            f"{heard.count} frames, DLC {dlc}, every "
            f"{_period_text(heard.median_period_s())}: not in the configuration; "
            f"{who_might_send(frame_id, dlc, rig)}",
            "a device on the wrong node id, another master, or a device bus.yaml does not "
            "know: identify it before running"))
    return result


def _crc_note(msg: can.Message, frame_id: int) -> str:
    del frame_id
    if len(msg.data) != 6:
        return ""
    try:
        decode_tension(msg)
    except FrameError:
        return ", its CRC fails there too"
    return ""


def _period_text(period_s: float | None) -> str:
    return "n/a" if period_s is None else f"{period_s * 1e3:.1f} ms"


def check_bus_frames(traffic: Traffic) -> list[Finding]:
    """Error frames (their classes), and frames of kinds the controller refuses."""
    findings: list[Finding] = []
    if traffic.error_frames:
        classes: dict[str, int] = {}
        for _, msg in traffic.error_frames:
            for bit, name in _ERROR_CLASSES.items():
                if msg.arbitration_id & bit:
                    classes[name] = classes.get(name, 0) + 1
        summary = ", ".join(f"{name} {count}" for name, count in classes.items()) or "no class"
        bus_off = "bus-off" in classes
        findings.append(error(
            "bus-off" if bus_off else "error-frames", "bus",
            f"{len(traffic.error_frames)} error frames ({summary})",
            "termination: 120 ohm at both ends (about 60 ohm between CAN_H and CAN_L with "
            "the power off); then the bitrate of every node, CAN_L/CAN_H swapped, GND, stub "
            "lengths" + ("; after bus-off the interface needs restart-ms or a down/up"
                         if bus_off else "")))
    kinds = [(traffic.extended_frames, "extended-id"), (traffic.remote_frames, "remote"),
             (traffic.fd_frames, "CAN FD")]
    for count, kind in kinds:
        if count:
            findings.append(warning(
                "foreign-frames", "bus", f"{count} {kind} frames: the controller refuses them",
                "another protocol shares this bus (J1939, a tool, CAN FD nodes): find it"))
    if not traffic.by_id and not traffic.error_frames:
        findings.append(error(
            "no-traffic", "bus", f"nothing heard in {traffic.duration_s:.1f} s",
            "devices powered? interface at the right bitrate? wiring and termination? "
            "(a CiA 402-only rig is silent: use --probe)"))
    return findings


def probe_note(probed: bool) -> list[Finding]:
    if probed:
        return [info("probed", "bus", "probe: SDO reads of 0x1000, 0x1018, 0x603F, 0x6041, "
                     "0x6064 from each CiA 402 drive (nothing written), DISABLE commands to "
                     "each drive of our protocol (no enable, no motion)")]
    return []
