"""Pure encode/decode of the CANopen frames a CiA 402 drive exchanges with us.

COB-IDs follow CiA 301's predefined connection set (function code + node id). The PDO layouts
are the ones `drivers.drives.cia402.startup` maps by SDO:

    RPDO1 (0x200 + id, 6 bytes): controlword U16 | target position I32         (0x6040, 0x607A)
    TPDO1 (0x180 + id, 6 bytes): statusword U16 | position actual I32          (0x6041, 0x6064)
    TPDO2 (0x280 + id, 6 bytes): velocity actual I32 | torque actual I16        (0x606C, 0x6077)
          (4 bytes, velocity alone, from a drive mapped without the torque)

0x6077 is the motor torque in per mille of the motor's rated torque (0x6076).

statusword, position and velocity do not fit one 8-byte PDO (80 bits), hence two TPDOs. All
little-endian. Positions are drive increments; `increments_from_rad` and `rad_from_increments`
convert pulley radians with the configured counts/rev and gear ratio. Velocities (0x606C,
0x6081) are in the drive's velocity unit, `velocity_unit` in bus.yaml: increments/s (CiA 402's
own unit, the default) or motor rpm x 10^-n, see `velocity_units_per_rad_s`.
Decoders raise `FrameError` (counted by the drive), encoders `FrameEncodeError` (a ValueError).
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

import can

from drivers.drives.base import DriveFault
from drivers.errors import FrameEncodeError, FrameError
from drivers.health import RejectReason

NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO1_BASE = 0x180
RPDO1_BASE = 0x200
TPDO2_BASE = 0x280
RPDO2_BASE = 0x300
SDO_RESPONSE_BASE = 0x580  # server (drive) -> client (us)
SDO_REQUEST_BASE = 0x600
HEARTBEAT_BASE = 0x700
MAX_NODE_ID = 127

INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1

_RPDO1 = struct.Struct("<Hi")
_TPDO1 = struct.Struct("<Hi")
_TPDO2 = struct.Struct("<i")
_TPDO2_TORQUE = struct.Struct("<ih")
_EMCY = struct.Struct("<HB5s")


class NmtState(enum.IntEnum):
    """The state byte of a heartbeat (CiA 301, toggle bit 7 masked off)."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class NmtCommand(enum.IntEnum):
    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


@dataclass(frozen=True)
class Rpdo1:
    controlword: int
    target_position_inc: int


@dataclass(frozen=True)
class Tpdo1:
    statusword: int
    position_actual_inc: int


@dataclass(frozen=True)
class Emcy:
    error_code: int  # CiA 301 / 402 error code; 0x0000 = error reset / no error
    error_register: int  # 0x1001 at the time of the error
    manufacturer: bytes  # 5 manufacturer-specific bytes


def cia402_frame_ids(node_id: int) -> dict[str, int]:
    """Every COB-ID a CiA 402 drive with `node_id` uses (for ID-clash checks and filters)."""
    return {"NMT": NMT_ID, "SYNC": SYNC_ID, "EMCY": EMCY_BASE + node_id,
            "TPDO1": TPDO1_BASE + node_id, "RPDO1": RPDO1_BASE + node_id,
            "TPDO2": TPDO2_BASE + node_id, "RPDO2": RPDO2_BASE + node_id,
            "SDO response": SDO_RESPONSE_BASE + node_id,
            "SDO request": SDO_REQUEST_BASE + node_id,
            "Heartbeat": HEARTBEAT_BASE + node_id}


def _check_node(node_id: int) -> None:
    if not 1 <= node_id <= MAX_NODE_ID:
        raise FrameEncodeError(f"CANopen node id must be 1..{MAX_NODE_ID}, got {node_id}")


def _frame(frame_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=frame_id, is_extended_id=False, data=data)


def _payload(msg: can.Message, size: int, what: str) -> bytes:
    data = bytes(msg.data)
    if len(data) != size:
        raise FrameError(RejectReason.WRONG_DLC, f"{what}: {len(data)} bytes, expected {size}")
    return data


# -- units ------------------------------------------------------------------------------------
def increments_per_rad(counts_per_rev: int, gear_ratio: float) -> float:
    """Drive increments per pulley radian (motor-side encoder, `gear_ratio` motor revs per
    pulley rev)."""
    return counts_per_rev * gear_ratio / (2.0 * math.pi)


