"""CiA 402 frames as exact bytes, units, and the power-state tables."""

from __future__ import annotations

import math

import can
import pytest

from drivers.drives.cia402.codec import (
    Emcy,
    NmtState,
    Rpdo1,
    Tpdo1,
    decode_emcy,
    decode_heartbeat,
    decode_rpdo1,
    decode_tpdo1,
    decode_tpdo2,
    describe_emcy,
    drive_fault_of_emcy,
    encode_emcy,
    encode_rpdo1,
    encode_sync,
    encode_tpdo1,
    encode_tpdo2,
    increments_from_rad,
    interpolation_time_period,
    rad_from_increments,
    velocity_units_per_rad_s,
)
from drivers.drives.cia402.states import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    Command402,
    Goal,
    State402,
    command_of_controlword,
    controlword_toward,
    drive_transition,
    state_from_statusword,
)
from drivers.errors import FrameEncodeError, FrameError
from drivers.health import RejectReason
from drivers.wirearm_codec import DriveFault


@pytest.mark.parametrize(("frame", "frame_id", "data"), [
    (encode_rpdo1(1, Rpdo1(0x000F, 4096)), 0x201, "0f00 00100000"),
    (encode_rpdo1(2, Rpdo1(0x0006, -1)), 0x202, "0600 ffffffff"),
    (encode_rpdo1(5, Rpdo1(0x002F | 0x10, 0x12345678)), 0x205, "3f00 78563412"),
    (encode_tpdo1(1, Tpdo1(0x0637, -4096)), 0x181, "3706 00f0ffff"),
    (encode_tpdo2(2, 163840), 0x282, "00800200"),
    (encode_sync(), 0x080, ""),
    (encode_emcy(1, Emcy(0x2310, 0x03, b"")), 0x081, "1023 03 0000000000"),
])
def test_frames_are_exact_bytes(frame: can.Message, frame_id: int, data: str) -> None:
    assert frame.arbitration_id == frame_id
    assert not frame.is_extended_id
    assert bytes(frame.data) == bytes.fromhex(data.replace(" ", ""))


def test_round_trips() -> None:
    assert decode_rpdo1(encode_rpdo1(3, Rpdo1(0x80, -123456))) == Rpdo1(0x80, -123456)
    assert decode_tpdo1(encode_tpdo1(3, Tpdo1(0x1627, 99))) == Tpdo1(0x1627, 99)
    assert decode_tpdo2(encode_tpdo2(3, -7)) == -7
    assert decode_emcy(encode_emcy(3, Emcy(0x8611, 1, b"ab"))) == Emcy(0x8611, 1, b"ab\0\0\0")


def test_wrong_length_and_bad_values_are_frame_errors() -> None:
    with pytest.raises(FrameError) as err:
        decode_tpdo1(can.Message(arbitration_id=0x181, data=b"\x00" * 5))
    assert err.value.reason is RejectReason.WRONG_DLC
    with pytest.raises(FrameError) as err:
        decode_heartbeat(can.Message(arbitration_id=0x701, data=b"\x33"))
    assert err.value.reason is RejectReason.OUT_OF_RANGE
    # bit 7 is the node-guarding toggle bit, not part of the state
    assert decode_heartbeat(can.Message(arbitration_id=0x701, data=b"\x85")) is (
        NmtState.OPERATIONAL)
    with pytest.raises(FrameEncodeError):
        encode_rpdo1(1, Rpdo1(0x10000, 0))
    with pytest.raises(FrameEncodeError):
        encode_rpdo1(0, Rpdo1(0, 0))


def test_units_use_counts_and_gear_ratio() -> None:
    # 16384 counts/rev on the motor, 5:1 gear: one pulley turn = 81920 increments
    assert increments_from_rad(2 * math.pi, 16384, 5.0) == 81920
    assert increments_from_rad(-math.pi / 2, 4096, 1.0) == -1024
    assert rad_from_increments(81920, 16384, 5.0) == pytest.approx(2 * math.pi)
    with pytest.raises(FrameEncodeError):
        increments_from_rad(1e9, 16384, 100.0)
    with pytest.raises(FrameEncodeError):
        increments_from_rad(math.nan, 16384, 1.0)


def test_emcy_codes_are_described_and_mapped() -> None:
    assert describe_emcy(0x2310) == "continuous over-current"
    assert describe_emcy(0x4222) == "temperature error"
    assert drive_fault_of_emcy(0x2310) is DriveFault.OVERCURRENT
    assert drive_fault_of_emcy(0x8611) is DriveFault.FOLLOWING_ERROR
    assert drive_fault_of_emcy(0x8250) is DriveFault.COMMAND_TIMEOUT
    assert drive_fault_of_emcy(0x0000) is DriveFault.NONE


