"""Pure encode/decode of every wirearm frame: the single source of the frame layouts.

Used by the drivers, the simulated plant and the monitor. No state and no clock: encoders take
the frame ID (from `drivers.config.FrameIds`) and a frame value, decoders take a `can.Message`
and return the value or raise `FrameError` with a `RejectReason`. Counters are plain 4-bit ints;
`next_counter` advances one. Layouts are in `drivers.layout`; `configs/wirearm.dbc` describes
the same bits for standard CAN tools.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import can

# The protocol-neutral drive state and faults (re-exported: DriveStatus carries them as is).
from drivers.drives.base import WARNING_FAULTS as WARNING_FAULTS  # noqa: PLC0414
from drivers.drives.base import DriveFault as DriveFault  # noqa: PLC0414
from drivers.drives.base import DriveState as DriveState  # noqa: PLC0414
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
)
from drivers.layout_code import Pack

COUNTER_MODULO = 16
E = TypeVar("E", bound=enum.Enum)  # IntEnum or IntFlag fields


def next_counter(counter: int) -> int:
    """The rolling counter after `counter` (4 bits, wraps 15 -> 0)."""
    return (counter + 1) % COUNTER_MODULO


class DriveControl(enum.IntEnum):
    DISABLE = 0
    ENABLE = 1  # track position_setpoint_rad with velocity_ff_rad_s feedforward
    FAULT_RESET = 2  # clear latched faults; the drive stays disabled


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
    """The executive's states (firmware_host.core.state_machine.State is this enum), as the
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


def _message(layout: Layout, frame_id: int, values: Sequence[float]) -> can.Message:
    return _packed(layout.compiled.pack, frame_id, values)


def _packed(pack: Pack, frame_id: int, values: Sequence[float]) -> can.Message:
    """The frame `pack` makes of `values` on `frame_id` (a layout's packer, bound once by the
    per-frame encoders of the hot paths); raises `FrameEncodeError` for a bad id or value."""
    if not 0 <= frame_id <= 0x7FF:
        raise FrameEncodeError(f"frame id 0x{frame_id:x} is not an 11-bit standard id")
    return can.Message(arbitration_id=frame_id, is_extended_id=False,
                       data=pack(frame_id, values))


def _values(layout: Layout, msg: can.Message) -> list[float]:
    return layout.compiled.unpack(msg.arbitration_id, msg.data)


# The streams the loop decodes and encodes for every frame, without the `_values` hop.
_UNPACK_DRIVE_STATUS = DRIVE_STATUS.compiled.unpack
_PACK_DRIVE_COMMAND = DRIVE_COMMAND.compiled.pack
_UNPACK_TENSION = TENSION.compiled.unpack
_PACK_DRIVE_STATUS = DRIVE_STATUS.compiled.pack
_UNPACK_DRIVE_COMMAND = DRIVE_COMMAND.compiled.unpack
_PACK_TENSION = TENSION.compiled.pack


class _EnumTable(Generic[E]):
    """Raw field value -> enum member by indexing a tuple: `kind(raw)` costs ~0.3 us (IntFlag
    more), and decoders call it for every frame. Values that are not a member are rejected
    as OUT_OF_RANGE, as `kind(raw)` would have refused them."""

    def __init__(self, kind: type[E], layout: Layout, signal: str) -> None:
        self._kind = kind
        self._layout = layout
        members: list[E | None] = []
        for raw in range(1 << layout.signal(signal).length):
            try:
                members.append(kind(raw))
            except ValueError:
                members.append(None)
        self.members = tuple(members)  # indexed by the raw value (an int: unpack's scale 1)

    def __call__(self, raw: float) -> E:
        member = self.members[int(raw)]
        if member is None:
            raise FrameError(RejectReason.OUT_OF_RANGE, f"{self._layout.name}: {int(raw)} is "
                                                        f"not a {self._kind.__name__}")
        return member


