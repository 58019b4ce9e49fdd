"""The pure codec: exact bytes for every frame (encode and decode), CRC, range and DLC errors."""

from __future__ import annotations

import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import wirearm_codec as codec
from drivers.crc import crc8_j1850, frame_crc
from drivers.errors import FrameEncodeError, FrameError
from drivers.health import RejectReason
from drivers.wirearm_codec import (
    DriveCommand,
    DriveControl,
    DriveFault,
    DriveState,
    DriveStatus,
    EStop,
    Heartbeat,
    Jog,
    Target,
    Tension,
    TensionFlag,
    TruthTipAngle,
    TruthTipPosition,
)

# (frame id, value, encoder, decoder, exact bytes). Values are exactly representable at the
# field resolution, so decode(encode(v)) == v holds with float equality.
TABLE = [
    (0x021, DriveCommand(1.0, -0.5, DriveControl.ENABLE, 3), codec.encode_drive_command,
     codec.decode_drive_command, "40 42 0f 00 0c fe 31 0b"),
    (0x022, DriveCommand(-2.5, 0.0, DriveControl.FAULT_RESET, 15), codec.encode_drive_command,
     codec.decode_drive_command, "60 da d9 ff 00 00 f2 f5"),
    (0x051, DriveStatus(0.12345, 1.232, DriveState.ENABLED, DriveFault.NONE, 3, 7),
     codec.encode_drive_status, codec.decode_drive_status, "39 30 00 d0 04 01 73 aa"),
    (0x052, DriveStatus(-1.0, -0.004, DriveState.FAULT,
                        DriveFault.OVERCURRENT | DriveFault.COMMAND_TIMEOUT, 15, 0),
     codec.encode_drive_status, codec.decode_drive_status, "60 79 fe ff ff 46 0f 88"),
    (0x041, Tension(2.5, TensionFlag.NONE, 1), codec.encode_tension, codec.decode_tension,
     "90 d0 03 00 10 81"),
    (0x042, Tension(-0.00123, TensionFlag.SATURATED, 9), codec.encode_tension,
     codec.decode_tension, "85 ff ff ff 91 8d"),
    (0x030, Jog(0.25, True, 5), codec.encode_jog, codec.decode_jog, "c4 09 51 4c"),
    (0x030, Jog(-1.5, False, 0), codec.encode_jog, codec.decode_jog, "68 c5 00 21"),
    (0x031, Target(0.5, 2), codec.encode_target, codec.decode_target, "20 a1 07 00 20 af"),
    (0x010, EStop(True, 7, 1), codec.encode_estop, codec.decode_estop, "07 11 55"),
    (0x070, Heartbeat(4, 0x1234, 100000), codec.encode_heartbeat, codec.decode_heartbeat,
     "04 34 12 a0 86 01 00"),
    (0x780, TruthTipAngle(-0.3, 42), codec.encode_truth_tip_angle,
     codec.decode_truth_tip_angle, "20 6c fb ff 2a 00 00 00"),
    (0x781, TruthTipPosition(0.1, -0.02), codec.encode_truth_tip_position,
     codec.decode_truth_tip_position, "a0 86 01 00 e0 b1 ff ff"),
]
IDS = [f"{row[1].__class__.__name__}-{row[4][:5]}" for row in TABLE]


def approx_equal(a: object, b: object) -> bool:
    # Decoded floats are raw * scale: equal to the encoded value up to float rounding.
    return all(math.isclose(x, y, abs_tol=1e-12) if isinstance(x, float) else x == y
               for x, y in zip(vars(a).values(), vars(b).values(), strict=True))


@pytest.mark.parametrize(("frame_id", "value", "encode", "decode", "hexdata"), TABLE, ids=IDS)
def test_encode_gives_exact_bytes(frame_id, value, encode, decode, hexdata):
    msg = encode(frame_id, value)
    assert msg.arbitration_id == frame_id
    assert not msg.is_extended_id
    assert msg.data == bytes.fromhex(hexdata)
    assert msg.dlc == len(bytes.fromhex(hexdata))


@pytest.mark.parametrize(("frame_id", "value", "encode", "decode", "hexdata"), TABLE, ids=IDS)
def test_decode_of_exact_bytes_gives_value(frame_id, value, encode, decode, hexdata):
    decoded = decode(can.Message(arbitration_id=frame_id, is_extended_id=False,
                                 data=bytes.fromhex(hexdata)))
    assert type(decoded) is type(value)
    assert approx_equal(decoded, value)


def test_crc8_j1850_check_value_and_zero_vector():
    assert crc8_j1850(b"123456789") == 0x4B  # the catalogued check value of CRC-8/SAE-J1850
    assert crc8_j1850(b"") == 0x00


