"""CRC-8 SAE J1850 (AUTOSAR `Crc_CalculateCRC8`): poly 0x1D, init 0xFF, final XOR 0xFF.

Check value: `crc8_j1850(b"123456789") == 0x4B`. The frame protection covers the 11-bit frame ID
(two bytes, little endian) and then every payload byte before the CRC byte, so a frame that
arrives on the wrong ID (a mis-configured node, a gateway bug) fails its check like corrupted data.
"""

from __future__ import annotations

from collections.abc import Iterable

_POLY = 0x1D


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ _POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table()


def crc8_j1850(data: Iterable[int]) -> int:
    """CRC-8 SAE J1850 of `data` (bytes or ints 0..255)."""
    crc = 0xFF
    for byte in data:
        crc = _TABLE[crc ^ byte]
    return crc ^ 0xFF


def _id_register(frame_id: int) -> int:
    """The CRC register after the frame ID's two bytes (LE), before the final XOR."""
    table = _TABLE
    return table[table[0xFF ^ (frame_id & 0xFF)] ^ ((frame_id >> 8) & 0xFF)]


# Every protected frame's CRC starts from its ID's register: the 2,048 standard IDs' values,
# looked up instead of two table steps per frame.
_ID_REGISTERS = tuple(_id_register(frame_id) for frame_id in range(0x800))
# What the register holds after a whole intact frame, its CRC byte included: the CRC byte is
# the register r before it, XOR 0xFF, so the step over it always lands on TABLE[0xFF] (and,
# the table being a permutation, only an intact frame lands there).
_INTACT_RESIDUE = _TABLE[0xFF]


def frame_crc(frame_id: int, payload_without_crc: bytes | bytearray) -> int:
    """The end-to-end CRC of a protected frame: over the frame ID (LE, 2 bytes), then payload."""
    # crc8_j1850 over the concatenation, without building it (this runs for every frame)
    table = _TABLE
    crc = _ID_REGISTERS[frame_id] if 0 <= frame_id < 0x800 else _id_register(frame_id)
    for byte in payload_without_crc:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def frame_intact(frame_id: int, data: bytes | bytearray) -> bool:
    """Whether a protected frame's last byte is the `frame_crc` of its ID and the bytes before
    it: the same test as comparing them, in one pass over `data` and without slicing it."""
    table = _TABLE
    crc = _ID_REGISTERS[frame_id] if 0 <= frame_id < 0x800 else _id_register(frame_id)
    for byte in data:
        crc = table[crc ^ byte]
    return crc == _INTACT_RESIDUE
