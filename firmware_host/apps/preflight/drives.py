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

from drivers import wirearm_codec as codec
from drivers.config import DriveConfig
from drivers.drives.odrive.codec import (
    AxisError,
    AxisState,
    Cmd,
    decode_encoder_estimates,
    describe_axis_error,
    frame_id,
    odrive_id_block,
    rad_from_turns,
)
from drivers.drives.odrive.codec import (
    decode_heartbeat as decode_odrive_heartbeat,
)
from drivers.errors import (
    FrameError,
)
from drivers.wirearm_codec import (
    DriveFault,
    DriveState,
)
from firmware_host.apps.preflight.cia402_checks import (
    check_cia402,
)
from firmware_host.apps.preflight.drive_common import (
    RESET_ADVICE,
    heartbeat_timing,
    position_findings,
)
from firmware_host.apps.preflight.findings import (
    Finding,
    error,
    ok,
    warning,
)
from firmware_host.apps.preflight.rig import (
    DeviceResult,
    RigConfigs,
    drive_name,
)
from firmware_host.apps.preflight.sdo import (
    NodeProbe,
)
from firmware_host.apps.preflight.streams import (
    counter_findings,
    decode_findings,
    period_findings,
)
from firmware_host.apps.preflight.traffic import (
    Traffic,
    fmt_period,
)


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
            result.extend(check_cia402(traffic, rig, index, drive, probe, probes is not None))
        else:
            sent = None if commands_sent is None else commands_sent.get(index)
            result.extend(_wirearm(traffic, rig, index, drive, sent))
    return result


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
    iq_id = frame_id(node, Cmd.GET_IQ)  # the axis's own (torque cross-check), if configured
    block = odrive_id_block(node)
    label = f"ODrive node {node} (0x{block[0]:03X}-0x{block[-1]:03X})"
    result.node(traffic, heartbeat_id, "ODrive Heartbeat", device, "odrive")
    result.node(traffic, encoder_id, "ODrive Get_Encoder_Estimates", device, "odrive")
    for other in block:  # commands to the axis from someone else
        if other not in (heartbeat_id, encoder_id, iq_id) and traffic.heard(other) is not None:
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
    result.findings.extend(heartbeat_timing(traffic, heartbeat_id, device, drive, "odrive"))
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


def _odrive_state(device: str, axis_error: int, state: AxisState) -> list[Finding]:
    if axis_error == AxisError.WATCHDOG_TIMER_EXPIRED and state is AxisState.IDLE:
        # An idle ODrive's CAN watchdog runs out while no controller feeds it: normal before
        # `wirearm run`, which clears it with Clear_Errors before asking for closed loop.
        return [ok("drive-idle-watchdog", device, "idle with WATCHDOG_TIMER_EXPIRED, as an "
                   "ODrive is that nobody commands yet (wirearm run clears it)")]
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
            device, rad_from_turns(latest.position_turns, drive.settings.gear_ratio),
            rad_from_turns(latest.velocity_turns_s, drive.settings.gear_ratio), rig))
    return findings
