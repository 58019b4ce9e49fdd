"""A fake clock, and a scripted device bus for executive tests that need no physics: two
wirearm drives that follow their last command at once, two load cells that read whatever the
test says.

`DeviceBus` is a `can.BusABC` handed to the `Executive` through its constructor. Each
`emit(now)` queues one status frame per drive and one tension frame per load cell, all valid
(counters, CRC), so the executive's receive path is the real one; `send` decodes the drive
commands the executive writes. With the tensions left at the pretension the executive walks
STARTUP -> WAIT_DEVICES -> PRETENSION -> READY -> RUN in `pretension_settle_s` plus a few
cycles, instead of the seconds a simulated plant needs.
"""

from __future__ import annotations

from collections import deque

import can

from controller.config import ArmConfig
from controller.control_config import ControlConfig
from drivers import BusConfig
from drivers.config import FrameIds
from drivers.wirearm_codec import (
    DriveControl,
    DriveFault,
    DriveState,
    DriveStatus,
    Tension,
    TensionFlag,
    decode_drive_command,
    encode_drive_status,
    encode_tension,
    next_counter,
)
from firmware_host.core.executive import (
    CycleReport,
    Executive,
)
from firmware_host.core.telemetry import (
    TelemetryWriter,
)


class FakeClock:
    """A `firmware_host.core.timing.Clock` on simulated seconds: `sleep_until` jumps there, and
    `spend` stands for a cycle's compute time (to make cycles overrun)."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline_s: float) -> None:
        self.t = max(self.t, deadline_s)

    def spend(self, seconds: float) -> None:
        self.t += seconds


class DeviceBus(can.BusABC):
    """Drives and load cells behind a bus, one frame each per `emit(now)`."""

    def __init__(self, config: BusConfig, tension_n: tuple[float, float] = (2.0, 2.0)) -> None:
        super().__init__(channel="fake-devices")
        self.ids = FrameIds(config)
        self.tension_n = tension_n
        self.position_rad = [0.0, 0.0]
        self.control = [DriveControl.DISABLE, DriveControl.DISABLE]
        self.accepted_counter = [0, 0]
        self.commands: list[tuple[float, float]] = []  # positions commanded, per send pair
        self._counter = 0
        self._pending: deque[can.Message] = deque()
        self._command_index = {frame_id: index
                               for index, frame_id in enumerate(self.ids.drive_command)}
        self._half: dict[int, float] = {}

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        index = self._command_index.get(msg.arbitration_id)
        if index is None:
            return  # heartbeats and anything else: nobody here listens
        command = decode_drive_command(msg)
        self.control[index] = command.control
        self.accepted_counter[index] = command.counter
        if command.control is DriveControl.ENABLE:
            self.position_rad[index] = command.position_rad
        self._half[index] = command.position_rad
        if len(self._half) == 2:
            self.commands.append((self._half[0], self._half[1]))
            self._half = {}

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self._pending.popleft() if self._pending else None), False

    def queue(self, msg: can.Message) -> None:
        """A frame from another node (a pendant), delivered at the next drain."""
        self._pending.append(msg)

    def emit(self, now: float) -> None:
        """Each device's frame for this instant (`now` is unused: the executive stamps
        arrival with its own clock when it drains)."""
        del now
        for index in range(2):
            enabled = self.control[index] is DriveControl.ENABLE
            self._pending.append(encode_drive_status(self.ids.drive_status[index], DriveStatus(
                self.position_rad[index], 0.0,
                DriveState.ENABLED if enabled else DriveState.DISABLED, DriveFault.NONE,
                self.accepted_counter[index], self._counter)))
            self._pending.append(encode_tension(self.ids.tension[index], Tension(
                self.tension_n[index], TensionFlag.NONE, self._counter)))
        self._counter = next_counter(self._counter)


def make_executive(arm: ArmConfig, control: ControlConfig, config: BusConfig,
                   telemetry: TelemetryWriter | None = None) -> tuple[Executive, DeviceBus]:
    """An executive on a fresh `DeviceBus` (shut the bus down after use)."""
    bus = DeviceBus(config)
    return Executive(bus, arm, control, config, telemetry=telemetry), bus


def step(executive: Executive, bus: DeviceBus, now: float, dt: float,
         overrun_streak: int = 0) -> CycleReport:
    """One cycle at `now`: the devices answer first, then the executive runs (given the
    overrun streak `run_loop` would give it)."""
    bus.emit(now)
    return executive.cycle(now, dt, overrun_streak=overrun_streak)
