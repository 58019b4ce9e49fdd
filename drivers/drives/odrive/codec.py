"""Pure encode/decode of ODrive's "CAN Simple" protocol (firmware 0.6.x layouts).

Frame ID = node_id << 5 | cmd_id (node 0..63, 11-bit IDs). Little-endian payloads:

    0x001 Heartbeat (ODrive ->, 8 B): Axis_Error u32 | Axis_State u8 | Procedure_Result u8 |
          Trajectory_Done u8 (bit 0) | reserved
    0x002 Estop (-> ODrive, 0 B)
    0x007 Set_Axis_State (4 B; the DBC's 8 B, zero-padded, read the same): Axis_Requested_State
          u32
    0x009 Get_Encoder_Estimates (ODrive ->, cyclic, 8 B): Pos_Estimate f32 [rev] |
          Vel_Estimate f32 [rev/s]
    0x00B Set_Controller_Mode (8 B): Control_Mode u32 | Input_Mode u32
    0x00C Set_Input_Pos (8 B): Input_Pos f32 [rev] | Vel_FF i16 [input_vel_scale rev/s] |
          Torque_FF i16 [input_torque_scale Nm] (`axis.config.can.input_vel_scale` and
          `input_torque_scale` on 0.6; 0.001 by default)
    0x014 Get_Iq (ODrive ->, cyclic at axis.config.can.iq_msg_rate_ms, 8 B): Iq_Setpoint f32
          [A] | Iq_Measured f32 [A] (the motor's torque-producing current)
    0x018 Clear_Errors (1 B): Identify u8 (0: do not blink)

Turns are motor turns; `turns_from_rad` / `rad_from_turns` convert pulley radians with the
gear ratio (motor turns per pulley turn).
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

import can

from drivers.errors import FrameEncodeError, FrameError
from drivers.health import RejectReason

MAX_NODE_ID = 0x3F
CMD_MASK = 0x1F  # the low 5 bits of a frame id: the command
VEL_FF_SCALE = 0.001  # rev/s per count (the firmware's default input_vel_scale)
TORQUE_FF_SCALE = 0.001  # Nm per count (the firmware's default input_torque_scale)
INT16_MIN, INT16_MAX = -(1 << 15), (1 << 15) - 1
VEL_FF_LIMIT_TURNS_S = INT16_MAX * VEL_FF_SCALE  # 32.767 motor rev/s: Vel_FF's range


class Cmd(enum.IntEnum):
    HEARTBEAT = 0x001
    ESTOP = 0x002
    SET_AXIS_STATE = 0x007
    GET_ENCODER_ESTIMATES = 0x009
    SET_CONTROLLER_MODE = 0x00B
    SET_INPUT_POS = 0x00C
    GET_IQ = 0x014
    CLEAR_ERRORS = 0x018


class AxisState(enum.IntEnum):
    """Axis_State of the heartbeat: every state of firmware 0.6.x up to 0.6.11, so a
    heartbeat in any of them is decoded and its Axis_Error is seen. A state a later firmware
    adds decodes as UNDEFINED, which the driver reads as starting (not enabled)."""

    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    SENSORLESS_CONTROL = 5
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8
    LOCKIN_SPIN = 9
    ENCODER_DIR_FIND = 10
    HOMING = 11
    ENCODER_HALL_POLARITY_CALIBRATION = 12
    ENCODER_HALL_PHASE_CALIBRATION = 13
    ANTICOGGING_CALIBRATION = 14
    HARMONIC_CALIBRATION = 15  # 0.6.11
    HARMONIC_CALIBRATION_COMMUTATION = 16  # 0.6.11


class ControlMode(enum.IntEnum):
    VOLTAGE = 0
    TORQUE = 1
    VELOCITY = 2
    POSITION = 3


class InputMode(enum.IntEnum):
    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2
    POS_FILTER = 3


class AxisError(enum.IntFlag):
    NONE = 0
    INITIALIZING = 0x1
    SYSTEM_LEVEL = 0x2
    TIMING_ERROR = 0x4
    MISSING_ESTIMATE = 0x8
    BAD_CONFIG = 0x10
    DRV_FAULT = 0x20
    MISSING_INPUT = 0x40
    DC_BUS_OVER_VOLTAGE = 0x100
    DC_BUS_UNDER_VOLTAGE = 0x200
    DC_BUS_OVER_CURRENT = 0x400
    DC_BUS_OVER_REGEN_CURRENT = 0x800
    CURRENT_LIMIT_VIOLATION = 0x1000
    MOTOR_OVER_TEMP = 0x2000
    INVERTER_OVER_TEMP = 0x4000
    VELOCITY_LIMIT_VIOLATION = 0x8000
    POSITION_LIMIT_VIOLATION = 0x10000
    WATCHDOG_TIMER_EXPIRED = 0x1000000
    ESTOP_REQUESTED = 0x2000000
    SPINOUT_DETECTED = 0x4000000
    BRAKE_RESISTOR_DISARMED = 0x8000000
    THERMISTOR_DISCONNECTED = 0x10000000
    CALIBRATION_ERROR = 0x40000000


@dataclass(frozen=True)
class OdriveHeartbeat:
    axis_error: AxisError
    axis_state: AxisState
    procedure_result: int
    trajectory_done: bool


@dataclass(frozen=True)
class EncoderEstimates:
    position_turns: float
    velocity_turns_s: float


@dataclass(frozen=True)
class Iq:
    setpoint_a: float
    measured_a: float


@dataclass(frozen=True)
class InputPos:
    position_turns: float
    velocity_ff_turns_s: float
    torque_ff_nm: float


_HEARTBEAT = struct.Struct("<IBBBx")
_ENCODER = struct.Struct("<ff")
_INPUT_POS = struct.Struct("<fhh")
_CONTROLLER_MODE = struct.Struct("<II")
_U32 = struct.Struct("<I")


def frame_id(node_id: int, cmd: Cmd) -> int:
    if not 0 <= node_id <= MAX_NODE_ID:
        raise FrameEncodeError(f"ODrive node id must be 0..{MAX_NODE_ID}, got {node_id}")
    return node_id << 5 | int(cmd)


def split_frame_id(arbitration_id: int) -> tuple[int, int]:
    """(node_id, cmd_id) of an 11-bit ODrive frame id."""
    return arbitration_id >> 5, arbitration_id & CMD_MASK


def odrive_frame_ids(node_id: int) -> dict[str, int]:
    """The frame ids of the commands we use with an ODrive axis `node_id` (for filters)."""
    return {cmd.name: frame_id(node_id, cmd) for cmd in Cmd}


def odrive_id_block(node_id: int) -> range:
    """Every id the ODrive axis `node_id` takes as a command to itself: node_id << 5 .. + 31.
    CAN Simple reads the low 5 bits of any id in the block as a command id (ours or not), so
    no other frame on the bus may use one of them (the ID-clash check)."""
    first = frame_id(node_id, Cmd.HEARTBEAT) & ~CMD_MASK
    return range(first, first + CMD_MASK + 1)


def turns_from_rad(pulley_rad: float, gear_ratio: float) -> float:
    return pulley_rad * gear_ratio / (2.0 * math.pi)


def rad_from_turns(motor_turns: float, gear_ratio: float) -> float:
    return motor_turns * 2.0 * math.pi / gear_ratio


def _frame(node_id: int, cmd: Cmd, data: bytes) -> can.Message:
    return can.Message(arbitration_id=frame_id(node_id, cmd), is_extended_id=False, data=data)


def _payload(msg: can.Message, size: int, what: str) -> bytes:
    data = bytes(msg.data)
    if len(data) != size:
        raise FrameError(RejectReason.WRONG_DLC, f"{what}: {len(data)} bytes, expected {size}")
    return data


def _scaled_i16(value: float, scale: float, what: str) -> int:
    counts = round(value / scale) if math.isfinite(value) else INT16_MAX + 1
    if not INT16_MIN <= counts <= INT16_MAX:
        raise FrameEncodeError(f"{what} {value!r} does not fit int16 x {scale:g}")
    return counts


def saturated(value: float, limit: float) -> float:
    """`value` clamped to -limit..limit; a non-finite value is returned as it is (so the
    encoder refuses it: NaN is a bug, not a large feed-forward)."""
    if not math.isfinite(value):
        return value
    return max(-limit, min(limit, value))


def encode_estop(node_id: int) -> can.Message:
    return _frame(node_id, Cmd.ESTOP, b"")


def encode_set_axis_state(node_id: int, state: AxisState) -> can.Message:
    return _frame(node_id, Cmd.SET_AXIS_STATE, _U32.pack(int(state)))


def decode_set_axis_state(msg: can.Message) -> int:
    """Axis_Requested_State of a 4-byte frame or of the DBC's 8-byte one."""
    data = bytes(msg.data)
    if len(data) not in (_U32.size, 8):
        raise FrameError(RejectReason.WRONG_DLC,
                         f"Set_Axis_State: {len(data)} bytes, expected 4 or 8")
    (state,) = _U32.unpack_from(data)
    return int(state)


