"""Analytical redundancy from the drives: each load cell against its drive's torque.

A drive that reports its torque (CiA 402 0x6077, ODrive Iq; `drivers.torque_reading`) gives
a second, independent measurement of its wire's tension: at the pulley the motor's torque is
the wire's pull plus the drive's own friction, so

    T_drive = torque_at_pulley / pulley_radius,   |T_cell - T_drive| <= bound,

    bound = torque_tolerance * |T_drive| + friction_torque_nm / r + quantum / r + cell margin
            + LAG_CYCLES * |T_cell - T_cell a cycle before|

with `torque_tolerance` (the rated torque's or torque constant's accuracy and the gear's
efficiency) and `friction_torque_nm` from each drive's bus.yaml entry, the quantum of the
reading (CiA 402: one per mille of the rated torque through the gear) and the load cell's own
offset and noise; the last term is the two readings' age difference (a TPDO taken at the
previous cycle's SYNC, an ODrive Iq at its own rate, a cell sampled now, while a jog moves
the tension at hundreds of N/s). A load cell beyond its bound for `MISMATCH_S` while its
drive is enabled is TORQUE_MISMATCH: a forged, stuck or mis-scaled reading (issue 17,
finding 3). Our own protocol's DriveStatus carries no torque, so with wirearm drives there is
no check (`TorqueCrossCheck.for_bus` returns None): only the model cross-check
(`firmware_host.core.tension_check`).

A few scalar comparisons per cycle, no arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from drivers.config import BusConfig, DriveConfig
from drivers.drives.base import DriveState
from drivers.drives.registry import drive_protocol

MISMATCH_S = 0.05  # beyond the bound this long (a TPDO and a cell sampled a few ms apart)
LOAD_CELL_MARGIN_N = 0.25  # the load cell's offset and noise (0.5 % of a 50 N cell)
LAG_CYCLES = 3.0  # how many cycles a torque reading may lag the load cell's


@dataclass(frozen=True)
class TorqueBound:
    """One drive's bound: relative (of the drive's tension) and absolute (N)."""

    relative: float
    absolute_n: float


def reports_torque(drive: DriveConfig) -> bool:
    """Whether the drive's protocol reports a torque (its registry entry says)."""
    return drive_protocol(drive.protocol).torque_quantum_nm is not None


def torque_bound(drive: DriveConfig, pulley_radius_m: float) -> TorqueBound:
    """The bound of one drive's tension from its torque, from its bus.yaml uncertainties."""
    settings = drive.settings  # a protocol's with a torque reading (`reports_torque`)
    quantum = drive_protocol(drive.protocol).torque_quantum_nm
    quantum_nm = 0.0 if quantum is None else quantum(settings)
    absolute_n = (settings.friction_torque_nm + quantum_nm) / pulley_radius_m + LOAD_CELL_MARGIN_N
    return TorqueBound(settings.torque_tolerance, absolute_n)


class TorqueCrossCheck:
    """Per wire: the load cell against the tension its drive's torque gives."""

    def __init__(self, pulley_radius_m: float, bounds: Sequence[TorqueBound | None]) -> None:
        self._inverse_radius = 1.0 / pulley_radius_m
        self._bounds = tuple(bounds)
        self.residual_n: list[float | None] = [None] * len(self._bounds)
        self.max_residual_n = 0.0  # the largest |residual| seen (benchmarks, docs)
        self.max_ratio = 0.0  # the largest |residual| / bound seen
        self._previous_cell_n: list[float | None] = [None] * len(self._bounds)
        self._beyond_since_s: float | None = None

    @classmethod
    def for_bus(cls, bus: BusConfig, pulley_radius_m: float) -> TorqueCrossCheck | None:
        """The check for the drives that report a torque; None if none does."""
        bounds = [torque_bound(drive, pulley_radius_m) if reports_torque(drive)
                  else None for drive in bus.drives]
        if all(bound is None for bound in bounds):
            return None
        return cls(pulley_radius_m, bounds)

    def reset(self) -> None:
        self._beyond_since_s = None
        self._previous_cell_n = [None] * len(self._bounds)

    def check(self, torque_nm: Sequence[float | None],
              drive_states: Sequence[DriveState | None],
              tension_n: Sequence[float | None], now: float) -> bool:
        """True once some load cell has been beyond its bound for `MISMATCH_S`. Only wires
        whose drive is ENABLED (a held brake takes the wire's pull, not the motor) and whose
        torque (`MotorDrive.pulley_torque_nm`, read with the cycle's snapshot) and tension
        readings are both there."""
        beyond = False
        for index, bound in enumerate(self._bounds):
            if bound is None or drive_states[index] is not DriveState.ENABLED:
                continue
            wire_torque_nm, cell_n = torque_nm[index], tension_n[index]
            previous_n, self._previous_cell_n[index] = self._previous_cell_n[index], cell_n
            if wire_torque_nm is None or cell_n is None:
                continue
            drive_n = wire_torque_nm * self._inverse_radius
            residual = cell_n - drive_n
            self.residual_n[index] = residual
            lag_n = 0.0 if previous_n is None else LAG_CYCLES * abs(cell_n - previous_n)
            limit = bound.relative * abs(drive_n) + bound.absolute_n + lag_n
            size = abs(residual)
            self.max_residual_n = max(self.max_residual_n, size)
            self.max_ratio = max(self.max_ratio, size / limit)
            beyond = beyond or size > limit
        if not beyond:
            self._beyond_since_s = None
            return False
        if self._beyond_since_s is None:
            self._beyond_since_s = now
        return now - self._beyond_since_s >= MISMATCH_S