_DRIVE_CONTROL = _EnumTable(DriveControl, DRIVE_COMMAND, "control")
_DRIVE_STATE = _EnumTable(DriveState, DRIVE_STATUS, "state")
_DRIVE_FAULTS = _EnumTable(DriveFault, DRIVE_STATUS, "faults")
_TENSION_FLAGS = _EnumTable(TensionFlag, TENSION, "flags")
_COMMAND_KIND = _EnumTable(ControllerCommandKind, CONTROLLER_COMMAND, "command")
_STATE_MEMBERS = _DRIVE_STATE.members
_CONTROL_MEMBERS = _DRIVE_CONTROL.members
_FAULT_MEMBERS = _DRIVE_FAULTS.members
_FLAG_MEMBERS = _TENSION_FLAGS.members


def encode_drive_command(frame_id: int, command: DriveCommand) -> can.Message:
    return encode_drive_command_fields(frame_id, command.position_rad, command.velocity_rad_s,
                                       command.control, command.counter)


def encode_drive_command_fields(frame_id: int, position_rad: float, velocity_rad_s: float,
                                control: DriveControl, counter: int) -> can.Message:
    """`encode_drive_command` without the `DriveCommand`: the drivers send two of these every
    cycle, and building the frozen value first costs more than the rest of the encode."""
    return _packed(_PACK_DRIVE_COMMAND, frame_id,
                   (position_rad, velocity_rad_s, int(control), counter))


def drive_command_fields(msg: can.Message) -> list[Any]:
    """`decode_drive_command` as the list of its fields in order (control a `DriveControl`),
    without the `DriveCommand`: what a simulated drive reads of every command frame."""
    fields: list[Any] = _UNPACK_DRIVE_COMMAND(msg.arbitration_id, msg.data)
    control = _CONTROL_MEMBERS[fields[2]]
    fields[2] = _DRIVE_CONTROL(fields[2]) if control is None else control
    return fields


def decode_drive_command(msg: can.Message) -> DriveCommand:
    position, velocity, control, counter = drive_command_fields(msg)
    return DriveCommand(position, velocity, control, int(counter))


def encode_drive_status(frame_id: int, status: DriveStatus) -> can.Message:
    return encode_drive_status_fields(frame_id, status.position_rad, status.velocity_rad_s,
                                      status.state, status.faults, status.accepted_counter,
                                      status.counter)


def encode_drive_status_fields(frame_id: int, position_rad: float, velocity_rad_s: float,
                               state: DriveState, faults: DriveFault | int,
                               accepted_counter: int, counter: int) -> can.Message:
    """`encode_drive_status` without the `DriveStatus`: a simulated drive sends one every
    tick, and the frozen value costs about as much as the rest of the encode."""
    return _packed(_PACK_DRIVE_STATUS, frame_id, (position_rad, velocity_rad_s, int(state),
                                                  int(faults), accepted_counter, counter))


def drive_status_fields(msg: can.Message) -> list[Any]:
    """`decode_drive_status` as the list of its fields in order, without the `DriveStatus`:
    what a drive driver keeps of every status frame (building the frozen value costs more
    than the decode). Checked and converted alike: state and faults as their enum members."""
    fields: list[Any] = _UNPACK_DRIVE_STATUS(msg.arbitration_id, msg.data)
    # The tables' lookups inline (a call of each table costs more than its lookup); a raw
    # value that is no member goes to the table, which raises as before.
    state = _STATE_MEMBERS[fields[2]]
    fields[2] = _DRIVE_STATE(fields[2]) if state is None else state
    faults = _FAULT_MEMBERS[fields[3]]
    fields[3] = _DRIVE_FAULTS(fields[3]) if faults is None else faults
    return fields


def decode_drive_status(msg: can.Message) -> DriveStatus:
    position, velocity, state, faults, accepted_counter, counter = drive_status_fields(msg)
    return DriveStatus(position, velocity, state, faults, accepted_counter, counter)


