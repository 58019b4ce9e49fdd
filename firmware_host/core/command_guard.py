"""The last check before a setpoint goes on the bus: bounded commands, always.

The control law limits its own commands, but it starts from whatever the drives reported in its
first cycle and clamps travel only once the zero is taken. A forged or wrong status would then
be the first setpoint. So every ENABLE command passes here, whatever state or mode made it:

- ENABLE only to a drive whose health is FRESH (not STALE, not FAULTED) and whose last state is
  not FAULT: a drive we cannot trust is never switched on;
- the setpoint moves from the last enabled setpoint (or, for the first one of an enable period,
  from the drive's measured position, which passed the continuity check) by at most the
  command rate limit times the period;
- it stays inside a travel window around the position where the enable period began (the
  pretension take-up, then twice the travel: the zero lies within take-up plus travel of it);
- an ENABLE whose setpoint is more than `enable_offset_rad` off the measured position is sent as
  DISABLE (the drive brakes; the watchdog then sees a drive that is not enabled).

Disabled setpoints are not limited: a disabled drive does not move to them.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from controller.control_config import ControlConfig
from drivers import MotorDrive
from drivers.drives.base import DriveState
from drivers.health import HealthState
from firmware_host.core.cycle_inputs import DeviceSnapshot, fresh_status

log = logging.getLogger("firmware_host.executive")

# A rounding allowance on the rate limit: the control law's own limited step must pass.
_RATE_SLACK_RAD = 1e-9


class CommandGuard:
    """Per-drive bounds on the setpoints the executive sends enabled (module docstring)."""

    def __init__(self, drives: Sequence[MotorDrive], control: ControlConfig) -> None:
        self.drives = list(drives)
        self.rate_limit_rad_s = control.pulley_velocity_limit_rad_s
        self.travel_window_rad = (2.0 * control.pulley_travel_rad
                                  + control.pretension_take_up_rad_s
                                  * control.pretension_timeout_s)
        # Twice the following-error limit: a drive this far off its setpoint is not following.
        self.enable_offset_rad = 2.0 * control.following_error_limit_rad
        self._last_enabled_rad: list[float | None] = [None] * len(self.drives)
        self._window_centre_rad: list[float | None] = [None] * len(self.drives)
        self.limited = 0  # setpoints moved by the rate or travel bound
        self.enables_refused = 0  # ENABLEs sent as DISABLE (drive untrusted or setpoint off)

    def restart(self) -> None:
        """RESET: the next enable period starts from the drives' measured positions."""
        self._last_enabled_rad = [None] * len(self.drives)
        self._window_centre_rad = [None] * len(self.drives)

    def bound(self, index: int, setpoint_rad: float, enable: bool, dt: float,
              now: float, devices: DeviceSnapshot | None = None) -> tuple[float, bool]:
        """(setpoint, enable) as they may go out for drive `index` this cycle, judged on the
        cycle's snapshot `devices` (or on the drive itself where there is none)."""
        if not enable:
            self._last_enabled_rad[index] = None
            return setpoint_rad, False
        drive = self.drives[index]
        measured = (_trusted_position(drive, now) if devices is None
                    else _trusted_in_snapshot(devices, index))
        if measured is None:
            return self._refuse(index, setpoint_rad, f"{drive.name} is not trusted")
        last = self._last_enabled_rad[index]
        base = measured if last is None else last
        step = self.rate_limit_rad_s * dt + _RATE_SLACK_RAD
        bounded = base + min(max(setpoint_rad - base, -step), step)
        centre = self._window_centre_rad[index]
        if centre is None:
            centre = self._window_centre_rad[index] = measured
        window = self.travel_window_rad
        bounded = centre + min(max(bounded - centre, -window), window)
        if bounded != setpoint_rad:
            self.limited += 1
        if abs(bounded - measured) > self.enable_offset_rad:
            return self._refuse(index, bounded,
                                f"{drive.name}: setpoint {bounded:g} rad is "
                                f"{bounded - measured:+g} rad off its position {measured:g}")
        self._last_enabled_rad[index] = bounded
        return bounded, True

    def _refuse(self, index: int, setpoint_rad: float, why: str) -> tuple[float, bool]:
        self.enables_refused += 1
        self._last_enabled_rad[index] = None
        if self.enables_refused == 1 or self.enables_refused % 500 == 0:  # rate-limited log
            log.error("ENABLE refused (%d so far): %s", self.enables_refused, why)
        return setpoint_rad, False


def _trusted_in_snapshot(devices: DeviceSnapshot, index: int) -> float | None:
    """As `_trusted_position`, from what the read phase saw of drive `index`."""
    if (devices.drive_health[index] is not HealthState.FRESH
            or devices.drive_states[index] in (None, DriveState.FAULT)):
        return None
    return devices.pulley_angle_rad[index]


def _trusted_position(drive: MotorDrive, now: float) -> float | None:
    """The drive's measured position if its health is FRESH and its state not FAULT, else
    None (a driver that raises here is not trusted either)."""
    status = fresh_status(drive, now, "not enabling it")
    if status is None or status.state is DriveState.FAULT:
        return None
    return status.position_rad
