"""The ControllerCommand frame: exact bytes, protection, and OperatorInput.take_command()."""

from __future__ import annotations

import can
import pytest

from drivers import wirearm_codec as codec
from drivers.config import BusConfig, FrameIds
from drivers.crc import frame_crc
from drivers.errors import FrameError
from drivers.health import RejectReason
from drivers.jog import OperatorInput
from drivers.layout import ALL_LAYOUTS, CONTROLLER_COMMAND
from drivers.wirearm_codec import ControllerCommand, ControllerCommandKind

CONFIG = BusConfig()
IDS = FrameIds(CONFIG)

# byte 0 command, byte 1 high nibble counter (low nibble reserved, 0), byte 2 CRC-8.
TABLE = [
    (ControllerCommand(ControllerCommandKind.NONE, 0), "00 00 11"),
    (ControllerCommand(ControllerCommandKind.RESET, 1), "01 10 90"),
    (ControllerCommand(ControllerCommandKind.RUN, 2), "02 20 0e"),
    (ControllerCommand(ControllerCommandKind.STOP, 15), "03 f0 ba"),
]


def crc8_sae_j1850_bitwise(data: bytes) -> int:
    """A second, bit-at-a-time CRC so the table does not only check the codec against itself."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def command_frame(kind: ControllerCommandKind, counter: int) -> can.Message:
    return codec.encode_controller_command(IDS.command, ControllerCommand(kind, counter))


def test_default_id_is_0x032_between_target_and_tension():
    assert IDS.command == 0x032
    assert IDS.target < IDS.command < min(IDS.tension)
    assert IDS.command in IDS.controller_receive_ids()
    assert IDS.named_ids()["ControllerCommand"] == 0x032
    assert CONTROLLER_COMMAND in ALL_LAYOUTS and CONTROLLER_COMMAND.protected


def test_enum_values_are_the_documented_wire_values():
    assert {k.name: int(k) for k in ControllerCommandKind} == {
        "NONE": 0, "RESET": 1, "RUN": 2, "STOP": 3}


@pytest.mark.parametrize(("value", "hexdata"), TABLE, ids=[r[0].command.name for r in TABLE])
def test_exact_bytes_both_ways(value, hexdata):
    msg = codec.encode_controller_command(0x032, value)
    assert (msg.arbitration_id, msg.is_extended_id, msg.dlc) == (0x032, False, 3)
    assert msg.data == bytes.fromhex(hexdata)
    assert codec.decode_controller_command(msg) == value
    data = bytes.fromhex(hexdata)
    assert data[2] == crc8_sae_j1850_bitwise(bytes((0x32, 0x00)) + data[:2])


def test_every_single_bit_flip_fails_the_crc():
    data = bytes.fromhex("02 20 0e")
    for bit in range(24):
        corrupted = bytearray(data)
        corrupted[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(FrameError) as info:
            codec.decode_controller_command(can.Message(arbitration_id=0x032,
                                                        data=bytes(corrupted)))
        assert info.value.reason is RejectReason.BAD_CRC


def test_a_command_replayed_on_another_id_fails_the_crc():
    msg = codec.encode_controller_command(0x033, ControllerCommand(ControllerCommandKind.RUN, 2))
    assert msg.data == bytes.fromhex("02 20 93")
    with pytest.raises(FrameError) as info:
        codec.decode_controller_command(can.Message(arbitration_id=0x032, data=msg.data))
    assert info.value.reason is RejectReason.BAD_CRC


def test_unknown_command_value_is_out_of_range_even_with_a_good_crc():
    payload = bytes((4, 0x30))
    data = payload + bytes((frame_crc(0x032, payload),))
    with pytest.raises(FrameError) as info:
        codec.decode_controller_command(can.Message(arbitration_id=0x032, data=data))
    assert info.value.reason is RejectReason.OUT_OF_RANGE


def test_wrong_dlc_is_rejected():
    with pytest.raises(FrameError) as info:
        codec.decode_controller_command(can.Message(arbitration_id=0x032, data=b"\x02\x20"))
    assert info.value.reason is RejectReason.WRONG_DLC


def test_take_command_returns_the_newest_once():
    operator = OperatorInput.from_config(CONFIG)
    assert operator.take_command() is None
    assert operator.handle(command_frame(ControllerCommandKind.RESET, 0), 0.0)
    assert operator.take_command() is ControllerCommandKind.RESET
    assert operator.take_command() is None
    operator.handle(command_frame(ControllerCommandKind.RUN, 1), 0.1)
    operator.handle(command_frame(ControllerCommandKind.STOP, 2), 0.1)
    assert operator.take_command() is ControllerCommandKind.STOP
    assert operator.take_command() is None


def test_none_advances_the_counter_but_never_cancels_a_pending_command():
    operator = OperatorInput.from_config(CONFIG)
    operator.handle(command_frame(ControllerCommandKind.RESET, 0), 0.0)
    assert operator.handle(command_frame(ControllerCommandKind.NONE, 1), 0.01)
    assert operator.take_command() is ControllerCommandKind.RESET
    operator.handle(command_frame(ControllerCommandKind.NONE, 2), 0.02)
    assert operator.take_command() is None


def test_replayed_or_corrupted_commands_are_counted_not_acted_on():
    operator = OperatorInput.from_config(CONFIG)
    operator.handle(command_frame(ControllerCommandKind.RUN, 5), 0.0)
    operator.take_command()
    assert not operator.handle(command_frame(ControllerCommandKind.RUN, 5), 0.01)  # replay
    good = command_frame(ControllerCommandKind.RESET, 6)
    bad = can.Message(arbitration_id=IDS.command, data=bytes(good.data[:2]) + b"\x00")
    assert not operator.handle(bad, 0.02)
    assert operator.take_command() is None
    assert operator.health(0.02).rejected == {RejectReason.COUNTER_REPEAT: 1,
                                              RejectReason.BAD_CRC: 1}
    assert operator.handle(good, 0.03)
    assert operator.take_command() is ControllerCommandKind.RESET


def test_counter_resynchronises_after_a_pause():
    # A restarted jog tool begins at counter 0 again; after a second's pause that is accepted.
    operator = OperatorInput.from_config(CONFIG)
    operator.handle(command_frame(ControllerCommandKind.RUN, 7), 0.0)
    operator.take_command()
    assert operator.handle(command_frame(ControllerCommandKind.STOP, 0), 5.0)
    assert operator.take_command() is ControllerCommandKind.STOP


def test_command_id_is_configurable_and_checked_for_collisions():
    from dataclasses import replace

    from drivers.config import IdConfig

    config = replace(CONFIG, ids=IdConfig(command_id=0x035))
    ids = FrameIds(config)
    assert ids.command == 0x035 and 0x035 in OperatorInput.from_config(config).receive_ids()
    clash = replace(CONFIG, ids=IdConfig(command_id=0x031))
    assert any("already used by" in why for _, _, why in clash.validate())


def test_estops_from_two_nodes_with_the_same_counter_both_stop() -> None:
    from drivers.config import BusConfig, FrameIds
    from drivers.jog import OperatorInput
    from drivers.wirearm_codec import EStop, encode_estop

    config = BusConfig()
    operator = OperatorInput.from_config(config)
    estop_id = FrameIds(config).estop
    assert operator.handle(encode_estop(estop_id, EStop(False, 0x10, 0)), 0.0)
    assert operator.handle(encode_estop(estop_id, EStop(True, 0x11, 0)), 0.01)  # same counter
    assert operator.estop_requested and operator.estop_source_node == 0x11
    assert operator.handle(encode_estop(estop_id, EStop(True, 0x11, 0)), 0.02)  # a repeat too
    assert operator.estop_presses == 2
