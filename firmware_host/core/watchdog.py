"""Watchdogs: turn device health and measurements into at most one fault reason per cycle.

Detection bounds (documented in docs/controller.md), with P the loop period:
- stale load cell or drive status: bus.yaml `timing.tension_stale_after_s` /
  `timing.drive_stale_after_s` after the last valid frame, plus <= 1 P;
- drive fault / load-cell fault flag / a drive no longer ENABLED: the first valid frame
  that reports it, plus <= 1 P (drives get `drive_enable_grace_s` from the first enable
  command to report ENABLED);
- over-tension: the first valid tension above the limit, plus <= 1 P;
- slack (broken) wire while tracking: `slack_cycles` periods below half the minimum tension;
- jog stream lost while the deadman was held: `jog_stale_after_s` (< 100 ms), plus <= 1 P;
- overrun streak: `overrun_fault_streak` consecutive overrunning cycles;
- following error (a stuck pulley): |command - measured| > `following_error_limit_rad` for
  `FOLLOWING_CYCLES` periods while the drives are enabled;
- tension tracking lost: |desired - measured| > `tension_error_fault_n` for
  `TENSION_ERROR_CYCLES` periods while tracking.
"""

from __future__ import annotations

import math

from controller.config.schema import ConfigError
from controller.control_config import ControlConfig
from drivers.config import BusConfig
from drivers.drives.base import DriveState
from drivers.health import HealthState
from firmware_host.core.cycle_inputs import DeviceSnapshot
from firmware_host.core.state_machine import FaultReason

SLACK_CYCLES = 10
FOLLOWING_CYCLES = 10
TENSION_ERROR_CYCLES = 25


