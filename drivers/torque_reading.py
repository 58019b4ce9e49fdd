"""The torque a drive reports, at the pulley, for the tension cross-check.

CiA 402 drives report the torque actual value (0x6077, per mille of the rated torque 0x6076,
at the motor) and ODrive the motor current Iq (Get_Iq; torque = Iq x torque constant); both
through the gear are the torque at the pulley, which the wire's tension x pulley radius and
the drive's own friction make up. Our protocol's DriveStatus has no torque.
"""

from __future__ import annotations

import math


class TorqueReading:
    """The latest torque (N*m at the pulley) a drive reported, and when (caller's clock)."""

    __slots__ = ("_received_s", "_stale_after_s", "_torque_nm", "rejected")

    def __init__(self, stale_after_s: float) -> None:
        self._stale_after_s = stale_after_s
        self._torque_nm: float | None = None
        self._received_s = -math.inf
        self.rejected = 0  # non-finite readings dropped

    def update(self, torque_nm: float, now: float) -> None:
        if not math.isfinite(torque_nm):
            self.rejected += 1
            return
        self._torque_nm = torque_nm
        self._received_s = now

    def fresh(self, now: float) -> float | None:
        """The torque if it arrived within the drive's freshness window, else None."""
        if now - self._received_s > self._stale_after_s:
            return None
        return self._torque_nm


def pulley_torque_of_permille(permille: int, rated_torque_nm: float, gear_ratio: float) -> float:
    """CiA 402 0x6077 (per mille of the motor's rated torque) as N*m at the pulley."""
    return permille * 1e-3 * rated_torque_nm * gear_ratio


def pulley_torque_of_iq(iq_a: float, torque_constant_nm_per_a: float, gear_ratio: float) -> float:
    """ODrive Iq (A) as N*m at the pulley."""
    return iq_a * torque_constant_nm_per_a * gear_ratio