@pytest.mark.parametrize(("statusword", "state"), [
    (0x0000, State402.NOT_READY_TO_SWITCH_ON),
    (0x0250, State402.SWITCH_ON_DISABLED),
    (0x0231, State402.READY_TO_SWITCH_ON),
    (0x0233, State402.SWITCHED_ON),
    (0x0637, State402.OPERATION_ENABLED),
    (0x0217, State402.QUICK_STOP_ACTIVE),
    (0x021F, State402.FAULT_REACTION_ACTIVE),
    (0x0218, State402.FAULT),
])
def test_statusword_states(statusword: int, state: State402) -> None:
    assert state_from_statusword(statusword) is state


def test_the_table_walks_to_operation_enabled_and_back() -> None:
    walk = []
    state = State402.SWITCH_ON_DISABLED
    while state is not State402.OPERATION_ENABLED:
        word = controlword_toward(state, Goal.ENABLED)
        walk.append(word)
        state = drive_transition(state, command_of_controlword(word, 0))
    assert walk == [CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION]
    assert controlword_toward(state, Goal.ENABLED) == CW_ENABLE_OPERATION  # hold
    word = controlword_toward(state, Goal.DISABLED)
    assert word == 0x0007
    assert drive_transition(state, command_of_controlword(word, 0x0F)) is State402.SWITCHED_ON


def test_quick_stop_and_fault_reset() -> None:
    enabled = State402.OPERATION_ENABLED
    assert controlword_toward(enabled, Goal.QUICK_STOP) == CW_QUICK_STOP
    stopped = drive_transition(enabled, command_of_controlword(CW_QUICK_STOP, 0x0F))
    assert stopped is State402.QUICK_STOP_ACTIVE
    # re-enabling after a quick stop goes through SWITCH ON DISABLED (explicit sequence)
    assert controlword_toward(stopped, Goal.ENABLED) == CW_DISABLE_VOLTAGE
    # a fault is only left with a reset, and the reset needs bit 7 to rise
    assert controlword_toward(State402.FAULT, Goal.ENABLED) == CW_DISABLE_VOLTAGE
    assert controlword_toward(State402.FAULT, Goal.ENABLED, fault_reset=True) == CW_FAULT_RESET
    assert command_of_controlword(CW_FAULT_RESET, 0x00) is Command402.FAULT_RESET
    assert command_of_controlword(CW_FAULT_RESET, CW_FAULT_RESET) is not Command402.FAULT_RESET
    assert drive_transition(State402.FAULT, Command402.FAULT_RESET) is (
        State402.SWITCH_ON_DISABLED)
    assert drive_transition(State402.FAULT, Command402.ENABLE_OPERATION) is State402.FAULT


@pytest.mark.parametrize(("period_us", "value_index"), [
    (2000, (2, -3)), (500, (5, -4)), (250, (25, -5)), (1250, (125, -5)), (100, (1, -4)),
    (100000, (1, -1)), (255, (255, -6)),
])
def test_interpolation_time_period_is_value_times_ten_to_the_index(
        period_us: int, value_index: tuple[int, int]) -> None:
    value, index = interpolation_time_period(period_us)
    assert (value, index) == value_index
    assert round(value * 10.0 ** (index + 6)) == period_us


@pytest.mark.parametrize("period_us", [1234, 256, 0])
def test_a_period_0x60c2_cannot_hold_exactly_is_refused(period_us: int) -> None:
    with pytest.raises(ValueError):
        interpolation_time_period(period_us)


def test_velocity_units_are_increments_per_second_or_motor_rpm() -> None:
    # 16384 counts/rev, 10:1: 1 pulley rad/s = 26076.1 inc/s = 95.49 motor rpm
    assert velocity_units_per_rad_s("inc/s", 16384, 10.0) == pytest.approx(
        16384 * 10 / (2 * math.pi))
    assert velocity_units_per_rad_s("rpm", 16384, 10.0) == pytest.approx(600 / (2 * math.pi))
    assert velocity_units_per_rad_s("0.001rpm", 4096, 1.0) == pytest.approx(
        60000 / (2 * math.pi))
    with pytest.raises(ValueError):
        velocity_units_per_rad_s("rad/s", 16384, 1.0)
