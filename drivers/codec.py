"""Pure encode/decode of every wirearm frame: the single source of the frame layouts.

Used by the drivers, the simulated plant and the monitor. No state and no clock: encoders take
the frame ID (from `drivers.config.FrameIds`) and a frame value, decoders take a `can.Message`
and return the value or raise `FrameError` with a `RejectReason`. Counters are plain 4-bit ints;
`next_counter` advances one. Layouts are in `drivers.layout`; `configs/wirearm.dbc` describes
the same bits for standard CAN tools.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import TypeVar

import can

from drivers.errors import FrameEncodeError, FrameError
from drivers.health import RejectReason
from drivers.layout import (
    CONTROLLER_COMMAND,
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
    pack,
    unpack,
)

COUNTER_MODULO = 16
E = TypeVar("E", bound=enum.IntEnum)


def next_counter(counter: int) -> int:
    """The rolling counter after `counter` (4 bits, wraps 15 -> 0)."""
    return (counter + 1) % COUNTER_MODULO


class DriveControl(enum.IntEnum):
    DISABLE = 0
    ENABLE = 1  # track position_setpoint_rad with velocity_ff_rad_s feedforward
    FAULT_RESET = 2  # clear latched faults; the drive stays disabled


class DriveState(enum.IntEnum):
    DISABLED = 0
    ENABLED = 1
    FAULT = 2
    STARTING = 3


class DriveFault(enum.IntFlag):
    NONE = 0
    OVERCURRENT = 1
    OVERTEMPERATURE = 2
    UNDERVOLTAGE = 4
    FOLLOWING_ERROR = 8
    COMMAND_TIMEOUT = 16  # the drive's own watchdog: no valid command in time
    COMMAND_REJECTED = 32  # the drive saw bad CRC / counter in our commands


class TensionFlag(enum.IntFlag):
    NONE = 0
    SATURATED = 1  # the true tension is at or beyond the reported value
    SENSOR_FAULT = 2  # amplifier/ADC fault: the value is meaningless


class ControllerCommandKind(enum.IntEnum):
    """What the operator asks the executive's state machine to do."""

    NONE = 0  # no request: keeps the counter alive, never becomes a command
    RESET = 1  # leave FAULT / ESTOP (the only way out of them)
    RUN = 2  # READY -> RUN
    STOP = 3  # RUN -> READY


class HeartbeatState(enum.IntEnum):
    """The executive's states (firmware_host.state_machine.State is this enum), as the
    heartbeat's state byte."""

    STARTUP = 0
    WAIT_DEVICES = 1
    PRETENSION = 2
    READY = 3
    RUN = 4
    FAULT = 5
    ESTOP = 6


@dataclass(frozen=True)
class DriveCommand:
    position_rad: float
    velocity_rad_s: float
    control: DriveControl
    counter: int


@dataclass(frozen=True)
class DriveStatus:
    position_rad: float
    velocity_rad_s: float
    state: DriveState
    faults: DriveFault
    accepted_counter: int  # counter of the last command the drive accepted
    counter: int


@dataclass(frozen=True)
class Tension:
    tension_n: float
    flags: TensionFlag
    counter: int


@dataclass(frozen=True)
class Jog:
    tip_angle_rate_rad_s: float
    deadman: bool
    counter: int


@dataclass(frozen=True)
class Target:
    tip_angle_rad: float
    counter: int


@dataclass(frozen=True)
class ControllerCommand:
    command: ControllerCommandKind
    counter: int


@dataclass(frozen=True)
class EStop:
    stop: bool
    source_node: int
    counter: int


@dataclass(frozen=True)
class Heartbeat:
    state: int
    fault_code: int
    cycle_counter: int


@dataclass(frozen=True)
class TruthTipAngle:
    tip_angle_rad: float
    step: int


@dataclass(frozen=True)
class TruthTipPosition:
    tip_x_m: float
    tip_y_m: float


def _message(layout: Layout, frame_id: int, values: dict[str, float]) -> can.Message:
    if not 0 <= frame_id <= 0x7FF:
        raise FrameEncodeError(f"frame id 0x{frame_id:x} is not an 11-bit standard id")
    data = pack(layout, frame_id, values)
    return can.Message(arbitration_id=frame_id, is_extended_id=False, data=data)


def _values(layout: Layout, msg: can.Message) -> dict[str, float]:
    return unpack(layout, msg.arbitration_id, bytes(msg.data))


def _enum(kind: type[E], layout: Layout, value: float) -> E:
    try:
        return kind(int(value))
    except ValueError as err:
        raise FrameError(RejectReason.OUT_OF_RANGE,
                         f"{layout.name}: {int(value)} is not a {kind.__name__}") from err


