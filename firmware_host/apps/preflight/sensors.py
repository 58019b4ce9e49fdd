"""Load cells, the pendant, e-stops, another controller and a simulated plant's truth frames.

Load cells are judged before any motion, with the wires slack: a reading far from zero is a
wrong tare, a wrong scale or a wire that is already loaded, and the pretension would start from
it. "Far" is half the arm's `pretension_n` (a warning: an arm whose own weight bends it
sideways loads one wire by a fraction of a newton) and the whole `pretension_n` (an error: the
cell alone would read the pretension reached).
"""

from __future__ import annotations

import statistics

from drivers import wirearm_codec as codec
from drivers.errors import FrameError
from drivers.wirearm_codec import (
    HeartbeatState,
    TensionFlag,
)
from firmware_host.apps.preflight.findings import (
    Finding,
    error,
    info,
    ok,
    warning,
)
from firmware_host.apps.preflight.rig import (
    DeviceResult,
    RigConfigs,
    cell_name,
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


def check_load_cells(traffic: Traffic, rig: RigConfigs) -> DeviceResult:
    result = DeviceResult()
    for index, node in enumerate(rig.bus.load_cell_node_ids):
        result.extend(_load_cell(traffic, rig, index, node))
    return result


def _load_cell(traffic: Traffic, rig: RigConfigs, index: int, node: int) -> DeviceResult:
    result = DeviceResult()
    device, frame_id = cell_name(index), rig.ids.tension[index]
    heard = traffic.heard(frame_id)
    if heard is None:
        result.node(traffic, frame_id, f"Tension{index + 1}", device, "wirearm")
        result.findings.append(error(
            "device-missing", device,
            f"load cell node {node}: no Tension on 0x{frame_id:03X} in "
            f"{traffic.duration_s:.1f} s",
            f"power and wiring of the cell's amplifier, its bitrate and node id against "
            f"load_cell_node_ids[{index}] = {node}"))
        return result
    values, failures = heard.decoded(codec.decode_tension, (FrameError,))
    timing = rig.bus.timing
    findings = result.findings
    findings.extend(decode_findings(failures, heard.count, frame_id, device, "Tension"))
    findings.extend(period_findings(traffic, frame_id, device, "Tension",
                                    timing.tension_stale_after_s,
                                    "timing.tension_stale_after_s", "LOADCELL_STALE"))
    findings.extend(counter_findings([v.counter for _, v in values], frame_id, device,
                                     "Tension", timing.max_counter_step))
    if not values:
        result.node(traffic, frame_id, f"Tension{index + 1}", device, "wirearm")
        return result
    tensions = [v.tension_n for _, v in values]
    mean_n = statistics.fmean(tensions)
    result.node(traffic, frame_id, f"Tension{index + 1}", device, "wirearm",
                tension_n=round(mean_n, 4), flags=values[-1][1].flags.name or "NONE")
    findings.append(ok("device-present", device,
                       f"load cell node {node}: Tension 0x{frame_id:03X} every "
                       f"{fmt_period(heard.median_period_s())}, {mean_n:+.3f} N"))
    flagged = _flags(device, [v.flags for _, v in values])
    # A flagged value is meaningless (saturated, sensor fault): the flag is the finding.
    findings.extend(flagged or tension_findings(device, mean_n, rig))
    return result


def _flags(device: str, flags: list[TensionFlag]) -> list[Finding]:
    raised = TensionFlag.NONE
    for flag in flags:
        raised |= flag
    if raised & TensionFlag.SENSOR_FAULT:
        return [error("loadcell-fault", device, "the cell reports SENSOR_FAULT (amplifier or "
                      "ADC): its value is meaningless (LOADCELL_FAULT)",
                      "check the bridge wiring and the amplifier's supply; replace the cell")]
    if raised & TensionFlag.SATURATED:
        return [error("loadcell-saturated", device, "the cell reports SATURATED with the "
                      "wires slack (LOADCELL_FAULT at once)",
                      "an overloaded or miswired bridge, or the amplifier's gain/range is "
                      "wrong for the cell")]
    return []


def tension_findings(device: str, mean_n: float, rig: RigConfigs) -> list[Finding]:
    """A reading far from zero before any motion (the wires should be slack)."""
    limits, pretension_n = rig.bus.limits, rig.arm.pretension_n
    if not limits.tension_min_n <= mean_n <= limits.tension_max_n:
        return [error("tension-implausible", device,
                      f"reads {mean_n:+.3f} N, outside limits [{limits.tension_min_n:g}, "
                      f"{limits.tension_max_n:g}] N: every frame is rejected (LOADCELL_STALE)",
                      "tare the cell and check its scale (N per count)")]
    if abs(mean_n) >= pretension_n:
        return [error("tension-offset", device,
                      f"reads {mean_n:+.3f} N with the wires slack, beyond the pretension "
                      f"({pretension_n:g} N): the pretension would start from a wrong zero",
                      "slacken the wire and look; tare the cell; check its scale and sign")]
    if abs(mean_n) > 0.5 * pretension_n:
        return [warning("tension-offset", device,
                        f"reads {mean_n:+.3f} N before any motion, more than half the "
                        f"pretension ({pretension_n:g} N) from zero",
                        "with the wires slack it should read ~0 (an arm hanging sideways "
                        "loads one wire a little): tare the cell, or the wire is taut")]
    return []


def check_operator(traffic: Traffic, rig: RigConfigs) -> DeviceResult:
    """The pendant's jog stream against the deadman window, and any e-stop pressed."""
    result = DeviceResult()
    ids, timing = rig.ids, rig.bus.timing
    for frame_id, name in ((ids.target, "Target"), (ids.command, "ControllerCommand")):
        result.node(traffic, frame_id, name, "pendant", "wirearm")
    result.findings.extend(_estop(traffic, rig, result))
    heard = traffic.heard(ids.jog)
    result.node(traffic, ids.jog, "Jog", "pendant", "wirearm")
    if heard is None:
        result.findings.append(warning(
            "pendant-missing", "pendant",
            f"no Jog frames on 0x{ids.jog:03X}: no pendant, so no jogging, no RESET/RUN "
            "from it and no pendant e-stop",
            "start `wirearm jog` (it sends Jog at 50 Hz while it runs); a hardware e-stop "
            "that removes motor power is needed in any case"))
        return result
    values, failures = heard.decoded(codec.decode_jog, (FrameError,))
    result.findings.extend(decode_findings(failures, heard.count, ids.jog, "pendant", "Jog"))
    result.findings.extend(period_findings(
        traffic, ids.jog, "pendant", "Jog", timing.jog_stale_after_s,
        "timing.jog_stale_after_s (the deadman window)",
        "a released deadman, and JOG_LOST while jogging"))
    result.findings.extend(counter_findings([v.counter for _, v in values], ids.jog,
                                            "pendant", "Jog", timing.max_counter_step))
    if values:
        result.findings.append(ok("device-present", "pendant",
                                  f"Jog 0x{ids.jog:03X} every "
                                  f"{fmt_period(heard.median_period_s())}"))
        if values[-1][1].deadman:
            result.findings.append(warning(
                "deadman-held", "pendant", "the deadman is held before `wirearm run`",
                "release it: the arm should not jog the moment the loop reaches RUN"))
    return result


def _estop(traffic: Traffic, rig: RigConfigs, result: DeviceResult) -> list[Finding]:
    frame_id = rig.ids.estop
    result.node(traffic, frame_id, "EStop", "pendant", "wirearm")
    heard = traffic.heard(frame_id)
    if heard is None:
        return []
    values, failures = heard.decoded(codec.decode_estop, (FrameError,))
    findings = decode_findings(failures, heard.count, frame_id, "pendant", "EStop")
    latest: dict[int, bool] = {}
    for _, estop in values:
        latest[estop.source_node] = estop.stop
    pressed = sorted(node for node, stop in latest.items() if stop)
    if pressed:
        findings.append(error("estop-pressed", "pendant",
                              f"e-stop pressed by node(s) {pressed}: the controller goes to "
                              "ESTOP and refuses RESET while it is pressed",
                              "release it (pendant `x`) once the rig is safe"))
    return findings


def check_controller(traffic: Traffic, rig: RigConfigs) -> DeviceResult:
    """Another controller on the bus: its heartbeat, or commands to our drives."""
    result = DeviceResult()
    ids = rig.ids
    result.node(traffic, ids.heartbeat, "Heartbeat", "controller", "wirearm")
    commands = [f for f in ids.drive_command if traffic.heard(f) is not None]
    for frame_id in ids.drive_command:
        result.node(traffic, frame_id, "DriveCommand", "controller", "wirearm")
    heard = traffic.heard(ids.heartbeat)
    state = ""
    if heard is not None:
        values, _ = heard.decoded(codec.decode_heartbeat, (FrameError,))
        if values:
            beat = values[-1][1]
            states = {s.value: s.name for s in HeartbeatState}
            name = states.get(beat.state, str(beat.state))
            state = f" (state {name}, fault code {beat.fault_code})"
    if heard is not None or commands:
        what = ", ".join([f"heartbeat 0x{ids.heartbeat:03X}" if heard else "",
                          *(f"DriveCommand 0x{f:03X}" for f in commands)]).strip(", ")
        result.findings.append(error(
            "controller-running", "controller",
            f"a controller is already on this bus{state}: {what}",
            "`wirearm run` would be a second master: stop the other one (check is for an "
            "idle rig)"))
    return result


def check_truth(traffic: Traffic, rig: RigConfigs) -> DeviceResult:
    """Truth frames exist only in simulation: say so, they are not a real device."""
    result = DeviceResult()
    base = rig.bus.ids.truth_base
    heard = [f for f in range(base, base + 16) if traffic.heard(f) is not None]
    for frame_id in range(base, base + 16):
        result.node(traffic, frame_id, "Truth", "sim", "wirearm")
    if heard:
        result.findings.append(info(
            "simulated-plant", "sim",
            f"truth frames on {', '.join(f'0x{f:03X}' for f in heard)}: this is a simulated "
            "plant (`wirearm sim`), not a rig"))
    return result
