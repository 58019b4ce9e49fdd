"""What one cycle's read phase gathers: the devices, the operator's requests, the loop timing.

The executive reads once, at the start of a cycle (`Executive.read`), and hands the result to
the supervisor and the control update; nothing later in the cycle asks a device again
(ros2_control's hardware `read()` filling the state interfaces its controllers use).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

from drivers.drives.base import DriveReading, DriveState, MotorDrive
from drivers.health import HealthState
from drivers.jog import JogReading
from firmware_host.core.state_machine import Event

__all__ = ["NO_EVENTS", "CycleInputs", "DeviceSnapshot", "JogSource"]

NO_EVENTS: tuple[Event, ...] = ()  # the requests of almost every cycle (no new tuple)


class JogSource(Protocol):
    """A jog source beside the pendant (the Foxglove Teleop panel:
    `firmware_host.apps.foxglove.remote_jog.RemoteJog`), asked once per read phase."""

    def jog(self, now: float, *, refuse: bool = False) -> JogReading | None:
        """This cycle's reading, or None when the source has no session (the pendant's is
        used). `refuse`: an e-stop is requested, a session must end at once."""
        ...


@dataclass(slots=True)
class DeviceSnapshot:
    """What the devices said in one cycle: the read phase's part that came off the bus.

    Only readings: the controller's memory (what it commanded and asked for last) and the
    loop's timing are handed to `Watchdog.check` beside it. Device health as its state only
    (`Health.state`): that is all a cycle decides on, and the full `Health` (counts, detail
    text) is for reports, asked of the drivers when needed.
    Built once per cycle and read, never changed, by that cycle only: a slotted plain
    dataclass, since a frozen one's `__init__` (one `object.__setattr__` per field) costs
    three times as much.
    """

    load_cell_health: tuple[HealthState, HealthState]
    drive_health: tuple[HealthState, HealthState]
    tension_n: tuple[float | None, float | None]
    bus_off: bool
    jog_fresh: bool
    jog_deadman: bool
    drive_states: tuple[DriveState | None, DriveState | None]
    pulley_angle_rad: tuple[float | None, float | None] = (None, None)
    jog_rate_rad_s: float = 0.0  # 0 unless the jog is fresh and its deadman held
    # The drives' torque at the pulley, where the protocol reports one (the torque cross-check)
    pulley_torque_nm: tuple[float | None, float | None] = (None, None)

    @property
    def all_fresh(self) -> bool:
        """Both load cells and both drives FRESH (not stale, not faulted)."""
        fresh = HealthState.FRESH
        (cell1, cell2), (drive1, drive2) = self.load_cell_health, self.drive_health
        return cell1 is fresh and cell2 is fresh and drive1 is fresh and drive2 is fresh


@dataclass(slots=True)
class CycleInputs:
    """Everything a cycle decides on, gathered by its read phase.

    `devices`: the load cells, drives, bus and pendant. The operator's part: `requests`, the
    RUN/STOP/RESET queued by `Executive.request` and sent on the command frame, in that order;
    `estop_pressed_now`, an e-stop press in this cycle's drain (it outranks a RESET in the
    same drain); `estop_requested`, a press latched until RESET; `estop_asserted`, a node
    still holding its e-stop (a RESET is then refused); `goal_rad`, a new tip target (acted on
    only in a state that follows targets). The loop's part: `overrun_streak` and
    `missed_deadlines` so far (`firmware_host.core.timing.DeadlineSchedule`), this cycle's
    `lateness_s` and the previous cycle's `compute_s`.
    """

    devices: DeviceSnapshot
    requests: tuple[Event, ...]
    estop_pressed_now: bool
    estop_requested: bool
    estop_asserted: bool
    goal_rad: float | None
    overrun_streak: int = 0
    missed_deadlines: int = 0
    lateness_s: float = 0.0
    compute_s: float = 0.0


def fresh_status(drive: MotorDrive, now: float, consequence: str) -> DriveReading | None:
    """The drive's latest status if its health is FRESH, else None: what the read phase would
    have seen of it, asked directly where a cycle failed before its read. A driver that raises
    here gives None too, logged with what the caller does about it (`consequence`)."""
    try:
        if drive.health_state(now) is not HealthState.FRESH:
            return None
        return drive.status()
    except Exception:
        logging.getLogger("firmware_host.executive").exception(
            "cannot read %s; %s", drive.name, consequence)
        return None
