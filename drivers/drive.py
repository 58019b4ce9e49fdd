"""Motor drives behind one interface: `MotorDrive`, and our DBC protocol `WirearmDrive`.

The executive only ever talks to `MotorDrive`: `startup()` once, then every cycle `handle()`
for received frames (through the `BusReader`), `poll(now)` and `command_frames(...)` for the
frames to send (through one `BusWriter.send_all`), and `status()`/`health()` for the
controller. CiA 402 (NMT/SDO start-up, SYNC per cycle) and ODrive (axis-state requests) fit the
same shape: their extra traffic goes out through `poll`, their readiness through `health`.
"""

from __future__ import annotations

import abc
import operator
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import can

from drivers.codec import (
    COUNTER_MODULO,
    WARNING_FAULTS,
    DriveControl,
    DriveFault,
    DriveState,
    drive_status_fields,
    encode_drive_command_fields,
)
from drivers.config import BusConfig, FrameIds
from drivers.health import Health, HealthState
from drivers.receiver import FrameSupervisor, outside, position_jump


@dataclass(frozen=True)
class DriveReading:
    """The latest valid status of a drive, and when (caller's clock) it arrived."""

    position_rad: float
    velocity_rad_s: float
    state: DriveState
    faults: DriveFault
    received_s: float
    command_lag: int  # commands sent since the one the drive last accepted (0 = up to date)


_new_instance = object.__new__
_store = object.__setattr__


def reading_of(position_rad: float, velocity_rad_s: float, state: DriveState,
               faults: DriveFault, received_s: float, command_lag: int) -> DriveReading:
    """`DriveReading(...)`, stored in one step: `status()` is asked for every drive every
    cycle, and a frozen dataclass's `__init__` pays one `object.__setattr__` call per field
    (1.6 µs here for six). The instance is the same: frozen, equal, replaceable."""
    reading = _new_instance(DriveReading)
    _store(reading, "__dict__", {
        "position_rad": position_rad, "velocity_rad_s": velocity_rad_s, "state": state,
        "faults": faults, "received_s": received_s, "command_lag": command_lag})
    return reading


# A status frame is kept as `codec.drive_status_fields` gives it (DriveStatus's fields in
# order): a `DriveStatus` per frame would cost more than the frame's decode and supervision.
_POSITION, _VELOCITY, _STATE, _FAULTS, _ACCEPTED_COUNTER, _COUNTER = range(6)
_COUNTER_OF = operator.itemgetter(_COUNTER)
_FAULT_BITS = int(~WARNING_FAULTS & 0x3F)  # the DriveFault bits that are faults


class MotorDrive(abc.ABC):
    """One pulley drive, whatever its protocol."""

    name: str

    @abc.abstractmethod
    def receive_ids(self) -> Sequence[int]:
        """The frame IDs this drive consumes (for the dispatcher and kernel filters)."""

    @abc.abstractmethod
    def handle(self, msg: can.Message, now: float) -> bool:
        """Consume one received frame; True if it was valid and used."""

    @abc.abstractmethod
    def command_frames(self, position_rad: float, velocity_rad_s: float, enable: bool,
                       now: float) -> list[can.Message]:
        """This cycle's setpoint frames (pulley angle, feedforward), ready to send."""

    @abc.abstractmethod
    def status(self) -> DriveReading | None:
        """The latest valid status, or None before the first one. Check `health` for age."""

    @abc.abstractmethod
    def health(self, now: float) -> Health:
        """FRESH / STALE / FAULTED and the rejection counts."""

    def health_state(self, now: float) -> HealthState:
        """`health(now).state` alone: what the loop checks every cycle, so back-ends override
        it to skip building the `Health` (the counts and the detail text)."""
        return self.health(now).state

    def pulley_torque_nm(self, now: float) -> float | None:
        """The torque the drive reports at the pulley (N*m), if fresh; None where the protocol
        gives none (ours: `drivers.torque_reading`)."""
        del now
        return None

    @abc.abstractmethod
    def request_fault_reset(self) -> None:
        """Ask the drive to clear latched faults with the next command frames."""

    def startup(self, bus: can.BusABC) -> None:
        """One-off configuration before the loop starts (CiA 402: NMT, PDO mapping by SDO).

        May block; never called from the loop. Our protocol needs nothing.
        """
        del bus

    def poll(self, now: float) -> list[can.Message]:
        """Extra frames this cycle besides the setpoints, sent with them (none so far: the
        CiA 402 SYNC goes out with the first CiA 402 drive's `command_frames`)."""
        del now
        return []

    def final_frames(self) -> list[can.Message]:
        """Frames that make the last commands take effect when no cycle follows (leaving the
        loop): a synchronous CiA 402 RPDO waits for a SYNC. None for our protocol."""
        return []


