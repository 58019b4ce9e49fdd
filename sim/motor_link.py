"""How an emulated drive firmware (CiA 402 slave, ODrive node) commands the plant's motor model.

The plant's `SimDrive` is the motor, its position loop, brake and fault latches; the emulated
firmware in front of it decides from its own protocol what the motor should do and tells it
through `SimDrive`'s public command path (a `DriveCommand` frame), once per plant tick. So the
motor keeps its semantics (explicit enable transition, e-stop inhibit, latched faults), and its
own command watchdog never trips behind a firmware that is alive: the protocol's watchdog
(RPDO deadline, ODrive watchdog) is the firmware's business.
"""

from __future__ import annotations

from drivers.wirearm_codec import (
    COUNTER_MODULO,
    DriveCommand,
    DriveControl,
    DriveFault,
    DriveState,
    encode_drive_command,
    next_counter,
)
from sim.devices import SimDrive

_COMMAND_ID = 0x7FF  # not on any bus: the frame only carries the command into SimDrive
_FEEDFORWARD_LIMIT_RAD_S = 32.0  # the DriveCommand field's range (int16 x 1e-3 rad/s)
_SETPOINT_LIMIT_RAD = 2147.0  # the DriveCommand field's range: a firmware's position limit


class MotorLink:
    """Commands one `SimDrive`; `control`/`setpoint_rad`/`feedforward_rad_s` persist."""

    def __init__(self, motor: SimDrive) -> None:
        self.motor = motor
        self.control = DriveControl.DISABLE
        self.setpoint_rad = motor.position_rad
        self.feedforward_rad_s = 0.0
        self._counter = COUNTER_MODULO - 1

    def command(self, control: DriveControl, now_s: float, setpoint_rad: float | None = None,
                feedforward_rad_s: float = 0.0) -> None:
        """Change what the motor does, effective now."""
        self.control = control
        if setpoint_rad is not None:
            self.setpoint_rad = max(-_SETPOINT_LIMIT_RAD, min(_SETPOINT_LIMIT_RAD, setpoint_rad))
            self.feedforward_rad_s = max(-_FEEDFORWARD_LIMIT_RAD_S,
                                         min(_FEEDFORWARD_LIMIT_RAD_S, feedforward_rad_s))
        self.refresh(now_s)
        if control is DriveControl.FAULT_RESET:
            self.control = DriveControl.DISABLE  # a reset is one command, not a level

    def refresh(self, now_s: float) -> None:
        """Repeat the current command (each plant tick)."""
        if self.control is DriveControl.DISABLE or self.control is DriveControl.FAULT_RESET:
            setpoint = self.motor.position_rad
        else:
            setpoint = self.setpoint_rad
        self._counter = next_counter(self._counter)
        frame = encode_drive_command(_COMMAND_ID, DriveCommand(
            setpoint, self.feedforward_rad_s, self.control, self._counter))
        self.motor.handle(frame, now_s)

    @property
    def enabled(self) -> bool:
        return self.motor.state is DriveState.ENABLED

    @property
    def faulted(self) -> bool:
        return self.motor.state is DriveState.FAULT

    @property
    def ready(self) -> bool:
        """Past the motor's power-up time."""
        return self.motor.state is not DriveState.STARTING

    @property
    def faults(self) -> DriveFault:
        return self.motor.faults

    def position_rad(self) -> float:
        """The encoder's reading (quantised like the motor's own status)."""
        return self.motor.measured_position_rad()

    def velocity_rad_s(self) -> float:
        return self.motor.velocity_rad_s
