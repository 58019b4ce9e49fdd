"""The simulated motor drives and load cells: what they do and which frames they send.

Frames are built and parsed only with `drivers.wirearm_codec`, so the plant speaks exactly the DBC.
Nothing here reads a clock: every method takes `now_s` from the plant.
"""

from __future__ import annotations

import math
from typing import Any

import can
import numpy as np

from drivers.command_auth import CommandVerifier
from drivers.errors import FrameError
from drivers.wirearm_codec import (
    COUNTER_MODULO,
    DriveControl,
    DriveFault,
    DriveState,
    TensionFlag,
    drive_command_fields,
    encode_drive_status_fields,
    encode_tension_fields,
    next_counter,
)
from sim.config import DriveSimConfig, LoadCellSimConfig

LATCHED_FAULTS = ~DriveFault.COMMAND_REJECTED  # COMMAND_REJECTED is a warning, not latched
_STICTION_RAD_S = 0.05  # the friction's sign turns over within this pulley speed
NOISE_BLOCK = 256  # load-cell noise samples drawn per numpy call


class SimDrive:
    """A pulley drive: 2nd-order position loop with velocity/acceleration limits, watchdog.

    States: STARTING (for `startup_s`) -> DISABLED. ENABLE after any other command is the
    enable transition -> ENABLED. In ENABLED a missing valid command for `watchdog_timeout_s`
    latches COMMAND_TIMEOUT -> FAULT (hold). FAULT is left only by FAULT_RESET (-> DISABLED),
    and then an explicit ENABLE transition. DISABLED and FAULT hold the pulley (brake).
    """

    def __init__(self, config: DriveSimConfig, status_id: int, *,
                 verifier: CommandVerifier | None = None) -> None:
        self.config = config
        # While the bus's auth is on: a command counts only once its DriveAuth tag verifies
        # (drivers.command_auth), as our drive firmware does; None: every valid frame counts.
        self.verifier = verifier
        self.status_id = status_id
        self.state = DriveState.STARTING
        self.faults = DriveFault.NONE
        self.position_rad = 0.0  # true pulley angle
        self.velocity_rad_s = 0.0
        self.setpoint_rad = 0.0
        self.feedforward_rad_s = 0.0
        self.stuck = False
        self.inhibited = False  # e-stop held: ENABLE is ignored
        self._omega = 2.0 * math.pi * config.bandwidth_hz
        self._count_rad = 2.0 * math.pi / config.encoder_counts_per_rev
        self._last_control: DriveControl | None = None
        self._last_counter: int | None = None
        self._accepted_counter = 0
        self._last_valid_s: float | None = None
        self._rejected_s = -math.inf
        self._status_counter = COUNTER_MODULO - 1
        self.commands_accepted = 0
        self.commands_rejected = 0
        self.load_torque_nm = 0.0  # the wire's pull on the pulley (tension x radius), by the plant

    # -- receive -------------------------------------------------------------------------------
    def handle(self, msg: can.Message, now_s: float) -> bool:
        """A DriveCommand for this drive: CRC and counter checked; True if it was accepted.
        With a verifier it waits for its tag instead (`handle_auth`)."""
        try:  # the fields, not a `DriveCommand`: one frame per drive every tick
            fields = drive_command_fields(msg)
        except FrameError:
            return self._reject(now_s)
        if self.verifier is not None:
            self.verifier.hold(msg)
            return False
        return self._accept(fields, now_s)

    def handle_auth(self, msg: can.Message, now_s: float) -> bool:
        """This drive's DriveAuth frame: the held command it verifies is taken (True)."""
        if self.verifier is None:
            return False
        verified = self.verifier.verify(msg)
        if verified is None:
            return False
        return self._accept(drive_command_fields(verified), now_s)

    def _accept(self, fields: list[Any], now_s: float) -> bool:
        """A command's fields (`drive_command_fields`), counter checked, then applied."""
        position_rad, velocity_rad_s, control, counter = fields
        if self._last_counter is not None:
            step = (counter - self._last_counter) % COUNTER_MODULO
            if not 1 <= step <= self.config.max_counter_step:
                self._last_counter = counter  # re-synchronise, as the drivers do
                return self._reject(now_s)
        self._last_counter = counter
        self._accepted_counter = counter
        self._last_valid_s = now_s
        self.commands_accepted += 1
        self._apply(control, position_rad, velocity_rad_s)
        return True

    def _reject(self, now_s: float) -> bool:
        self.commands_rejected += 1
        self._rejected_s = now_s
        return False

    def _apply(self, control: DriveControl, position_rad: float, velocity_rad_s: float) -> None:
        previous, self._last_control = self._last_control, control
        if control is DriveControl.FAULT_RESET:
            if self.state is DriveState.FAULT:
                self.state = DriveState.DISABLED
            self.faults = DriveFault.NONE
            return
        if control is DriveControl.DISABLE:
            if self.state is DriveState.ENABLED:
                self.state = DriveState.DISABLED
            return
        # ENABLE: only the transition enables; a stream of ENABLE never clears a fault.
        enabling = previous is not DriveControl.ENABLE and not self.inhibited
        if self.state is DriveState.DISABLED and enabling:
            self.state = DriveState.ENABLED
        if self.state is DriveState.ENABLED:
            self.setpoint_rad = position_rad
            self.feedforward_rad_s = velocity_rad_s

    def handle_estop(self, stop: bool) -> None:
        """An e-stop frame: while `stop`, disable and brake and ignore ENABLE. Afterwards the
        controller must send a non-ENABLE command before ENABLE (an explicit transition)."""
        self.inhibited = stop
        if stop:
            if self.state is DriveState.ENABLED:
                self.state = DriveState.DISABLED
            self._last_control = DriveControl.ENABLE

    # -- dynamics ------------------------------------------------------------------------------
    def advance(self, dt_s: float, now_s: float) -> None:
        """Integrate the position loop over dt_s and run the watchdog at now_s."""
        if self.state is DriveState.STARTING and now_s >= self.config.startup_s:
            self.state = DriveState.DISABLED
        self._watchdog(now_s)
        if self.state is not DriveState.ENABLED:
            self.setpoint_rad, self.feedforward_rad_s = self.position_rad, 0.0
        if self.stuck:
            self.velocity_rad_s = 0.0
        else:
            self._integrate(dt_s)
        error = abs(self.setpoint_rad - self.position_rad)
        if self.state is DriveState.ENABLED and error > self.config.following_error_limit_rad:
            self.raise_fault(DriveFault.FOLLOWING_ERROR)

    def _watchdog(self, now_s: float) -> None:
        if self.state is not DriveState.ENABLED:
            return
        last = self._last_valid_s if self._last_valid_s is not None else -math.inf
        if now_s - last > self.config.watchdog_timeout_s:
            self.raise_fault(DriveFault.COMMAND_TIMEOUT)

    def _integrate(self, dt_s: float) -> None:
        """Semi-implicit Euler; a disabled drive brakes to rest at the acceleration limit."""
        cfg = self.config
        if self.state is DriveState.ENABLED:
            accel = (self._omega**2 * (self.setpoint_rad - self.position_rad)
                     + 2.0 * cfg.damping_ratio * self._omega
                     * (self.feedforward_rad_s - self.velocity_rad_s))
        else:
            accel = -self.velocity_rad_s / max(dt_s, 1e-12)
        accel = min(max(accel, -cfg.acceleration_limit_rad_s2), cfg.acceleration_limit_rad_s2)
        velocity = self.velocity_rad_s + accel * dt_s
        velocity = min(max(velocity, -cfg.velocity_limit_rad_s), cfg.velocity_limit_rad_s)
        self.velocity_rad_s = velocity
        self.position_rad += velocity * dt_s

    def raise_fault(self, fault: DriveFault) -> None:
        """Latch a fault: the drive holds the pulley until FAULT_RESET + ENABLE."""
        self.faults |= fault
        self.state = DriveState.FAULT

    def motor_torque_nm(self) -> float:
        """The torque the motor produces at the pulley (N*m): the wire's pull plus the drive's
        own friction against the motion, while enabled; none while the brake holds."""
        if self.state is not DriveState.ENABLED:
            return 0.0
        friction = self.config.friction_torque_nm * math.tanh(self.velocity_rad_s / _STICTION_RAD_S)
        return self.load_torque_nm + friction

    # -- transmit ------------------------------------------------------------------------------
    def measured_position_rad(self) -> float:
        """The encoder's reading: the true angle rounded to one count."""
        return round(self.position_rad / self._count_rad) * self._count_rad

    def status_frame(self, now_s: float) -> can.Message:
        faults = self.faults
        if now_s - self._rejected_s <= self.config.rejected_flag_hold_s:
            faults |= DriveFault.COMMAND_REJECTED
        self._status_counter = next_counter(self._status_counter)
        # the fields straight to the codec: a `DriveStatus` per tick cost ~1 us of ~4
        return encode_drive_status_fields(
            self.status_id, self.measured_position_rad(), round(self.velocity_rad_s, 3),
            self.state, faults, self._accepted_counter, self._status_counter)


