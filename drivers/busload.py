"""Bus load of the wirearm frame set on classic CAN (worst-case bit stuffing) and CAN FD."""

from __future__ import annotations

from dataclasses import dataclass

from drivers.layout import AUTH, DRIVE_COMMAND, DRIVE_STATUS, HEARTBEAT, JOG, TENSION

# Classic base frame: SOF 1, ID 11, RTR 1, IDE 1, r0 1, DLC 4, data, CRC 15 are stuffed;
# CRC delimiter 1, ACK 2, EOF 7 and intermission 3 are not.
_STUFFED_FIXED_BITS = 34
_UNSTUFFED_BITS = 13

HEARTBEAT_RATE_HZ = 10.0
JOG_RATE_HZ = 50.0


def classic_frame_bits(dlc: int, worst_case_stuffing: bool = True) -> int:
    """Bits on the wire for one 11-bit-ID classic CAN frame with `dlc` data bytes.

    Worst case: one stuff bit after every 4 stuffed bits after the first (the 1 + 4k pattern).
    """
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN dlc must be 0..8, got {dlc}")
    stuffed = _STUFFED_FIXED_BITS + 8 * dlc
    stuff = (stuffed - 1) // 4 if worst_case_stuffing else 0
    return stuffed + stuff + _UNSTUFFED_BITS


@dataclass(frozen=True)
class BusLoad:
    loop_rate_hz: float
    frames_per_s: float
    bits_per_s: float
    percent_of_bitrate: float


def cyclic_frames() -> list[int]:
    """DLCs of the frames sent every control cycle: 2 commands, 2 statuses, 2 tensions."""
    return [DRIVE_COMMAND.dlc] * 2 + [DRIVE_STATUS.dlc] * 2 + [TENSION.dlc] * 2


def bus_load(loop_rate_hz: float, bitrate: float = 1e6,
             worst_case_stuffing: bool = True, signed_drive_commands: bool = False) -> BusLoad:
    """Load of the control traffic plus heartbeat (10 Hz) and jog (50 Hz) at `loop_rate_hz`;
    `signed_drive_commands`: with each DriveCommand's 8-byte DriveAuth frame (auth on, wirearm
    drives: drivers.command_auth)."""
    cycle = cyclic_frames() + ([AUTH.dlc] * 2 if signed_drive_commands else [])
    cycle_bits = sum(classic_frame_bits(d, worst_case_stuffing) for d in cycle)
    slow_bits = (HEARTBEAT_RATE_HZ * classic_frame_bits(HEARTBEAT.dlc, worst_case_stuffing)
                 + JOG_RATE_HZ * classic_frame_bits(JOG.dlc, worst_case_stuffing))
    frames = loop_rate_hz * len(cycle) + HEARTBEAT_RATE_HZ + JOG_RATE_HZ
    bits = loop_rate_hz * cycle_bits + slow_bits
    return BusLoad(loop_rate_hz, frames, bits, 100.0 * bits / bitrate)