def encode_drive_command(frame_id: int, command: DriveCommand) -> can.Message:
    return _message(DRIVE_COMMAND, frame_id, {
        "position_setpoint_rad": command.position_rad,
        "velocity_ff_rad_s": command.velocity_rad_s,
        "control": int(command.control), "counter": command.counter})


def decode_drive_command(msg: can.Message) -> DriveCommand:
    v = _values(DRIVE_COMMAND, msg)
    return DriveCommand(v["position_setpoint_rad"], v["velocity_ff_rad_s"],
                        _enum(DriveControl, DRIVE_COMMAND, v["control"]), int(v["counter"]))


def encode_drive_status(frame_id: int, status: DriveStatus) -> can.Message:
    return _message(DRIVE_STATUS, frame_id, {
        "position_rad": status.position_rad, "velocity_rad_s": status.velocity_rad_s,
        "state": int(status.state), "faults": int(status.faults),
        "accepted_counter": status.accepted_counter, "counter": status.counter})


def decode_drive_status(msg: can.Message) -> DriveStatus:
    v = _values(DRIVE_STATUS, msg)
    return DriveStatus(v["position_rad"], v["velocity_rad_s"],
                       _enum(DriveState, DRIVE_STATUS, v["state"]), DriveFault(int(v["faults"])),
                       int(v["accepted_counter"]), int(v["counter"]))


def encode_tension(frame_id: int, tension: Tension) -> can.Message:
    return _message(TENSION, frame_id, {
        "tension_n": tension.tension_n, "flags": int(tension.flags), "counter": tension.counter})


def decode_tension(msg: can.Message) -> Tension:
    v = _values(TENSION, msg)
    return Tension(v["tension_n"], TensionFlag(int(v["flags"])), int(v["counter"]))


def encode_jog(frame_id: int, jog: Jog) -> can.Message:
    return _message(JOG, frame_id, {"tip_angle_rate_rad_s": jog.tip_angle_rate_rad_s,
                                    "deadman": int(jog.deadman), "counter": jog.counter})


def decode_jog(msg: can.Message) -> Jog:
    v = _values(JOG, msg)
    return Jog(v["tip_angle_rate_rad_s"], bool(v["deadman"]), int(v["counter"]))


def encode_target(frame_id: int, target: Target) -> can.Message:
    return _message(TARGET, frame_id,
                    {"tip_angle_rad": target.tip_angle_rad, "counter": target.counter})


def decode_target(msg: can.Message) -> Target:
    v = _values(TARGET, msg)
    return Target(v["tip_angle_rad"], int(v["counter"]))


def encode_controller_command(frame_id: int, command: ControllerCommand) -> can.Message:
    return _message(CONTROLLER_COMMAND, frame_id,
                    {"command": int(command.command), "counter": command.counter})


def decode_controller_command(msg: can.Message) -> ControllerCommand:
    v = _values(CONTROLLER_COMMAND, msg)
    return ControllerCommand(_enum(ControllerCommandKind, CONTROLLER_COMMAND, v["command"]),
                             int(v["counter"]))


def encode_estop(frame_id: int, estop: EStop) -> can.Message:
    return _message(ESTOP, frame_id, {"source_node": estop.source_node,
                                      "stop": int(estop.stop), "counter": estop.counter})


def decode_estop(msg: can.Message) -> EStop:
    v = _values(ESTOP, msg)
    return EStop(bool(v["stop"]), int(v["source_node"]), int(v["counter"]))


def encode_heartbeat(frame_id: int, heartbeat: Heartbeat) -> can.Message:
    return _message(HEARTBEAT, frame_id, {"state": heartbeat.state,
                                          "fault_code": heartbeat.fault_code,
                                          "cycle_counter": heartbeat.cycle_counter})


def decode_heartbeat(msg: can.Message) -> Heartbeat:
    v = _values(HEARTBEAT, msg)
    return Heartbeat(int(v["state"]), int(v["fault_code"]), int(v["cycle_counter"]))


def encode_truth_tip_angle(frame_id: int, truth: TruthTipAngle) -> can.Message:
    return _message(TRUTH_TIP_ANGLE, frame_id,
                    {"tip_angle_rad": truth.tip_angle_rad, "step": truth.step})


def decode_truth_tip_angle(msg: can.Message) -> TruthTipAngle:
    v = _values(TRUTH_TIP_ANGLE, msg)
    return TruthTipAngle(v["tip_angle_rad"], int(v["step"]))


def encode_truth_tip_position(frame_id: int, truth: TruthTipPosition) -> can.Message:
    return _message(TRUTH_TIP_POSITION, frame_id,
                    {"tip_x_m": truth.tip_x_m, "tip_y_m": truth.tip_y_m})


def decode_truth_tip_position(msg: can.Message) -> TruthTipPosition:
    v = _values(TRUTH_TIP_POSITION, msg)
    return TruthTipPosition(v["tip_x_m"], v["tip_y_m"])
