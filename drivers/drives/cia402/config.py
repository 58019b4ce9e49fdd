"""The keys of a CiA 402 drive in `configs/bus.yaml` (its section of a `drives:` entry)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from controller.config.paths import shipped_root
from controller.config.schema import spec
from drivers.drives.base import heartbeat_problems
from drivers.drives.cia402.codec import VELOCITY_UNITS, interpolation_time_period

CONFIG_ROOT = shipped_root()  # a relative `eds` resolves against it


@dataclass(frozen=True)
class Cia402Config:
    gear_ratio: float = spec(default=1.0, min=0.001, max=1000.0,
                             doc="motor revolutions per pulley revolution")
    counts_per_rev: int = spec(default=16384, min=4, max=1 << 24,
                               doc="drive increments per motor revolution")
    velocity_unit: str = spec(
        default="inc/s", choices=tuple(VELOCITY_UNITS),
        doc="unit of the drive's velocities, 0x606C (TPDO2) and 0x6081 (profile velocity): "
            "inc/s (CiA 402's increments per second), or motor rpm, 0.1rpm, 0.01rpm, 0.001rpm "
            "(as the drive's own setting, e.g. an EPOS4's 0x60A9, says)")
    eds: str = spec(default="configs/cia402_servo.eds",
                    doc="the drive's EDS file, relative to the directory holding configs/ "
                        "(the repository, or an install's share/wirearm)")
    cycle_period_s: float = spec(default=0.002, unit="s", min=0.0001, max=0.1,
                                 doc="the control loop period: SYNC period 0x1006 and, in CSP, "
                                     "interpolation time period 0x60C2")
    heartbeat_period_s: float = spec(default=0.02, unit="s", min=0.001, max=10.0,
                                     doc="the drive's heartbeat period (written to 0x1017)")
    heartbeat_timeout_s: float = spec(
        default=0.1, unit="s", min=0.002, max=30.0,
        doc="no heartbeat this long: drive FAULTED; > heartbeat_period_s")
    watchdog_timeout_s: float = spec(
        default=0.05, unit="s", min=0.0, max=10.0,
        doc="drive-side setpoint watchdog: RPDO deadline 0x1400:05, 0 = off")
    sdo_timeout_s: float = spec(
        default=0.3, unit="s", min=0.01, max=30.0,
        doc="how long start-up waits for each SDO answer (canopen retries once)")
    rated_torque_nm: float = spec(
        default=0.5, unit="N*m", min=1e-4, max=1000.0,
        doc="the motor's rated torque (0x6076, its motor data): 0x6077, the torque "
            "actual value in TPDO2, is in per mille of it")
    torque_tolerance: float = spec(
        default=0.1, min=0.0, max=1.0,
        doc="relative uncertainty of the drive's torque reading (rated torque, gear "
            "efficiency): the torque cross-check's bound grows with it")
    friction_torque_nm: float = spec(
        default=0.006, unit="N*m", min=0.0, max=100.0,
        doc="the largest torque the drive spends on its own friction (bearings, gearbox), at "
            "the pulley: in its torque reading, not in the wire")

    def eds_path(self) -> Path:
        path = Path(self.eds)
        return path if path.is_absolute() else CONFIG_ROOT / path


def cia402_problems(settings: Cia402Config, key: str) -> list[tuple[str, object, str]]:
    """What `Cia402Config` alone cannot check: the heartbeat pair, the EDS, the cycle."""
    problems = heartbeat_problems(key, settings.heartbeat_timeout_s,
                                  settings.heartbeat_period_s)
    if not settings.eds_path().is_file():
        problems.append((f"{key}.eds", settings.eds, f"no such file: {settings.eds_path()}"))
    try:  # CSP's interpolation time period 0x60C2 = the cycle period, exactly
        interpolation_time_period(round(settings.cycle_period_s * 1e6))
    except ValueError as err:
        problems.append((f"{key}.cycle_period_s", settings.cycle_period_s,
                         f"{err}, e.g. 0.002 or 0.0025"))
    return problems