class WirearmDrive(MotorDrive):
    """A drive speaking the wirearm DBC protocol (`DriveCommand` / `DriveStatus` frames)."""

    def __init__(self, name: str, command_id: int, status_id: int, *,
                 position_limit_rad: float, velocity_limit_rad_s: float,
                 stale_after_s: float, max_counter_step: int = 2,
                 log_interval_s: float = 1.0) -> None:
        self.name = name
        self.command_id = command_id
        self._position_limit_rad = position_limit_rad
        self._velocity_limit_rad_s = velocity_limit_rad_s
        self._rx = FrameSupervisor(
            name, status_id, drive_status_fields, _COUNTER_OF, self._implausible,
            stale_after_s=stale_after_s, max_counter_step=max_counter_step,
            log_interval_s=log_interval_s, continuous=self._discontinuous)
        self._tx_counter = COUNTER_MODULO - 1  # so the first command carries counter 0
        self.warning_frames = 0  # status frames with a warning bit (COMMAND_REJECTED)
        self._reset_requested = False

    @classmethod
    def from_config(cls, config: BusConfig, index: int) -> WirearmDrive:
        ids = FrameIds(config)
        return cls(f"drive{index + 1}", ids.drive_command[index], ids.drive_status[index],
                   position_limit_rad=config.limits.pulley_position_limit_rad,
                   velocity_limit_rad_s=config.limits.pulley_velocity_limit_rad_s,
                   stale_after_s=config.timing.drive_stale_after_s,
                   max_counter_step=config.timing.max_counter_step,
                   log_interval_s=config.timing.log_interval_s)

    def _implausible(self, fields: list[Any]) -> str | None:
        position_rad, velocity_rad_s = fields[_POSITION], fields[_VELOCITY]
        if outside(position_rad, self._position_limit_rad):
            return f"position {position_rad:g} rad beyond {self._position_limit_rad:g}"
        if outside(velocity_rad_s, self._velocity_limit_rad_s):
            return f"velocity {velocity_rad_s:g} rad/s beyond {self._velocity_limit_rad_s:g}"
        return None

    def _discontinuous(self, previous: list[Any], fields: list[Any],
                       elapsed_s: float) -> str | None:
        return position_jump(previous[_POSITION], fields[_POSITION], elapsed_s,
                             self._velocity_limit_rad_s)

    def receive_ids(self) -> Sequence[int]:
        return (self._rx.frame_id,)

    def handle(self, msg: can.Message, now: float) -> bool:
        fields = self._rx.handle(msg, now)
        if fields is None:
            return False
        if fields[_FAULTS] & WARNING_FAULTS:
            self.warning_frames += 1
        return True

    def command_frames(self, position_rad: float, velocity_rad_s: float, enable: bool,
                       now: float) -> list[can.Message]:
        """One `DriveCommand` frame; raises `FrameEncodeError` (a ValueError) if out of range."""
        del now  # our drive needs no time; the interface has it for SYNC-driven back-ends
        if self._reset_requested:
            control = DriveControl.FAULT_RESET
        else:
            control = DriveControl.ENABLE if enable else DriveControl.DISABLE
        counter = (self._tx_counter + 1) % COUNTER_MODULO  # next_counter, inline
        frame = encode_drive_command_fields(self.command_id, position_rad, velocity_rad_s,
                                            control, counter)
        # Only advance after a successful encode: a rejected setpoint must not leave a gap.
        self._tx_counter = counter
        self._reset_requested = False
        return [frame]

    def request_fault_reset(self) -> None:
        self._reset_requested = True

    def status(self) -> DriveReading | None:
        latest, received_s = self._rx.latest, self._rx.last_valid_s
        if latest is None or received_s is None:
            return None
        lag = (self._tx_counter - latest[_ACCEPTED_COUNTER]) % COUNTER_MODULO
        return reading_of(latest[_POSITION], latest[_VELOCITY], latest[_STATE],
                          latest[_FAULTS], received_s, lag)

    def health(self, now: float) -> Health:
        state = self.health_state(now)
        detail = ""
        latest = self._rx.latest
        if state is HealthState.FAULTED and latest is not None:
            detail = f"drive state {latest[_STATE].name}, faults {latest[_FAULTS]!r}"
            if self._rx.conflicted(now):
                detail += "; another node sends this drive's status (counter conflict)"
        if self.warning_frames:
            detail += f"{'; ' if detail else ''}{self.warning_frames} status frames warned " \
                      "COMMAND_REJECTED"
        return Health(state, self._rx.last_valid_s, self._rx.accepted,
                      self._rx.rejections.counts(), detail)

    def health_state(self, now: float) -> HealthState:
        rx = self._rx
        received_s, latest = rx.last_valid_s, rx.latest
        # `rx.freshness(now)`, inline: this runs for both drives every cycle
        if received_s is None or latest is None or now - received_s > rx.stale_after_s:
            return HealthState.STALE
        # `faults != 0`, not `bool(faults)`: int comparison instead of Flag.__bool__
        # Warning bits (COMMAND_REJECTED: the drive dropped a bad command frame, which any
        # node can cause with one garbage frame) are counted, never a drive fault.
        if (latest[_STATE] is DriveState.FAULT or latest[_FAULTS] & _FAULT_BITS
                or rx.conflicted(now)):
            return HealthState.FAULTED
        return HealthState.FRESH


def make_drives(config: BusConfig) -> list[MotorDrive]:
    """The configured drives, each with the back-end its `protocol` names.

    Of the CiA 402 drives, the first one produces the bus's SYNC (one per cycle, before every
    RPDO of the cycle: the executive asks the drives for their frames in order), so every
    drive applies the previous cycle's RPDO at it, whatever order the controller transmits.
    """
    # Imported here: the back-end modules build on this one (MotorDrive, DriveReading).
    from drivers.cia402 import Cia402Drive, cia402_settings
    from drivers.odrive import OdriveDrive, odrive_settings

    cia402 = [i for i, d in enumerate(config.drives) if d.protocol == "cia402"]
    drives: list[MotorDrive] = []
    for index, drive in enumerate(config.drives):
        name = f"drive{index + 1}"
        if drive.protocol == "wirearm":
            drives.append(WirearmDrive.from_config(config, index))
        elif drive.protocol == "cia402":
            drives.append(Cia402Drive(name, cia402_settings(config, index),
                                      produces_sync=index == cia402[0]))
        elif drive.protocol == "odrive":
            drives.append(OdriveDrive(name, odrive_settings(config, index)))
        else:  # the schema only admits known protocols; this guards a half-added one
            raise ValueError(f"drive protocol {drive.protocol!r} has no back-end yet")
    return drives