def encode_set_controller_mode(node_id: int, control: ControlMode,
                               input_mode: InputMode) -> can.Message:
    return _frame(node_id, Cmd.SET_CONTROLLER_MODE,
                  _CONTROLLER_MODE.pack(int(control), int(input_mode)))


def decode_set_controller_mode(msg: can.Message) -> tuple[int, int]:
    control, input_mode = _CONTROLLER_MODE.unpack(
        _payload(msg, _CONTROLLER_MODE.size, "Set_Controller_Mode"))
    return int(control), int(input_mode)


def encode_set_input_pos(node_id: int, setpoint: InputPos, vel_scale: float = VEL_FF_SCALE,
                         torque_scale: float = TORQUE_FF_SCALE) -> can.Message:
    """`vel_scale` [rev/s], `torque_scale` [Nm] per count: the axis's input_vel_scale and
    input_torque_scale."""
    if not math.isfinite(setpoint.position_turns):
        raise FrameEncodeError(f"position {setpoint.position_turns!r} rev is not finite")
    vel = _scaled_i16(setpoint.velocity_ff_turns_s, vel_scale, "Vel_FF [rev/s]")
    torque = _scaled_i16(setpoint.torque_ff_nm, torque_scale, "Torque_FF [Nm]")
    return _frame(node_id, Cmd.SET_INPUT_POS,
                  _INPUT_POS.pack(setpoint.position_turns, vel, torque))


