"""Render the DBC description of the frame set from `drivers.layout` (configs/wirearm.dbc).

The committed `configs/wirearm.dbc` is this output for the default `configs/bus.yaml`; a site
with other node IDs renders its own with `render_dbc(load_bus_config(path))`; with `auth.enabled`
the rendering also has the tag frames (Auth, DriveAuth1/2). Tests check that cantools, reading
the DBC, decodes exactly what the codec encodes.
"""

from __future__ import annotations

import enum

from drivers.config import BusConfig, FrameIds
from drivers.layout import (
    AUTH,
    CONTROLLER_COMMAND,
    CRC_SIGNAL_NAME,
    DRIVE_COMMAND,
    DRIVE_STATUS,
    ESTOP,
    HEARTBEAT,
    JOG,
    TARGET,
    TENSION,
    TRUTH_TIP_ANGLE,
    TRUTH_TIP_POSITION,
    Layout,
    Signal,
)
from drivers.wirearm_codec import ControllerCommandKind, DriveControl, DriveState, HeartbeatState

_NODES = ("Controller", "Drive1", "Drive2", "LoadCell1", "LoadCell2", "Operator", "Plant")
_NOBODY = "Vector__XXX"

_SIGNAL_COMMENTS = {
    "counter": "4-bit rolling counter, +1 per frame, wraps 15 -> 0",
    CRC_SIGNAL_NAME: "CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor 0xFF) over ID lo, ID hi, "
                     "then payload bytes before this one",
    "faults": "bits: 0 overcurrent, 1 overtemperature, 2 undervoltage, 3 following error, "
              "4 command timeout (drive watchdog), 5 command rejected",
    "flags": "bits: 0 saturated, 1 sensor fault",
    "accepted_counter": "counter of the last DriveCommand the drive accepted",
    "deadman": "1 while the operator holds the deadman; 0 means rate 0",
    "command": "state machine request; NONE is a no-op that only advances the counter",
    "step": "simulation step number of this truth sample",
    "freshness": "sender's value, +1 per signed frame, from its wall clock in ms (mod 2^32)",
    "tag": "HMAC-SHA256 with the sender's (Auth) or the drive's (DriveAuth) key, 4 bytes",
}


def _frames(ids: FrameIds) -> list[tuple[str, int, Layout, str, str]]:
    """(name, id, layout, transmitter, receivers) for every frame, in priority order."""
    frames = [("EStop", ids.estop, ESTOP, "Operator", "Controller,Drive1,Drive2,Plant")]
    frames += [(f"DriveCommand{i + 1}", f, DRIVE_COMMAND, "Controller", f"Drive{i + 1}")
               for i, f in enumerate(ids.drive_command)]
    frames += [("Jog", ids.jog, JOG, "Operator", "Controller"),
               ("Target", ids.target, TARGET, "Operator", "Controller"),
               ("ControllerCommand", ids.command, CONTROLLER_COMMAND, "Operator", "Controller")]
    frames += [(f"Tension{i + 1}", f, TENSION, f"LoadCell{i + 1}", "Controller")
               for i, f in enumerate(ids.tension)]
    frames += [(f"DriveStatus{i + 1}", f, DRIVE_STATUS, f"Drive{i + 1}", "Controller")
               for i, f in enumerate(ids.drive_status)]
    frames += [("Heartbeat", ids.heartbeat, HEARTBEAT, "Controller", "Drive1,Drive2,Plant"),
               ("TruthTipAngle", ids.truth_tip_angle, TRUTH_TIP_ANGLE, "Plant", _NOBODY),
               ("TruthTipPosition", ids.truth_tip_position, TRUTH_TIP_POSITION, "Plant",
                _NOBODY)]
    if ids.auth:  # the tags, while `auth.enabled`
        frames.append(("Auth", ids.auth[0], AUTH, "Operator", "Controller"))
    frames += [(name, f, AUTH, "Controller", name.replace("DriveAuth", "Drive"))
               for name, f in ids.drive_auth_named().items()]
    return sorted(frames, key=lambda frame: frame[1])


def _signals(layout: Layout) -> list[Signal]:
    signals = list(layout.signals)
    if layout.protected:
        signals.append(Signal(CRC_SIGNAL_NAME, 8 * (layout.dlc - 1), 8))
    return signals


def _sg_line(sig: Signal, receivers: str) -> str:
    sign = "-" if sig.signed else "+"
    low, high = sig.raw_min * sig.scale, sig.raw_max * sig.scale
    return (f' SG_ {sig.name} : {sig.start_bit}|{sig.length}@1{sign} ({sig.scale:.10g},0) '
            f'[{low:.10g}|{high:.10g}] "{sig.unit}" {receivers}')


def _val_line(frame_id: int, signal: str, kind: type[enum.IntEnum]) -> str:
    pairs = " ".join(f'{member.value} "{member.name}"' for member in kind)
    return f"VAL_ {frame_id} {signal} {pairs} ;"


def render_dbc(config: BusConfig) -> str:
    """The DBC text for `config`'s frame IDs."""
    ids = FrameIds(config)
    frames = _frames(ids)
    truth = config.ids.truth_base
    lines = ['VERSION "wirearm 1"', "", "NS_ :", "", "BS_:", "", "BU_: " + " ".join(_NODES), ""]
    for name, frame_id, layout, sender, receivers in frames:
        lines.append(f"BO_ {frame_id} {name}: {layout.dlc} {sender}")
        lines += [_sg_line(sig, receivers) for sig in _signals(layout)]
        lines.append("")
    lines.append(
        f'CM_ "wirearm bus. Priorities: e-stop, commands, sensor data, status/heartbeat. '
        f"IDs 0x{truth:03X}-0x{truth + 15:03X} are the debug/truth range: only a simulated "
        f'plant publishes there, never real hardware, and the controller never receives it.";')
    for _name, frame_id, layout, _, _ in frames:
        protection = " Protected: rolling counter + CRC-8." if layout.protected else ""
        lines.append(f'CM_ BO_ {frame_id} "{layout.doc}.{protection}";')
        lines += [f'CM_ SG_ {frame_id} {sig.name} "{_SIGNAL_COMMENTS[sig.name]}";'
                  for sig in _signals(layout) if sig.name in _SIGNAL_COMMENTS]
    for _name, frame_id, layout, _, _ in frames:
        if layout is DRIVE_COMMAND:
            lines.append(_val_line(frame_id, "control", DriveControl))
        elif layout is DRIVE_STATUS:
            lines.append(_val_line(frame_id, "state", DriveState))
        elif layout is CONTROLLER_COMMAND:
            lines.append(_val_line(frame_id, "command", ControllerCommandKind))
        elif layout is HEARTBEAT:
            lines.append(_val_line(frame_id, "state", HeartbeatState))
    return "\n".join(lines) + "\n"