def encode_tension(frame_id: int, tension: Tension) -> can.Message:
    return encode_tension_fields(frame_id, tension.tension_n, tension.flags, tension.counter)


def encode_tension_fields(frame_id: int, tension_n: float, flags: TensionFlag | int,
                          counter: int) -> can.Message:
    """`encode_tension` without the `Tension` (a simulated cell sends one every tick)."""
    return _packed(_PACK_TENSION, frame_id, (tension_n, int(flags), counter))


def tension_fields(msg: can.Message) -> list[Any]:
    """`decode_tension` as the list of its fields in order (flags a `TensionFlag`), without the
    `Tension`: what a load-cell driver keeps of every frame."""
    fields: list[Any] = _UNPACK_TENSION(msg.arbitration_id, msg.data)
    flags = _FLAG_MEMBERS[fields[1]]
    fields[1] = _TENSION_FLAGS(fields[1]) if flags is None else flags
    return fields


def decode_tension(msg: can.Message) -> Tension:
    tension_n, flags, counter = tension_fields(msg)
    return Tension(tension_n, flags, counter)


def encode_jog(frame_id: int, jog: Jog) -> can.Message:
    return _message(JOG, frame_id, (jog.tip_angle_rate_rad_s, int(jog.deadman), jog.counter))


def decode_jog(msg: can.Message) -> Jog:
    rate, deadman, counter = _values(JOG, msg)
    return Jog(rate, bool(deadman), int(counter))


def encode_target(frame_id: int, target: Target) -> can.Message:
    return _message(TARGET, frame_id, (target.tip_angle_rad, target.counter))


def decode_target(msg: can.Message) -> Target:
    tip_angle_rad, counter = _values(TARGET, msg)
    return Target(tip_angle_rad, int(counter))


def encode_controller_command(frame_id: int, command: ControllerCommand) -> can.Message:
    return _message(CONTROLLER_COMMAND, frame_id, (int(command.command), command.counter))


def decode_controller_command(msg: can.Message) -> ControllerCommand:
    command, counter = _values(CONTROLLER_COMMAND, msg)
    return ControllerCommand(_COMMAND_KIND(command), int(counter))


def encode_estop(frame_id: int, estop: EStop) -> can.Message:
    return _message(ESTOP, frame_id, (estop.source_node, int(estop.stop), estop.counter))


def decode_estop(msg: can.Message) -> EStop:
    source_node, stop, counter = _values(ESTOP, msg)
    return EStop(bool(stop), int(source_node), int(counter))


def encode_heartbeat(frame_id: int, heartbeat: Heartbeat) -> can.Message:
    return _message(HEARTBEAT, frame_id, (heartbeat.state, heartbeat.fault_code,
                                          heartbeat.cycle_counter))


def decode_heartbeat(msg: can.Message) -> Heartbeat:
    state, fault_code, cycle_counter = _values(HEARTBEAT, msg)
    return Heartbeat(int(state), int(fault_code), int(cycle_counter))


def encode_truth_tip_angle(frame_id: int, truth: TruthTipAngle) -> can.Message:
    return _message(TRUTH_TIP_ANGLE, frame_id, (truth.tip_angle_rad, truth.step))


def decode_truth_tip_angle(msg: can.Message) -> TruthTipAngle:
    tip_angle_rad, step = _values(TRUTH_TIP_ANGLE, msg)
    return TruthTipAngle(tip_angle_rad, int(step))


def encode_truth_tip_position(frame_id: int, truth: TruthTipPosition) -> can.Message:
    return _message(TRUTH_TIP_POSITION, frame_id, (truth.tip_x_m, truth.tip_y_m))


def decode_truth_tip_position(msg: can.Message) -> TruthTipPosition:
    tip_x_m, tip_y_m = _values(TRUTH_TIP_POSITION, msg)
    return TruthTipPosition(tip_x_m, tip_y_m)