def decode_set_input_pos(msg: can.Message, vel_scale: float = VEL_FF_SCALE,
                         torque_scale: float = TORQUE_FF_SCALE) -> InputPos:
    """The setpoint; FrameError if its position is not finite (the axis would run away)."""
    position, vel, torque = _INPUT_POS.unpack(_payload(msg, _INPUT_POS.size, "Set_Input_Pos"))
    if not math.isfinite(position):
        raise FrameError(RejectReason.OUT_OF_RANGE, f"Input_Pos {position!r} is not finite")
    return InputPos(position, vel * vel_scale, torque * torque_scale)


def encode_clear_errors(node_id: int, identify: bool = False) -> can.Message:
    return _frame(node_id, Cmd.CLEAR_ERRORS, bytes((int(identify),)))


def encode_heartbeat(node_id: int, heartbeat: OdriveHeartbeat) -> can.Message:
    return _frame(node_id, Cmd.HEARTBEAT, _HEARTBEAT.pack(
        int(heartbeat.axis_error), int(heartbeat.axis_state), heartbeat.procedure_result,
        int(heartbeat.trajectory_done)))


def decode_heartbeat(msg: can.Message) -> OdriveHeartbeat:
    error, state, result, done = _HEARTBEAT.unpack(_payload(msg, _HEARTBEAT.size, "Heartbeat"))
    try:
        axis_state = AxisState(state)
    except ValueError:
        axis_state = AxisState.UNDEFINED  # a newer firmware's state: not enabled, errors seen
    return OdriveHeartbeat(AxisError(error), axis_state, result, bool(done & 1))


def encode_encoder_estimates(node_id: int, estimates: EncoderEstimates) -> can.Message:
    return _frame(node_id, Cmd.GET_ENCODER_ESTIMATES,
                  _ENCODER.pack(estimates.position_turns, estimates.velocity_turns_s))


def decode_encoder_estimates(msg: can.Message) -> EncoderEstimates:
    position, velocity = _ENCODER.unpack(_payload(msg, _ENCODER.size, "Encoder_Estimates"))
    if not (math.isfinite(position) and math.isfinite(velocity)):
        raise FrameError(RejectReason.OUT_OF_RANGE, "encoder estimate is not finite")
    return EncoderEstimates(position, velocity)


def encode_iq(node_id: int, iq: Iq) -> can.Message:
    return _frame(node_id, Cmd.GET_IQ, _ENCODER.pack(iq.setpoint_a, iq.measured_a))


def decode_iq(msg: can.Message) -> Iq:
    setpoint, measured = _ENCODER.unpack(_payload(msg, _ENCODER.size, "Get_Iq"))
    if not (math.isfinite(setpoint) and math.isfinite(measured)):
        raise FrameError(RejectReason.OUT_OF_RANGE, "Iq is not finite")
    return Iq(setpoint, measured)


def describe_axis_error(error: int) -> str:
    """'NAME|NAME' for the set bits (hex for unnamed ones)."""
    if error == 0:
        return "NONE"
    names = [flag.name or hex(flag.value) for flag in AxisError if flag.value and error & flag]
    unknown = error & ~sum(flag.value for flag in AxisError)
    if unknown:
        names.append(hex(unknown))
    return "|".join(names)