class Watchdog:
    """Stateful only where a fault needs persistence (slack count, jogging memory)."""

    def __init__(self, control: ControlConfig) -> None:
        self.control = control
        self.reset()

    def reset(self) -> None:
        """Forget the counted cycles (a RESET starts the supervision afresh)."""
        self._slack_cycles = 0
        self._following_cycles = 0
        self._tension_error_cycles = 0
        self._was_jogging = False

    def devices_present(self, snapshot: DeviceSnapshot) -> bool:
        """All four devices send valid, fresh, unfaulted data and both drives have finished
        starting (a drive only takes the enable transition once it is DISABLED)."""
        ready = all(s in (DriveState.DISABLED, DriveState.ENABLED) for s in snapshot.drive_states)
        return snapshot.all_fresh and ready

    def check(self, snapshot: DeviceSnapshot, tracking: bool, drives_enabled: bool = False, *,
              overrun_streak: int = 0, commanded_rad: tuple[float, float] | None = None,
              desired_tension_n: tuple[float, float] | None = None) -> FaultReason:
        """The first fault found this cycle (in order of severity), or NONE.

        `drives_enabled`: the drives should by now report ENABLED (a drive that disabled
        itself, e.g. on its own watchdog or an e-stop from elsewhere, is a drive fault).
        `overrun_streak`: consecutive overrunning cycles before this one (the loop's count).
        `commanded_rad`, `desired_tension_n`: the last pulley command sent and the tensions the
        last cycle asked for (None before the first).
        """
        # The pairs unrolled rather than loops, any() or generators: this runs every cycle.
        # The order of the tests is the severity order, and the stateful tests (following,
        # slack, tension tracking, jog) only count in cycles that reach them.
        if snapshot.bus_off:
            return FaultReason.BUS_OFF
        (health1, health2), (state1, state2) = snapshot.drive_health, snapshot.drive_states
        faulted, stale, enabled = HealthState.FAULTED, HealthState.STALE, DriveState.ENABLED
        # Both drives fine (the usual cycle) in one test; otherwise drive 1's tests, then
        # drive 2's, in that order (the pairs' loop, which builds its tuples only here).
        if (health1 is faulted or health1 is stale or health2 is faulted or health2 is stale
                or (drives_enabled and (state1 is not enabled or state2 is not enabled))):
            for health, state in ((health1, state1), (health2, state2)):
                if health is faulted:
                    return FaultReason.DRIVE_FAULT
                if health is stale:
                    return FaultReason.DRIVE_STALE
                if drives_enabled and state is not enabled:
                    return FaultReason.DRIVE_FAULT
        if drives_enabled and self._not_following(commanded_rad, snapshot.pulley_angle_rad):
            return FaultReason.FOLLOWING_ERROR
        cell1, cell2 = snapshot.load_cell_health
        if cell1 is faulted:
            return FaultReason.LOADCELL_FAULT
        if cell1 is stale:
            return FaultReason.LOADCELL_STALE
        if cell2 is faulted:
            return FaultReason.LOADCELL_FAULT
        if cell2 is stale:
            return FaultReason.LOADCELL_STALE
        control = self.control
        tension1, tension2 = snapshot.tension_n
        over = control.over_tension_fault_n
        if (tension1 is not None and tension1 > over) or (tension2 is not None
                                                          and tension2 > over):
            return FaultReason.OVER_TENSION
        if self._slack(tension1, tension2, tracking):
            return FaultReason.SLACK_WIRE
        if self._tension_lost(desired_tension_n, snapshot.tension_n, tracking):
            return FaultReason.TENSION_TRACKING
        if self._jog_lost(snapshot):
            return FaultReason.JOG_LOST
        if overrun_streak >= control.overrun_fault_streak:
            return FaultReason.OVERRUN_STREAK
        return FaultReason.NONE

    def _not_following(self, command: tuple[float, float] | None,
                       measured: tuple[float | None, float | None]) -> bool:
        """A pulley that stays far from its command: stuck, jammed or overloaded."""
        behind = False
        if command is not None:  # the pair unrolled (no zip per cycle)
            limit = self.control.following_error_limit_rad
            (command1, command2), (measured1, measured2) = command, measured
            behind = ((measured1 is not None and abs(command1 - measured1) > limit)
                      or (measured2 is not None and abs(command2 - measured2) > limit))
        self._following_cycles = self._following_cycles + 1 if behind else 0
        return self._following_cycles >= FOLLOWING_CYCLES

    def _tension_lost(self, desired: tuple[float, float] | None,
                      measured: tuple[float | None, float | None], tracking: bool) -> bool:
        """A tension far from what the loop asks, persistently: a pulley that cannot pay out
        or reel in (jammed, overloaded), long before its following error shows."""
        off = False
        if tracking and desired is not None:  # the pair unrolled (no zip per cycle)
            limit = self.control.tension_error_fault_n
            (desired1, desired2), (measured1, measured2) = desired, measured
            off = ((measured1 is not None and math.isfinite(desired1)
                    and abs(desired1 - measured1) > limit)
                   or (measured2 is not None and math.isfinite(desired2)
                       and abs(desired2 - measured2) > limit))
        self._tension_error_cycles = self._tension_error_cycles + 1 if off else 0
        return self._tension_error_cycles >= TENSION_ERROR_CYCLES

    def _slack(self, tension1: float | None, tension2: float | None, tracking: bool) -> bool:
        slack = False
        if tracking:
            threshold = 0.5 * self.control.min_tension_n
            slack = ((tension1 is not None and tension1 < threshold)
                     or (tension2 is not None and tension2 < threshold))
        self._slack_cycles = self._slack_cycles + 1 if slack else 0
        return self._slack_cycles >= SLACK_CYCLES

    def _jog_lost(self, snapshot: DeviceSnapshot) -> bool:
        """Frames stopped while the deadman was held: the pendant (or its link) died.

        A released deadman on a live stream is a normal stop, not a fault.
        """
        lost = self._was_jogging and not snapshot.jog_fresh
        self._was_jogging = snapshot.jog_fresh and snapshot.jog_deadman
        return lost


def check_freshness_windows(bus_config: BusConfig, control: ControlConfig) -> None:
    """A freshness window shorter than two loop periods would call every device stale."""
    minimum = 2.0 / control.loop_rate_hz
    for key in ("drive_stale_after_s", "tension_stale_after_s"):
        value = getattr(bus_config.timing, key)
        if value < minimum:
            raise ConfigError("bus config", f"timing.{key}", value,
                              f"must be at least two loop periods ({minimum:g} s at "
                              f"loop_rate_hz = {control.loop_rate_hz:g})")
