"""Which drives the executive commands enabled each cycle, and since when.

Whether drives are enabled is the state's `STATE_POLICY` row: from pretension on. In FAULT
they are enabled only to hold a taken zero, and only a drive that was ENABLED when the fault
began and has stayed so: one that dropped out (safe torque off, a local stop, its own fault)
is never switched back on before RESET.
Before the zero, and in ESTOP, they are disabled: their brakes hold.
"""

from __future__ import annotations

from collections.abc import Sequence

from drivers import MotorDrive
from drivers.drives.base import DriveState
from drivers.health import HealthState
from firmware_host.core.cycle_inputs import DeviceSnapshot, fresh_status
from firmware_host.core.state_machine import StatePolicy


class DriveEnables:
    """The per-drive enable decision, the FAULT hold latch and the enable period's start."""

    def __init__(self, drives: Sequence[MotorDrive]) -> None:
        self.drives = list(drives)
        # In FAULT, the drives allowed to stay enabled (to hold); None outside FAULT.
        self._holding: list[bool] | None = None
        self._first_enable_s: float | None = None  # when this period's first enable went out

    def decide(self, policy: StatePolicy, zeroed: bool, devices: DeviceSnapshot | None,
               now: float) -> tuple[bool, bool]:
        """This cycle's enable flag per drive (see the module docstring), from the cycle's
        snapshot (`devices`), or from the drives where the cycle failed before taking it."""
        if policy.drives_enabled:
            return self.uniform(True, now)
        if not policy.holds_zero or not zeroed:
            return self.uniform(False, now)
        if devices is not None:
            fresh, enabled = HealthState.FRESH, DriveState.ENABLED
            enabled_now = [health is fresh and state is enabled for health, state
                           in zip(devices.drive_health, devices.drive_states, strict=True)]
        else:
            enabled_now = [_readable_state(drive, now) is DriveState.ENABLED
                           for drive in self.drives]
        if self._holding is None:
            self._holding = enabled_now
        else:
            self._holding = [was and now for was, now in zip(self._holding, enabled_now,
                                                              strict=True)]
        self._note(any(self._holding), now)
        return self._holding[0], self._holding[1]

    def uniform(self, enable: bool, now: float) -> tuple[bool, bool]:
        self._note(enable, now)
        return enable, enable

    def new_period(self) -> None:
        """Pretension starts: the enable grace counts from its first enable command."""
        self._first_enable_s = None

    def end_fault(self) -> None:
        """RESET: the next fault starts a new hold latch."""
        self._holding = None

    def enabled_longer_than(self, grace_s: float, now: float) -> bool:
        """Whether the enable commands have gone out for more than `grace_s`."""
        return self._first_enable_s is not None and now - self._first_enable_s > grace_s

    def _note(self, enable: bool, now: float) -> None:
        # The drives' enable grace counts from the first enable command; a disable ends it.
        if not enable:
            self._first_enable_s = None
        elif self._first_enable_s is None:
            self._first_enable_s = now


def _readable_state(drive: MotorDrive, now: float) -> DriveState | None:
    """The drive's last reported state if it is FRESH; None where there is none, it is stale or
    faulted, or it cannot be read (a driver that raises here is disabled, and the other drive
    still holds). One stale or faulted cycle drops the drive from the hold for good."""
    status = fresh_status(drive, now, "disabling it")
    return None if status is None else status.state
