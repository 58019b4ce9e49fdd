"""`WirearmDrive`: a drive speaking our DBC protocol (`DriveCommand` / `DriveStatus` frames),
and the protocol's registry entry."""

from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import can

from drivers.drives.base import (
    WARNING_FAULTS,
    DriveProtocol,
    DriveReading,
    DriveState,
    MotorDrive,
    reading_of,
)
from drivers.frame_supervisor import (
    CONFLICT_HOLD_S,
    CONTINUITY_MARGIN_S,
    FrameSupervisor,
    position_jump,
)
from drivers.health import Health, HealthState
from drivers.operator_auth import FrameSigner, load_key
from drivers.supervised import SupervisedDevice
from drivers.wirearm_codec import (
    COUNTER_MODULO,
    DriveControl,
    drive_status_fields,
    encode_drive_command_fields,
)

if TYPE_CHECKING:  # config.py builds on the registry, which builds on this module
    from drivers.config import BusConfig

# A status frame is kept as `codec.drive_status_fields` gives it (DriveStatus's fields in
# order): a `DriveStatus` per frame would cost more than the frame's decode and supervision.
_POSITION, _VELOCITY, _STATE, _FAULTS, _ACCEPTED_COUNTER, _COUNTER = range(6)
_COUNTER_OF = operator.itemgetter(_COUNTER)
_FAULT_BITS = int(~WARNING_FAULTS & 0x3F)  # the DriveFault bits that are faults
_WARNING_BITS = int(WARNING_FAULTS)
# `faults & bits` on a DriveFault runs Flag.__and__ in Python and builds a new member (~1 us);
# the int operation on the same value is one C call. Four of these run every cycle.
_bits_of = int.__and__


class WirearmDrive(SupervisedDevice[list[Any]], MotorDrive):
    """A drive speaking the wirearm DBC protocol (`DriveCommand` / `DriveStatus` frames)."""

    def __init__(self, name: str, command_id: int, status_id: int, *,
                 position_limit_rad: float, velocity_limit_rad_s: float,
                 stale_after_s: float, max_counter_step: int = 2,
                 log_interval_s: float = 1.0, signer: FrameSigner | None = None) -> None:
        self.name = name
        # While `auth.enabled`: each command is followed by its DriveAuth frame, which the
        # drive verifies before acting (drivers.command_auth); None: unsigned commands.
        self._signer = signer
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
        ids, node_id = config.ids, config.drives[index].node_id  # as `FrameIds` has them
        signer = None
        if config.auth.enabled:  # the key is checked here, at start-up
            setting = f"auth.drive_key_files[{index}]"
            signer = FrameSigner(load_key(config.auth.drive_key_files[index], setting),
                                 config.auth.drive_auth_base + node_id)
        return cls(f"drive{index + 1}", ids.drive_command_base + node_id,
                   ids.drive_status_base + node_id, signer=signer,
                   position_limit_rad=config.limits.pulley_position_limit_rad,
                   velocity_limit_rad_s=config.limits.pulley_velocity_limit_rad_s,
                   stale_after_s=config.timing.drive_stale_after_s,
                   max_counter_step=config.timing.max_counter_step,
                   log_interval_s=config.timing.log_interval_s)

    def _implausible(self, fields: list[Any]) -> str | None:
        position_rad, velocity_rad_s = fields[_POSITION], fields[_VELOCITY]
        # `outside(value, limit)` inline (abs(value) > limit): two status frames every cycle
        if abs(position_rad) > self._position_limit_rad:
            return f"position {position_rad:g} rad beyond {self._position_limit_rad:g}"
        if abs(velocity_rad_s) > self._velocity_limit_rad_s:
            return f"velocity {velocity_rad_s:g} rad/s beyond {self._velocity_limit_rad_s:g}"
        return None

    def _discontinuous(self, previous: list[Any], fields: list[Any],
                       elapsed_s: float) -> str | None:
        # `position_jump`'s test inline for the usual frame (a step within the limit, which
        # the function would pass as well); any other frame gets the function's verdict.
        limit = self._velocity_limit_rad_s
        if (abs(fields[_POSITION] - previous[_POSITION])
                <= limit * ((elapsed_s if elapsed_s > 0.0 else 0.0) + CONTINUITY_MARGIN_S)):
            return None
        return position_jump(previous[_POSITION], fields[_POSITION], elapsed_s, limit)

    def handle(self, msg: can.Message, now: float) -> bool:
        fields = self._rx.handle(msg, now)
        if fields is None:
            return False
        if _bits_of(fields[_FAULTS], _WARNING_BITS):
            self.warning_frames += 1
        return True

    def command_frames(self, position_rad: float, velocity_rad_s: float, enable: bool,
                       now: float) -> list[can.Message]:
        """One `DriveCommand` frame (and its DriveAuth frame while authentication is on);
        raises `FrameEncodeError` (a ValueError) if out of range."""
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
        return [frame] if self._signer is None else self._signer.signed(frame)

    def request_fault_reset(self) -> None:
        self._reset_requested = True

    def status(self) -> DriveReading | None:
        latest, received_s = self._rx.latest, self._rx.last_valid_s
        if latest is None or received_s is None:
            return None
        # Asked once a cycle, by the read phase's snapshot (the command guard judges on the
        # snapshot): a reading cached per (frame, command counter) would never be asked again.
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
        return self.health_record(state, detail)

    def health_state(self, now: float) -> HealthState:
        rx = self._rx
        received_s, latest = rx.last_valid_s, rx.latest
        # `rx.freshness(now)`, inline: this runs for both drives every cycle
        if received_s is None or latest is None or now - received_s > rx.stale_after_s:
            return HealthState.STALE
        # `faults != 0`, not `bool(faults)`: int comparison instead of Flag.__bool__
        # Warning bits (COMMAND_REJECTED: the drive dropped a bad command frame, which any
        # node can cause with one garbage frame) are counted, never a drive fault.
        if (latest[_STATE] is DriveState.FAULT or _bits_of(latest[_FAULTS], _FAULT_BITS)
                or now - rx.conflict_s <= CONFLICT_HOLD_S):  # `rx.conflicted(now)`
            return HealthState.FAULTED
        return HealthState.FRESH


@dataclass(frozen=True)
class WirearmSettings:
    """A wirearm drive has no keys of its own: its ids and limits are the bus's."""


PROTOCOL = DriveProtocol(name="wirearm", settings=WirearmSettings,
                         make_driver=WirearmDrive.from_config, wirearm_frames=True)
