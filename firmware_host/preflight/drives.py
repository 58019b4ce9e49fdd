"""The two drives, per protocol: heard or missing, their period, state, faults and position.

What an idle drive (powered, not yet commanded) sends by itself, and so what a listener can
judge: a `wirearm` drive its DriveStatus (the simulated plant at its status rate; a drive that
only answers commands stays silent until commanded); an ODrive its Heartbeat and, if
`encoder_msg_rate_ms` is set, Get_Encoder_Estimates; a CiA 402 drive its boot-up message, a
heartbeat only if 0x1017 is already non-zero, EMCY on a fault, and nothing cyclic until start-up
maps its PDOs: the probe's SDO reads (`sdo.py`) fill in the rest.
"""

from __future__ import annotations

import statistics
import struct

from drivers import codec
from drivers.cia402_codec import (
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
from drivers.cia402_states import State402, state_from_statusword
from drivers.codec import DriveFault, DriveState
from drivers.config import DriveConfig
from drivers.errors import FrameError
from drivers.odrive_codec import (
    AxisState,
    Cmd,
    decode_encoder_estimates,
    describe_axis_error,
    frame_id,
    odrive_id_block,
    rad_from_turns,
)
from drivers.odrive_codec import decode_heartbeat as decode_odrive_heartbeat
from firmware_host.preflight.findings import Finding, error, info, ok, warning
from firmware_host.preflight.rig import STANDSTILL_RAD_S, DeviceResult, RigConfigs, drive_name
from firmware_host.preflight.sdo import NodeProbe
from firmware_host.preflight.streams import counter_findings, decode_findings, period_findings
from firmware_host.preflight.traffic import Traffic, fmt_period

RESET_ADVICE = ("find and remove the cause, then RESET (pendant `r`, or `wirearm jog "
                "--sequence reset`): `wirearm run` clears drive faults on RESET")


def check_drives(traffic: Traffic, rig: RigConfigs, probes: dict[int, NodeProbe] | None,
                 commands_sent: dict[int, list[tuple[float, int]]] | None = None,
                 ) -> DeviceResult:
    """`probes`: SDO answers per CiA 402 node id; `commands_sent`: the probe's DISABLE
    commands per drive index, (time, counter), for drives of our protocol."""
    result = DeviceResult()
    for index, drive in enumerate(rig.bus.drives):
        if drive.protocol == "odrive":
            result.extend(_odrive(traffic, rig, index, drive))
        elif drive.protocol == "cia402":
            probe = None if probes is None else probes.get(drive.node_id)
            result.extend(_cia402(traffic, rig, index, drive, probe, probes is not None))
        else:
            sent = None if commands_sent is None else commands_sent.get(index)
            result.extend(_wirearm(traffic, rig, index, drive, sent))
    return result


def position_findings(device: str, position_rad: float, velocity_rad_s: float | None,
                      rig: RigConfigs) -> list[Finding]:
    """A pulley beyond bus.yaml's plausibility limit makes every frame implausible (stale in
    the run); one within the pulley travel of the limit will get there while tracking."""
    limit = rig.bus.limits.pulley_position_limit_rad
    travel = rig.control.pulley_travel_rad
    findings: list[Finding] = []
    if abs(position_rad) > limit:
        findings.append(error(
            "position-limit", device,
            f"position {position_rad:.3f} rad beyond limits.pulley_position_limit_rad "
            f"({limit:g} rad): every frame would be rejected as implausible (DRIVE_STALE)",
            "re-zero the drive's encoder (or home it), or check gear_ratio/counts_per_rev"))
    elif abs(position_rad) + travel > limit:
        findings.append(warning(
            "position-limit", device,
            f"position {position_rad:.3f} rad: within the pulley travel ({travel:g} rad) of "
            f"limits.pulley_position_limit_rad ({limit:g} rad)",
            "re-zero the drive's encoder before running"))
    if velocity_rad_s is not None and abs(velocity_rad_s) > STANDSTILL_RAD_S:
        findings.append(warning(
            "drive-moving", device,
            f"the pulley turns at {velocity_rad_s:.3f} rad/s before any command",
            "someone else commands the drive, or the arm is moving it: stop and look"))
    return findings


def _wirearm(traffic: Traffic, rig: RigConfigs, index: int, drive: DriveConfig,
             sent: list[tuple[float, int]] | None) -> DeviceResult:
    result = DeviceResult()
    device, ids = drive_name(index), rig.ids
    status_id = ids.drive_status[index]
    result.claimed.add(ids.drive_command[index])  # the controller's: see controller checks
    heard = traffic.heard(status_id)
    label = f"wirearm node {drive.node_id}"
    if heard is None:
        result.node(traffic, status_id, f"DriveStatus{index + 1}", device, "wirearm")
        result.findings.append(error(
            "device-missing", device,
            f"{label}: no DriveStatus on 0x{status_id:03X} in {traffic.duration_s:.1f} s"
            + (f", not even in reply to {len(sent)} DISABLE commands" if sent else ""),
            f"power, CAN_H/CAN_L/GND wiring, bitrate, and the drive's node id against "
            f"drives[{index}].node_id = {drive.node_id}"
            + ("" if sent else "; a drive that only answers commands stays silent until "
               "commanded: --probe sends it DISABLE commands (no motion)")))
        return result
    values, failures = heard.decoded(codec.decode_drive_status, (FrameError,))
    result.findings.extend(decode_findings(failures, heard.count, status_id, device,
                                           "DriveStatus"))
    timing = rig.bus.timing
    result.findings.extend(period_findings(
        traffic, status_id, device, "DriveStatus", timing.drive_stale_after_s,
        "timing.drive_stale_after_s", "DRIVE_STALE"))
    result.findings.extend(counter_findings([v.counter for _, v in values], status_id, device,
                                            "DriveStatus", timing.max_counter_step))
    if not values:
        result.node(traffic, status_id, f"DriveStatus{index + 1}", device, "wirearm")
        return result
    latest = values[-1][1]
    result.node(traffic, status_id, f"DriveStatus{index + 1}", device, "wirearm",
                state=latest.state.name, faults=latest.faults.name or str(int(latest.faults)),
                position_rad=round(latest.position_rad, 6))
    result.findings.append(ok(
        "device-present", device,
        f"{label}: DriveStatus 0x{status_id:03X} every {fmt_period(heard.median_period_s())}, "
        f"{latest.state.name}, faults {latest.faults.name or int(latest.faults)}, "
        f"position {latest.position_rad:.3f} rad"))
    result.findings.extend(_wirearm_state(device, latest))
    if sent:
        result.findings.extend(_echo_findings(device, values, sent, rig, ids.drive_command[index]))
    result.findings.extend(position_findings(device, latest.position_rad,
                                             latest.velocity_rad_s, rig))
    return result


def _wirearm_state(device: str, status: codec.DriveStatus) -> list[Finding]:
    faults = status.faults & ~DriveFault.COMMAND_REJECTED
    if status.state is DriveState.FAULT or faults:
        names = (faults or status.faults).name or str(int(status.faults))
        return [error("drive-fault", device, f"the drive is in FAULT: {names}", RESET_ADVICE)]
    if status.state is DriveState.ENABLED:
        return [error("drive-enabled", device,
                      "the drive is ENABLED before `wirearm run`: someone else commands it",
                      "stop the other controller (see the controller line); `wirearm run` "
                      "must be the only master")]
    findings: list[Finding] = []
    if status.state is DriveState.STARTING:
        findings.append(warning("drive-starting", device, "the drive still reports STARTING",
                                "wait for its power-up, then check again"))
    if status.faults & DriveFault.COMMAND_REJECTED:
        findings.append(warning("commands-rejected", device,
                                "the drive rejects commands (bad CRC or counter) from someone",
                                "another sender on the drive's command id?"))
    return findings


def _echo_findings(device: str, values: list[tuple[float, codec.DriveStatus]],
                   sent: list[tuple[float, int]], rig: RigConfigs,
                   command_id: int) -> list[Finding]:
    """How long the drive takes to show a probe command's counter as `accepted_counter`."""
    latencies = []
    for sent_s, counter in sent:
        echo = next((t for t, v in values if t >= sent_s and v.accepted_counter == counter),
                    None)
        if echo is not None:
            latencies.append(echo - sent_s)
    if not latencies:
        return [error("commands-not-accepted", device,
                      f"the drive never shows the counter of our {len(sent)} DISABLE commands "
                      f"on 0x{command_id:03X} as accepted_counter: it does not take commands",
                      "its command id (node id), or it rejects them (CRC, counter): check "
                      "the drive's firmware and node id")]
    latency_s = statistics.median(latencies)
    window_s = rig.bus.timing.drive_stale_after_s
    if latency_s > window_s:
        return [error("reply-latency", device,
                      f"a command shows in the drive's status {fmt_period(latency_s)} after "
                      f"it is sent, beyond timing.drive_stale_after_s ({fmt_period(window_s)})",
                      "a gateway or bridge in the path, or an overloaded bus: the loop "
                      "would act on stale feedback")]
    return [ok("reply-latency", device,
               f"takes commands: {len(latencies)} of {len(sent)} DISABLE commands answered, "
               f"median {fmt_period(latency_s)}")]


def _odrive(traffic: Traffic, rig: RigConfigs, index: int, drive: DriveConfig) -> DeviceResult:
    result = DeviceResult()
    device, node = drive_name(index), drive.node_id
    heartbeat_id = frame_id(node, Cmd.HEARTBEAT)
    encoder_id = frame_id(node, Cmd.GET_ENCODER_ESTIMATES)
    block = odrive_id_block(node)
    label = f"ODrive node {node} (0x{block[0]:03X}-0x{block[-1]:03X})"
    result.node(traffic, heartbeat_id, "ODrive Heartbeat", device, "odrive")
    result.node(traffic, encoder_id, "ODrive Get_Encoder_Estimates", device, "odrive")
    for other in block:  # commands to the axis from someone else
        if other not in (heartbeat_id, encoder_id) and traffic.heard(other) is not None:
            result.node(traffic, other, f"ODrive cmd 0x{other & 0x1F:02X}", device, "odrive")
            result.findings.append(error(
                "foreign-commands", device,
                f"{label}: command 0x{other & 0x1F:02X} sent to it on 0x{other:03X} by "
                "someone else",
                "another master talks to this ODrive: stop it (odrivetool, a GUI, a script)"))
        result.claimed.add(other)
    beat = traffic.heard(heartbeat_id)
    if beat is None:
        result.findings.append(error(
            "device-missing", device,
            f"{label}: no Heartbeat on 0x{heartbeat_id:03X} in {traffic.duration_s:.1f} s",
            f"power, wiring, bitrate (odrv.can.config.baud_rate), node id "
            f"(axis.config.can.node_id = {node}), and axis.config.can.heartbeat_msg_rate_ms "
            "(0 switches the heartbeat off)"))
        return result
    values, failures = beat.decoded(decode_odrive_heartbeat, (FrameError,))
    result.findings.extend(decode_findings(failures, beat.count, heartbeat_id, device,
                                           "Heartbeat"))
    result.findings.extend(_heartbeat_timing(traffic, heartbeat_id, device, drive, "odrive"))
    if values:
        latest = values[-1][1]
        state = latest.axis_state.name
        result.findings.append(ok("device-present", device,
                                  f"{label}: Heartbeat every "
                                  f"{fmt_period(beat.median_period_s())}, {state}, "
                                  f"axis error {describe_axis_error(int(latest.axis_error))}"))
        result.findings.extend(_odrive_state(device, int(latest.axis_error), latest.axis_state))
    result.findings.extend(_odrive_encoder(traffic, rig, device, drive, encoder_id))
    return result


def _heartbeat_timing(traffic: Traffic, heartbeat_id: int, device: str, drive: DriveConfig,
                      protocol: str) -> list[Finding]:
    """The heartbeat against the drive's `heartbeat_timeout_s` and configured period."""
    heard = traffic.heard(heartbeat_id)
    period_s = None if heard is None else heard.median_period_s()
    if period_s is None:
        return []
    timeout_s, configured_s = drive.heartbeat_timeout_s, drive.heartbeat_period_s
    setting = ("axis.config.can.heartbeat_msg_rate_ms" if protocol == "odrive"
               else "0x1017 (start-up writes it from heartbeat_period_s)")
    findings: list[Finding] = []
    if period_s >= 0.5 * timeout_s:
        severity = error if period_s >= 0.9 * timeout_s else warning
        findings.append(severity(
            "heartbeat-period", device,
            f"Heartbeat every {fmt_period(period_s)} against heartbeat_timeout_s "
            f"{fmt_period(timeout_s)}: "
            + ("jitter alone faults the drive (DRIVE_FAULT, heartbeat lost)"
               if period_s >= 0.9 * timeout_s else "one lost heartbeat faults the drive"),
            f"set {setting} to {configured_s * 1e3:g} ms (heartbeat_period_s), or raise "
            "heartbeat_timeout_s to at least 3 periods"))
    elif abs(period_s - configured_s) > 0.25 * configured_s and protocol == "odrive":
        findings.append(warning(
            "heartbeat-period", device,
            f"Heartbeat every {fmt_period(period_s)}, bus.yaml says heartbeat_period_s "
            f"{fmt_period(configured_s)}",
            f"set {setting} = {configured_s * 1e3:g}, or bus.yaml to what the drive does"))
    return findings


def _odrive_state(device: str, axis_error: int, state: AxisState) -> list[Finding]:
    if axis_error:
        return [error("drive-fault", device,
                      f"axis error {describe_axis_error(axis_error)}",
                      "odrivetool: dump_errors(odrv0) names the cause; " + RESET_ADVICE
                      + " (it sends Clear_Errors)")]
    if state is AxisState.CLOSED_LOOP_CONTROL:
        return [error("drive-enabled", device, "the axis is in CLOSED_LOOP_CONTROL before "
                      "`wirearm run`: someone else enabled it",
                      "set it IDLE (odrivetool: axis0.requested_state = 1); check "
                      "axis.config.startup_closed_loop_control is False")]
    if state is not AxisState.IDLE:
        return [warning("drive-starting", device, f"the axis is in {state.name}, not IDLE",
                        "wait for its start-up sequence or calibration to finish")]
    return []


def _odrive_encoder(traffic: Traffic, rig: RigConfigs, device: str, drive: DriveConfig,
                    encoder_id: int) -> list[Finding]:
    heard = traffic.heard(encoder_id)
    if heard is None:
        return [error("device-missing", device,
                      f"no Get_Encoder_Estimates on 0x{encoder_id:03X}: the controller "
                      "needs them every cycle (DRIVE_STALE)",
                      "set axis.config.can.encoder_msg_rate_ms to the loop period (2 ms "
                      "at 500 Hz), then save_configuration()")]
    values, failures = heard.decoded(decode_encoder_estimates, (FrameError,))
    findings = decode_findings(failures, heard.count, encoder_id, device,
                               "Get_Encoder_Estimates")
    findings.extend(period_findings(
        traffic, encoder_id, device, "Get_Encoder_Estimates",
        rig.bus.timing.drive_stale_after_s, "timing.drive_stale_after_s",
        "DRIVE_STALE (set axis.config.can.encoder_msg_rate_ms)"))
    if values:
        latest = values[-1][1]
        findings.extend(position_findings(
            device, rad_from_turns(latest.position_turns, drive.gear_ratio),
            rad_from_turns(latest.velocity_turns_s, drive.gear_ratio), rig))
    return findings


def _cia402(traffic: Traffic, rig: RigConfigs, index: int, drive: DriveConfig,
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
        findings.extend(_heartbeat_timing(traffic, cob_id, device, drive, "cia402"))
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
            increments, drive.counts_per_rev, drive.gear_ratio), None, rig))
    for answer in probe.failed():
        findings.append(info("sdo-refused", device, f"0x{answer.index:04X}:{answer.subindex} "
                             f"{answer.describe()}"))
    return findings


def _hex(value: int | None) -> str:
    return "?" if value is None else f"0x{value:X}"
