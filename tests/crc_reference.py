"""An independent CRC-8 SAE J1850 for the tests: the textbook bit-by-bit form (MSB first,
poly 0x1D, init 0xFF, final XOR 0xFF). `drivers.crc` uses a table and folds the frame id in
without building its bytes, so the two share no code."""

from __future__ import annotations


def reference_crc8_j1850(data: bytes) -> int:
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def reference_frame_crc(frame_id: int, payload: bytes) -> int:
    """The protected frame's CRC: over the 11-bit id (2 bytes, little endian), then payload."""
    return reference_crc8_j1850(frame_id.to_bytes(2, "little") + payload)
