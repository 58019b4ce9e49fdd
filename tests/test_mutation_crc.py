"""The frame CRC against an independent CRC-8 SAE J1850, for frame ids above 0x100.

The reference (`tests/crc_reference.py`, the textbook bit-by-bit form) is first checked against
the AUTOSAR test vectors. Every id here has a high byte: a CRC that ignored it would match the
reference only by chance, and never on all of them.
"""

from __future__ import annotations

import dataclasses

import can
import pytest

from drivers import wirearm_codec as codec
from drivers.config import BusConfig, FrameIds, IdConfig
from drivers.crc import crc8_j1850, frame_crc
from drivers.loadcell import LoadCell
from drivers.wirearm_codec import Tension, TensionFlag
from tests.crc_reference import reference_crc8_j1850, reference_frame_crc

# AUTOSAR "Specification of CRC Routines", CRC8 (SAE J1850) check values.
AUTOSAR_VECTORS = [
    ("00000000", 0x59), ("F20183", 0x37), ("0FAA0055", 0x79), ("00FF5511", 0xB8),
    ("332255AABBCCDDEEFF", 0xCB), ("926B55", 0x8C), ("FFFFFFFF", 0x74),
]


@pytest.mark.parametrize(("data", "expected"), AUTOSAR_VECTORS)
def test_the_reference_and_the_driver_give_the_autosar_check_values(data: str,
                                                                     expected: int) -> None:
    assert reference_crc8_j1850(bytes.fromhex(data)) == expected
    assert crc8_j1850(bytes.fromhex(data)) == expected


def test_the_check_value_of_the_standard_string() -> None:
    assert reference_crc8_j1850(b"123456789") == 0x4B


# (frame id, payload before the CRC, CRC): computed once with the reference above, kept as
# literals so that a change to the reference itself shows up too.
KNOWN_ANSWERS = [
    (0x100, bytes(5), 0x4C),
    (0x141, bytes.fromhex("0a0b0c0d0e"), 0xDD),
    (0x2A5, bytes.fromhex("deadbeef"), 0x03),
    (0x7FF, bytes.fromhex("00112233445566"), 0x6E),
    (0x7FF, b"", 0xAC),
]


@pytest.mark.parametrize(("frame_id", "payload", "expected"), KNOWN_ANSWERS,
                         ids=[f"0x{i:03x}-{len(p)}B" for i, p, _ in KNOWN_ANSWERS])
def test_frame_crc_covers_both_bytes_of_the_id(frame_id: int, payload: bytes,
                                              expected: int) -> None:
    assert reference_frame_crc(frame_id, payload) == expected
    assert frame_crc(frame_id, payload) == expected


def test_ids_that_differ_only_in_the_high_byte_get_different_crcs() -> None:
    payload = bytes.fromhex("0102030405")
    crcs = {frame_crc(high << 8 | 0x41, payload) for high in range(8)}
    assert len(crcs) == 8  # one CRC per id: a frame on the wrong id fails its check
    for high in range(8):
        frame_id = high << 8 | 0x41
        assert frame_crc(frame_id, payload) == reference_frame_crc(frame_id, payload)


HIGH_IDS = IdConfig(estop_id=0x110, drive_command_base=0x120, jog_id=0x130, target_id=0x131,
                    command_id=0x132, tension_base=0x340, drive_status_base=0x350,
                    heartbeat_id=0x370)


def test_a_tension_frame_on_a_configured_high_id_carries_the_reference_crc() -> None:
    config = BusConfig(ids=HIGH_IDS)
    assert config.validate() == []
    frame_id = FrameIds(config).tension[0]
    assert frame_id == 0x341
    msg = codec.encode_tension(frame_id, Tension(3.5, TensionFlag.NONE, 7))
    data = bytes(msg.data)
    assert data[-1] == reference_frame_crc(frame_id, data[:-1])
    cell = LoadCell.from_config(config, 0)
    assert cell.handle(msg, 0.0)
    # The same bytes on the id that differs only in its high byte (0x141 vs 0x341) fail.
    low_config = BusConfig(ids=dataclasses.replace(HIGH_IDS, tension_base=0x140))
    moved = can.Message(arbitration_id=0x141, data=data, is_extended_id=False)
    assert not LoadCell.from_config(low_config, 0).handle(moved, 0.0)
