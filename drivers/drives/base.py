"""Motor drives behind one interface: `MotorDrive`, its `DriveReading`, and the protocol-neutral
`DriveState`/`DriveFault` every back-end reports in. `DriveProtocol` is what one back-end
registers (`drivers.drives.registry`); this module imports no back-end.

The executive only ever talks to `MotorDrive`: `startup()` once, then every cycle `handle()`
for received frames (through the `BusReader`), `command_frames(...)` for the frames to send
(through one `BusWriter.send_all`), and `status()`/`health()` for the controller. CiA 402
(NMT/SDO start-up, SYNC per cycle) and ODrive (axis-state requests) fit the same shape: their
extra traffic goes out with `command_frames`, their readiness through `health`.
"""

from __future__ import annotations

import abc
import enum
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import can

from drivers.health import Health, HealthState

if TYPE_CHECKING:  # only for the factory signatures: config.py builds on this module
    from drivers.config import BusConfig


class DriveState(enum.IntEnum):
    """What a drive is doing, whatever its protocol (the wirearm DriveStatus carries it as is;
    the CiA 402 and ODrive back-ends map their own states onto it)."""

    DISABLED = 0
    ENABLED = 1
    FAULT = 2
    STARTING = 3


class DriveFault(enum.IntFlag):
    """Why a drive is faulted, whatever its protocol (the wirearm DriveStatus bits as is)."""

    NONE = 0
    OVERCURRENT = 1
    OVERTEMPERATURE = 2
    UNDERVOLTAGE = 4
    FOLLOWING_ERROR = 8
    COMMAND_TIMEOUT = 16  # the drive's own watchdog: no valid command in time
    COMMAND_REJECTED = 32  # the drive saw bad CRC / counter in our commands (a warning)


# Status bits that warn but do not mean the drive is faulted: counted, never latched.
WARNING_FAULTS = DriveFault.COMMAND_REJECTED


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

    def final_frames(self) -> list[can.Message]:
        """Frames that make the last commands take effect when no cycle follows (leaving the
        loop): a synchronous CiA 402 RPDO waits for a SYNC. None for our protocol."""
        return []


@dataclass(frozen=True)
class DriveProtocol:
    """One drive protocol's registry entry: everything the rest of the code asks of it.

    `settings` is the frozen schema dataclass of the protocol's keys in a `drives:` entry of
    bus.yaml (beside `node_id` and `protocol`); `frame_ids(node_id)` names the frames of the
    protocol's own (none for wirearm: its DriveCommand/DriveStatus are `FrameIds`'), and
    `to_controller` which of those names the controller receives. `id_block(node_id)`, if set,
    names every id of the block such a node takes as its own (ODrive: node_id << 5 .. + 31),
    for the id-clash check.
    `validate(settings, key)` returns (key, value, allowed) problems of the section.
    `make_driver(config, index)` builds drive `index` of a bus configuration. `emulation` is
    "module:function" of the simulated plant's emulated firmware (`function(motor, drive,
    start_s)`), imported only by `sim/`: drivers never import the plant; None = the plant's
    own `SimDrive` speaks the protocol (wirearm). `default_node_ids` are two node ids that fit
    beside the wirearm frames at the shipped id bases (`wirearm demo --drive`).
    """

    name: str
    settings: type[Any]
    make_driver: Callable[[BusConfig, int], MotorDrive]
    frame_ids: Callable[[int], dict[str, int]] = lambda node_id: {}
    to_controller: frozenset[str] = frozenset()
    id_block: Callable[[int], dict[str, int]] | None = None
    validate: Callable[[Any, str], list[tuple[str, object, str]]] = lambda settings, key: []
    emulation: str | None = None
    default_node_ids: tuple[int, int] = (1, 2)
    wirearm_frames: bool = False  # the drive speaks our DriveCommand/DriveStatus
    # The resolution (N*m at the pulley) of the torque the drive reports, from its settings;
    # None: it reports none. A protocol with one has `torque_tolerance` and
    # `friction_torque_nm` settings and overrides `MotorDrive.pulley_torque_nm`: the
    # torque cross-check (firmware_host/core/torque_check.py) covers it then.
    torque_quantum_nm: Callable[[Any], float] | None = None


def heartbeat_problems(key: str, heartbeat_timeout_s: float,
                       heartbeat_period_s: float) -> list[tuple[str, object, str]]:
    """A heartbeat timeout that one period would trip (protocols with a heartbeat)."""
    if heartbeat_timeout_s <= heartbeat_period_s:
        return [(f"{key}.heartbeat_timeout_s", heartbeat_timeout_s,
                 f"must exceed heartbeat_period_s ({heartbeat_period_s})")]
    return []