class SimLoadCell:
    """A tension sensor: offset, noise, ADC resolution, sample-and-hold, saturation."""

    def __init__(self, config: LoadCellSimConfig, index: int, frame_id: int,
                 rng: np.random.Generator) -> None:
        self.config = config
        self.frame_id = frame_id
        self.offset_n = config.offset_n[index]
        self._rng = rng
        self._noise: list[float] = []  # drawn ahead in blocks: one numpy call per block
        self._sample_period_s = 1.0 / config.sample_rate_hz
        self._next_sample_s = 0.0
        self.reading_n = self.offset_n
        self.flags = TensionFlag.NONE
        self.forced_flags = TensionFlag.NONE  # injected: SATURATED pins full scale
        self._counter = COUNTER_MODULO - 1

    def sample(self, true_tension_n: float, now_s: float) -> None:
        """Take a new ADC sample if one is due at now_s (held until the next one)."""
        if now_s + 1e-12 < self._next_sample_s:
            return
        self._next_sample_s = max(self._next_sample_s + self._sample_period_s, now_s)
        noise = self._next_noise() if self.config.noise_std_n else 0.0
        value = true_tension_n + self.offset_n + noise
        step = self.config.resolution_n
        if step > 0.0:
            value = round(value / step) * step
        full = self.config.full_scale_n
        forced = self.forced_flags
        if abs(value) >= full:
            value = math.copysign(full, value)
            self.flags = TensionFlag.SATURATED | forced
        elif forced and forced & TensionFlag.SATURATED:
            value = full
            self.flags = forced
        else:
            self.flags = forced  # IntFlag arithmetic costs a microsecond: none when clean
        self.reading_n = value

    def _next_noise(self) -> float:
        # A Generator's normals come out the same one by one or in a block, so the samples
        # are exactly those of a draw per sample.
        if not self._noise:
            block = self._rng.normal(0.0, self.config.noise_std_n, NOISE_BLOCK).tolist()
            block.reverse()
            self._noise = block
        return self._noise.pop()

    def frame(self) -> can.Message:
        self._counter = next_counter(self._counter)
        return encode_tension_fields(self.frame_id, self.reading_n, self.flags, self._counter)
