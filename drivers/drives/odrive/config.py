"""The keys of an ODrive axis in `configs/bus.yaml` (its section of a `drives:` entry)."""

from __future__ import annotations

from dataclasses import dataclass

from controller.config.schema import spec
from drivers.drives.base import heartbeat_problems


@dataclass(frozen=True)
class OdriveConfig:
    gear_ratio: float = spec(default=1.0, min=0.001, max=1000.0,
                             doc="motor revolutions per pulley revolution")
    heartbeat_period_s: float = spec(
        default=0.02, unit="s", min=0.001, max=10.0,
        doc="the axis's heartbeat period, axis.config.can.heartbeat_msg_rate_ms (set over USB)")
    heartbeat_timeout_s: float = spec(
        default=0.1, unit="s", min=0.002, max=30.0,
        doc="no heartbeat this long: drive FAULTED; > heartbeat_period_s")
    watchdog_timeout_s: float = spec(
        default=0.05, unit="s", min=0.0, max=10.0,
        doc="drive-side setpoint watchdog, axis.config.watchdog_timeout (set over USB)")
    input_vel_scale: float = spec(
        default=0.001, unit="rev/s", min=1e-6, max=1.0,
        doc="Vel_FF of Set_Input_Pos per count, axis.config.can.input_vel_scale "
            "(0.6.x; 0.001 by default, set over USB)")
    input_torque_scale: float = spec(
        default=0.001, unit="Nm", min=1e-6, max=1.0,
        doc="Torque_FF of Set_Input_Pos per count, axis.config.can.input_torque_scale "
            "(0.6.x; 0.001 by default)")
    torque_constant_nm_per_a: float = spec(
        default=0.04, unit="N*m/A", min=1e-5, max=100.0,
        doc="the motor's torque constant (motor.config.torque_constant), which turns "
            "Iq (Get_Iq) into torque")
    torque_tolerance: float = spec(
        default=0.1, min=0.0, max=1.0,
        doc="relative uncertainty of the drive's torque reading (torque constant, gear "
            "efficiency): the torque cross-check's bound grows with it")
    friction_torque_nm: float = spec(
        default=0.006, unit="N*m", min=0.0, max=100.0,
        doc="the largest torque the drive spends on its own friction (bearings, gearbox), at "
            "the pulley: in its torque reading, not in the wire")


def odrive_problems(settings: OdriveConfig, key: str) -> list[tuple[str, object, str]]:
    """What `OdriveConfig` alone cannot check: the heartbeat pair."""
    return heartbeat_problems(key, settings.heartbeat_timeout_s, settings.heartbeat_period_s)