def test_crc_covers_the_frame_id():
    payload = bytes.fromhex("40 42 0f 00 0c fe 31")
    assert frame_crc(0x021, payload) != frame_crc(0x022, payload)


PROTECTED = [row for row in TABLE if row[0] in (0x021, 0x022, 0x041, 0x042, 0x030, 0x031, 0x010)]


@pytest.mark.parametrize(("frame_id", "value", "encode", "decode", "hexdata"), PROTECTED)
def test_any_single_bit_flip_in_a_protected_frame_fails_the_crc(frame_id, value, encode, decode,
                                                               hexdata):
    data = bytes.fromhex(hexdata)
    for bit in range(8 * len(data)):
        corrupted = bytearray(data)
        corrupted[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(FrameError) as info:
            decode(can.Message(arbitration_id=frame_id, data=bytes(corrupted)))
        assert info.value.reason is RejectReason.BAD_CRC


@pytest.mark.parametrize(("frame_id", "value", "encode", "decode", "hexdata"), TABLE, ids=IDS)
def test_wrong_dlc_is_rejected(frame_id, value, encode, decode, hexdata):
    data = bytes.fromhex(hexdata)
    for wrong in (data[:-1], data + b"\x00"):
        with pytest.raises(FrameError) as info:
            decode(can.Message(arbitration_id=frame_id, data=wrong))
        assert info.value.reason is RejectReason.WRONG_DLC


def test_protected_frame_on_another_id_fails_the_crc():
    msg = codec.encode_tension(0x041, Tension(2.5, TensionFlag.NONE, 1))
    with pytest.raises(FrameError) as info:
        codec.decode_tension(can.Message(arbitration_id=0x042, data=msg.data))
    assert info.value.reason is RejectReason.BAD_CRC


def test_unknown_enum_value_is_out_of_range():
    # control = 3 is reserved: build it with a valid CRC so only the enum check can reject it.
    payload = bytes.fromhex("00 00 00 00 00 00 03")
    data = payload + bytes((frame_crc(0x021, payload),))
    with pytest.raises(FrameError) as info:
        codec.decode_drive_command(can.Message(arbitration_id=0x021, data=data))
    assert info.value.reason is RejectReason.OUT_OF_RANGE


@pytest.mark.parametrize("bad", [math.nan, math.inf, 2148.0, -2148.0])
def test_encode_refuses_values_that_do_not_fit(bad):
    with pytest.raises(FrameEncodeError, match="position_setpoint_rad"):
        codec.encode_drive_command(0x021, DriveCommand(bad, 0.0, DriveControl.ENABLE, 0))
    assert issubclass(FrameEncodeError, ValueError)


def test_encode_refuses_extended_ids():
    with pytest.raises(FrameEncodeError):
        codec.encode_jog(0x800, Jog(0.0, False, 0))


def test_next_counter_wraps_at_16():
    assert [codec.next_counter(c) for c in (0, 14, 15)] == [1, 15, 0]


@settings(max_examples=200, derandomize=True)
@given(position=st.floats(-2147.0, 2147.0), velocity=st.floats(-32.7, 32.7),
       control=st.sampled_from(list(DriveControl)), counter=st.integers(0, 15))
def test_drive_command_round_trip_within_resolution(position, velocity, control, counter):
    msg = codec.encode_drive_command(0x021, DriveCommand(position, velocity, control, counter))
    back = codec.decode_drive_command(msg)
    assert abs(back.position_rad - position) <= 0.5e-6 + 1e-9
    assert abs(back.velocity_rad_s - velocity) <= 0.5e-3 + 1e-9
    assert (back.control, back.counter) == (control, counter)


@settings(max_examples=200, derandomize=True)
@given(tension=st.floats(-21000.0, 21000.0), flags=st.integers(0, 3), counter=st.integers(0, 15))
def test_tension_round_trip_resolution_is_better_than_1_millinewton(tension, flags, counter):
    msg = codec.encode_tension(0x041, Tension(tension, TensionFlag(flags), counter))
    back = codec.decode_tension(msg)
    assert abs(back.tension_n - tension) <= 0.5e-5 + 1e-9
    assert (int(back.flags), back.counter) == (flags, counter)


@pytest.mark.parametrize(("frame_id", "value", "encode", "decode", "hexdata"),
                         [row for row in TABLE if isinstance(row[1], DriveCommand)])
def test_drive_command_from_fields_gives_the_same_exact_bytes(frame_id, value, encode, decode,
                                                              hexdata):
    msg = codec.encode_drive_command_fields(frame_id, value.position_rad, value.velocity_rad_s,
                                            value.control, value.counter)
    assert msg.arbitration_id == frame_id and not msg.is_extended_id
    assert msg.data == bytes.fromhex(hexdata)