# The velocity units a drive may use for 0x606C and 0x6081: increments/s (CiA 402's unit,
# None) or motor rpm times this step (many drives ship in rpm, e.g. an EPOS4's 0x60A9).
VELOCITY_UNITS: dict[str, float | None] = {
    "inc/s": None, "rpm": 1.0, "0.1rpm": 0.1, "0.01rpm": 0.01, "0.001rpm": 0.001}


def velocity_units_per_rad_s(unit: str, counts_per_rev: int, gear_ratio: float) -> float:
    """Drive velocity units (0x606C, 0x6081) per pulley rad/s, for a `unit` of
    `VELOCITY_UNITS` (ValueError for another)."""
    if unit not in VELOCITY_UNITS:
        raise ValueError(f"velocity unit {unit!r} is not one of {', '.join(VELOCITY_UNITS)}")
    rpm_step = VELOCITY_UNITS[unit]
    if rpm_step is None:
        return increments_per_rad(counts_per_rev, gear_ratio)
    return gear_ratio * 60.0 / (2.0 * math.pi) / rpm_step


def increments_from_rad(position_rad: float, counts_per_rev: int, gear_ratio: float) -> int:
    """The nearest increment count for a pulley angle; FrameEncodeError beyond INT32."""
    value = position_rad * increments_per_rad(counts_per_rev, gear_ratio)
    if not math.isfinite(value) or not INT32_MIN <= round(value) <= INT32_MAX:
        raise FrameEncodeError(f"{position_rad!r} rad is {value!r} increments: beyond INT32")
    return round(value)


def rad_from_increments(increments: float, counts_per_rev: int, gear_ratio: float) -> float:
    """Pulley radians (or rad/s) of an increment count (or increments/s)."""
    return increments / increments_per_rad(counts_per_rev, gear_ratio)


def interpolation_time_period(period_us: int) -> tuple[int, int]:
    """0x60C2 for a cycle period: (sub 1 value, UNSIGNED8 1..255; sub 2 index, INTEGER8), the
    period being value x 10^index s, e.g. 2000 us -> (2, -3), 500 us -> (5, -4), 1250 us ->
    (125, -5). ValueError if the period has no exact such form (1234 us, 256 us)."""
    if period_us <= 0:
        raise ValueError(f"interpolation period {period_us} us must be positive")
    value, index = period_us, -6
    while value % 10 == 0:
        value, index = value // 10, index + 1
    if value > 0xFF:
        raise ValueError(f"{period_us} us is not value x 10^index s with value 1..255 "
                         "(0x60C2 holds at most 3 significant digits, up to 255)")
    return value, index


# -- cyclic frames ----------------------------------------------------------------------------
def encode_sync() -> can.Message:
    """SYNC without a counter (0x1019 = 0): zero data bytes."""
    return _frame(SYNC_ID, b"")


def encode_rpdo1(node_id: int, rpdo: Rpdo1) -> can.Message:
    _check_node(node_id)
    if not 0 <= rpdo.controlword <= 0xFFFF:
        raise FrameEncodeError(f"controlword 0x{rpdo.controlword:x} is not 16 bits")
    if not INT32_MIN <= rpdo.target_position_inc <= INT32_MAX:
        raise FrameEncodeError(f"target {rpdo.target_position_inc} increments beyond INT32")
    return _frame(RPDO1_BASE + node_id, _RPDO1.pack(rpdo.controlword, rpdo.target_position_inc))


def decode_rpdo1(msg: can.Message) -> Rpdo1:
    controlword, target = _RPDO1.unpack(_payload(msg, _RPDO1.size, "RPDO1"))
    return Rpdo1(controlword, target)


def encode_tpdo1(node_id: int, tpdo: Tpdo1) -> can.Message:
    _check_node(node_id)
    return _frame(TPDO1_BASE + node_id, _TPDO1.pack(tpdo.statusword, tpdo.position_actual_inc))


def decode_tpdo1(msg: can.Message) -> Tpdo1:
    statusword, position = _TPDO1.unpack(_payload(msg, _TPDO1.size, "TPDO1"))
    return Tpdo1(statusword, position)


def encode_tpdo2(node_id: int, velocity_inc_s: int) -> can.Message:
    _check_node(node_id)
    return _frame(TPDO2_BASE + node_id, _TPDO2.pack(velocity_inc_s))


def decode_tpdo2(msg: can.Message) -> int:
    (velocity,) = _TPDO2.unpack(_payload(msg, _TPDO2.size, "TPDO2"))
    return int(velocity)


def encode_tpdo2_torque(node_id: int, velocity_inc_s: int, torque_permille: int) -> can.Message:
    """TPDO2 with the torque actual value (0x6077, per mille of the rated torque 0x6076)."""
    _check_node(node_id)
    return _frame(TPDO2_BASE + node_id, _TPDO2_TORQUE.pack(velocity_inc_s, torque_permille))


def decode_tpdo2_torque(msg: can.Message) -> tuple[int, int | None]:
    """(velocity, torque per mille) of a 6-byte TPDO2; (velocity, None) of a 4-byte one."""
    if len(msg.data) == _TPDO2.size:
        return decode_tpdo2(msg), None
    velocity, torque = _TPDO2_TORQUE.unpack(_payload(msg, _TPDO2_TORQUE.size, "TPDO2"))
    return int(velocity), int(torque)


# -- NMT, heartbeat, EMCY ---------------------------------------------------------------------
def encode_nmt(command: NmtCommand, node_id: int) -> can.Message:
    """An NMT command to `node_id` (0 = all nodes)."""
    if not 0 <= node_id <= MAX_NODE_ID:
        raise FrameEncodeError(f"NMT node id must be 0..{MAX_NODE_ID}, got {node_id}")
    return _frame(NMT_ID, bytes((int(command), node_id)))


def encode_heartbeat(node_id: int, state: NmtState) -> can.Message:
    _check_node(node_id)
    return _frame(HEARTBEAT_BASE + node_id, bytes((int(state),)))


def decode_heartbeat(msg: can.Message) -> NmtState:
    data = _payload(msg, 1, "heartbeat")
    try:
        return NmtState(data[0] & 0x7F)
    except ValueError as err:
        raise FrameError(RejectReason.OUT_OF_RANGE,
                         f"heartbeat state 0x{data[0]:02x} is not an NMT state") from err


def encode_emcy(node_id: int, emcy: Emcy) -> can.Message:
    _check_node(node_id)
    manufacturer = emcy.manufacturer.ljust(5, b"\x00")
    if len(manufacturer) != 5:
        raise FrameEncodeError("EMCY manufacturer data is at most 5 bytes")
    return _frame(EMCY_BASE + node_id,
                  _EMCY.pack(emcy.error_code, emcy.error_register, manufacturer))


def decode_emcy(msg: can.Message) -> Emcy:
    code, register, manufacturer = _EMCY.unpack(_payload(msg, _EMCY.size, "EMCY"))
    return Emcy(code, register, manufacturer)


# The codes a position servo reports most (CiA 301 Table 21, CiA 402 Annex); others by class.
EMCY_DESCRIPTIONS: dict[int, str] = {
    0x0000: "error reset / no error",
    0x1000: "generic error",
    0x2310: "continuous over-current",
    0x2320: "short circuit at outputs",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4210: "excess temperature device",
    0x4310: "excess temperature drive",
    0x5530: "EEPROM / data storage error",
    0x6100: "internal software error",
    0x7305: "incremental sensor 1 fault",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard or heartbeat error",
    0x8140: "recovered from bus off",
    0x8250: "RPDO timeout",
    0x8611: "following error",
    0xFF00: "device specific",
}
_EMCY_CLASSES = {0x1: "generic", 0x2: "current", 0x3: "voltage", 0x4: "temperature",
                 0x5: "device hardware", 0x6: "device software", 0x7: "additional modules",
                 0x8: "monitoring", 0x9: "external error", 0xF: "additional functions"}


def describe_emcy(error_code: int) -> str:
    """A human-readable name for an EMCY error code (exact, else its class)."""
    exact = EMCY_DESCRIPTIONS.get(error_code)
    if exact is not None:
        return exact
    return f"{_EMCY_CLASSES.get(error_code >> 12, 'unknown')} error"


def drive_fault_of_emcy(error_code: int) -> DriveFault:
    """Our fault flags for an EMCY code, so a CiA 402 fault reads like one of our drives."""
    if error_code == 0x0000:
        return DriveFault.NONE
    if error_code == 0x8611:
        return DriveFault.FOLLOWING_ERROR
    if error_code in (0x8130, 0x8250):
        return DriveFault.COMMAND_TIMEOUT  # no setpoints (RPDO deadline) or no master
    kind = error_code >> 12
    if kind == 0x2:
        return DriveFault.OVERCURRENT
    if kind == 0x3:
        return DriveFault.UNDERVOLTAGE
    if kind == 0x4:
        return DriveFault.OVERTEMPERATURE
    return DriveFault.NONE  # reported in the health detail, but no matching flag of ours
