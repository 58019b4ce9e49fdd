"""`OdriveDrive`: one ODrive axis over CAN Simple behind `MotorDrive`.

Cyclic from the ODrive: Heartbeat (axis error and state, every `heartbeat_period_s` =
`axis.config.can.heartbeat_msg_rate_ms`) and Get_Encoder_Estimates (every
`axis.config.can.encoder_msg_rate_ms`, set it to the loop period or faster).

To the ODrive, only when something is to be done:
- on enable: Set_Controller_Mode (POSITION, PASSTHROUGH) once, then Set_Input_Pos with the
  measured position and Set_Axis_State(CLOSED_LOOP_CONTROL), repeated at most every
  `STATE_REQUEST_RETRY_S` until the heartbeat shows closed loop; never while an axis error is
  latched (the error needs `request_fault_reset` = Clear_Errors first);
- in closed loop: one Set_Input_Pos per cycle with the setpoint and its velocity feed-forward
  (torque feed-forward 0). Vel_FF is int16 x 0.001 rev/s, so the feed-forward saturates at
  +-32.767 motor rev/s (`VEL_FF_LIMIT_TURNS_S`; counted in `vel_ff_saturated`): above
  32.767 x 2 pi / gear_ratio pulley rad/s (5.9 rad/s at 35:1) the position setpoint, which
  is what matters, still goes out and the ODrive's position loop makes up the rest;
- on disable: Set_Axis_State(IDLE); `request_estop`: Estop.

Heartbeat period: a factory-default ODrive sends its heartbeat every 100 ms. From the first
heartbeats it sees, the driver measures the period the axis actually uses and, if
`heartbeat_timeout_s` is not at least `HEARTBEAT_TIMEOUT_PERIODS` of it (one lost frame would
read as "heartbeat lost"), logs once what to set (`heartbeat_check` holds the message).

Watchdog: the ODrive's own `axis.config.enable_watchdog = True` and
`axis.config.watchdog_timeout = watchdog_timeout_s` (set over USB with odrivetool and
`save_configuration()`, like the CAN node id and message rates; CAN Simple has no stable way
to write them). Every command to the axis feeds it, and the only command we send cyclically is
Set_Input_Pos carrying the control law's setpoint of that cycle: there is no keep-alive timer,
so a hung loop stops the feed and the ODrive idles with WATCHDOG_TIMER_EXPIRED. The firmware
checks the watchdog in every state, so while we are disabled (nothing sent) it also expires
in IDLE: that error, latched while IDLE and not asked to enable, is expected, not a fault
(the axis is still disabled and healthy); on enable Clear_Errors goes first.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import can

from drivers.drives.base import DriveFault, DriveReading, DriveState, MotorDrive, reading_of
from drivers.drives.odrive.codec import (
    INT16_MAX,
    TORQUE_FF_SCALE,
    VEL_FF_SCALE,
    AxisError,
    AxisState,
    Cmd,
    ControlMode,
    EncoderEstimates,
    InputMode,
    InputPos,
    OdriveHeartbeat,
    decode_encoder_estimates,
    decode_heartbeat,
    decode_iq,
    describe_axis_error,
    encode_clear_errors,
    encode_estop,
    encode_set_axis_state,
    encode_set_controller_mode,
    encode_set_input_pos,
    frame_id,
    rad_from_turns,
    saturated,
    turns_from_rad,
)
from drivers.errors import FrameError
from drivers.frame_supervisor import FrameSupervisor, outside, position_jump
from drivers.health import Health, HealthState, RejectionCounter
from drivers.supervised import SupervisedDevice
from drivers.torque_reading import TorqueReading, pulley_torque_of_iq

if TYPE_CHECKING:  # only for the settings functions: config.py builds on this package
    from drivers.config import BusConfig

log = logging.getLogger("drivers.odrive")

STATE_REQUEST_RETRY_S = 0.1  # a lost Set_Axis_State is repeated, but not every cycle
HEARTBEAT_TIMEOUT_PERIODS = 2.5  # heartbeat_timeout_s >= this many observed periods
HEARTBEAT_PERIODS_OBSERVED = 3  # intervals measured before the check

_FAULT_OF_ERROR = (
    (AxisError.DC_BUS_OVER_CURRENT | AxisError.CURRENT_LIMIT_VIOLATION | AxisError.DRV_FAULT,
     DriveFault.OVERCURRENT),
    (AxisError.MOTOR_OVER_TEMP | AxisError.INVERTER_OVER_TEMP, DriveFault.OVERTEMPERATURE),
    (AxisError.DC_BUS_UNDER_VOLTAGE, DriveFault.UNDERVOLTAGE),
    (AxisError.WATCHDOG_TIMER_EXPIRED, DriveFault.COMMAND_TIMEOUT),
    (AxisError.POSITION_LIMIT_VIOLATION | AxisError.SPINOUT_DETECTED,
     DriveFault.FOLLOWING_ERROR),
)


@dataclass(frozen=True)
class OdriveSettings:
    node_id: int
    gear_ratio: float  # motor turns per pulley turn
    heartbeat_timeout_s: float
    position_limit_rad: float
    velocity_limit_rad_s: float
    stale_after_s: float
    log_interval_s: float = 1.0
    input_vel_scale: float = VEL_FF_SCALE  # rev/s per Vel_FF count (axis.config.can.*)
    input_torque_scale: float = TORQUE_FF_SCALE  # Nm per Torque_FF count
    torque_constant_nm_per_a: float = 0.04  # motor.config.torque_constant: Iq to torque
    torque_stale_after_s: float = 0.05


@dataclass(frozen=True)
class OdriveFeedback:
    position_rad: float
    velocity_rad_s: float


def drive_fault_of_axis_error(error: int) -> DriveFault:
    fault = DriveFault.NONE
    for bits, flag in _FAULT_OF_ERROR:
        if error & bits:
            fault |= flag
    return fault


class OdriveDrive(SupervisedDevice[OdriveFeedback], MotorDrive):
    """One ODrive axis (each axis is its own CAN node)."""

    def __init__(self, name: str, settings: OdriveSettings) -> None:
        self.name = name
        self.settings = settings
        self.node_id = settings.node_id
        self.rejections = RejectionCounter(name, log_interval_s=settings.log_interval_s)
        self._encoder = FrameSupervisor(
            name, frame_id(self.node_id, Cmd.GET_ENCODER_ESTIMATES), self._decode_encoder,
            None, self._implausible, stale_after_s=settings.stale_after_s, max_counter_step=2,
            log_interval_s=settings.log_interval_s, rejections=self.rejections,
            continuous=self._discontinuous)
        self._rx = self._encoder  # the reading and freshness of `SupervisedDevice`
        self._heartbeat_id = frame_id(self.node_id, Cmd.HEARTBEAT)
        self._iq_id = frame_id(self.node_id, Cmd.GET_IQ)
        self.torque = TorqueReading(settings.torque_stale_after_s)
        self.heartbeat: OdriveHeartbeat | None = None
        self._heartbeat_s: float | None = None
        self._heartbeat_intervals: list[float] = []
        self.heartbeat_check: str | None = None  # what to set, if the timeout is too short
        self._idle_error = False  # the latched error appeared while IDLE and not enabling
        self._mode_sent = False
        self._closed_loop_requested_s: float | None = None
        self._idle_requested_s: float | None = None
        self._reset_requested = False
        self._clear_sent_s: float | None = None
        self._estop_requested = False
        self.setpoints_sent = 0
        self.vel_ff_saturated = 0  # setpoints whose velocity feed-forward was clipped

    @classmethod
    def from_config(cls, config: BusConfig, index: int) -> OdriveDrive:
        """Drive `index` of a bus configuration."""
        return cls(f"drive{index + 1}", odrive_settings(config, index))

    # -- receive --------------------------------------------------------------------------------
    def receive_ids(self) -> Sequence[int]:
        return (self._heartbeat_id, self._encoder.frame_id, self._iq_id)

    def _decode_encoder(self, msg: can.Message) -> OdriveFeedback:
        estimates: EncoderEstimates = decode_encoder_estimates(msg)
        gear = self.settings.gear_ratio
        return OdriveFeedback(rad_from_turns(estimates.position_turns, gear),
                              rad_from_turns(estimates.velocity_turns_s, gear))

    def _discontinuous(self, previous: OdriveFeedback, feedback: OdriveFeedback,
                       elapsed_s: float) -> str | None:
        return position_jump(previous.position_rad, feedback.position_rad, elapsed_s,
                             self.settings.velocity_limit_rad_s)

    def _implausible(self, feedback: OdriveFeedback) -> str | None:
        s = self.settings
        if outside(feedback.position_rad, s.position_limit_rad):
            return f"position {feedback.position_rad:g} rad beyond {s.position_limit_rad:g}"
        if outside(feedback.velocity_rad_s, s.velocity_limit_rad_s):
            return f"velocity {feedback.velocity_rad_s:g} rad/s beyond {s.velocity_limit_rad_s:g}"
        return None

    def handle(self, msg: can.Message, now: float) -> bool:
        if msg.arbitration_id == self._heartbeat_id:
            previous = self.heartbeat
            try:
                self.heartbeat = decode_heartbeat(msg)
            except FrameError as err:
                self.rejections.reject(err.reason, now, msg, err.detail)
                return False
            if self.heartbeat.axis_error and (previous is None or not previous.axis_error):
                was_closed_loop = (previous is not None
                                   and previous.axis_state is AxisState.CLOSED_LOOP_CONTROL)
                self._idle_error = not was_closed_loop and self._closed_loop_requested_s is None
            if len(self._heartbeat_intervals) < HEARTBEAT_PERIODS_OBSERVED:
                self._observe_heartbeat(now)
            self._heartbeat_s = now
            if self.heartbeat.axis_state is AxisState.CLOSED_LOOP_CONTROL or self.axis_error:
                self._closed_loop_requested_s = None  # request answered (or refused)
            return True
        if msg.arbitration_id == self._iq_id:
            return self._handle_iq(msg, now)
        return self._encoder.handle(msg, now) is not None

    def _handle_iq(self, msg: can.Message, now: float) -> bool:
        try:
            iq = decode_iq(msg)
        except FrameError as err:
            self.rejections.reject(err.reason, now, msg, err.detail)
            return False
        s = self.settings
        self.torque.update(pulley_torque_of_iq(iq.measured_a, s.torque_constant_nm_per_a,
                                               s.gear_ratio), now)
        return True

    def pulley_torque_nm(self, now: float) -> float | None:
        return self.torque.fresh(now)

    def _observe_heartbeat(self, now: float) -> None:
        if self._heartbeat_s is not None and now > self._heartbeat_s:
            self._heartbeat_intervals.append(now - self._heartbeat_s)
        if len(self._heartbeat_intervals) < HEARTBEAT_PERIODS_OBSERVED:
            return
        period_s = max(self._heartbeat_intervals)
        needed_s = HEARTBEAT_TIMEOUT_PERIODS * period_s
        if self.settings.heartbeat_timeout_s < needed_s:
            self.heartbeat_check = (
                f"{self.name}: the ODrive sends its heartbeat every {period_s:.3f} s but "
                f"heartbeat_timeout_s is {self.settings.heartbeat_timeout_s:g} s: set "
                f"heartbeat_timeout_s to at least {needed_s:.3f} s, or "
                f"axis.config.can.heartbeat_msg_rate_ms to at most "
                f"{int(1000 * self.settings.heartbeat_timeout_s / HEARTBEAT_TIMEOUT_PERIODS)}")
            log.error("%s", self.heartbeat_check)

    @property
    def expected_idle_error(self) -> bool:
        """Only WATCHDOG_TIMER_EXPIRED, latched in IDLE while we did not ask to enable: the
        watchdog ran out because a disabled axis is not fed. Not a fault."""
        return (self._idle_error and self.axis_error == AxisError.WATCHDOG_TIMER_EXPIRED
                and self.axis_state is AxisState.IDLE)

    # -- transmit -------------------------------------------------------------------------------
    @property
    def axis_state(self) -> AxisState | None:
        return None if self.heartbeat is None else self.heartbeat.axis_state

    @property
    def axis_error(self) -> int:
        return 0 if self.heartbeat is None else int(self.heartbeat.axis_error)

    def command_frames(self, position_rad: float, velocity_rad_s: float, enable: bool,
                       now: float) -> list[can.Message]:
        """The frames of this cycle (often just Set_Input_Pos); FrameEncodeError (a ValueError)
        if the position or the velocity is not finite. The velocity feed-forward saturates at
        Vel_FF's range: it is only a feed-forward, the position setpoint still goes out."""
        node, gear = self.node_id, self.settings.gear_ratio
        frames: list[can.Message] = []
        if self._estop_requested:
            self._estop_requested = False
            frames.append(encode_estop(node))
        if self._reset_requested:
            self._reset_requested = False
            self._closed_loop_requested_s = None
            frames.append(encode_clear_errors(node))
        closed_loop = self.axis_state is AxisState.CLOSED_LOOP_CONTROL
        # An IDLE watchdog expiry is cleared with the request (the axis reads them in order).
        clearing = enable and self.expected_idle_error and self._may_clear(now)
        if clearing:
            frames.append(encode_clear_errors(node))
        if enable:
            self._idle_requested_s = None
            if closed_loop or self._closed_loop_requested_s is not None:
                # Real setpoints only: this is what feeds the ODrive's watchdog.
                velocity_ff = turns_from_rad(velocity_rad_s, gear)
                clipped = saturated(velocity_ff, INT16_MAX * self.settings.input_vel_scale)
                if clipped != velocity_ff:
                    self.vel_ff_saturated += 1
                setpoint = InputPos(turns_from_rad(position_rad, gear), clipped, 0.0)
                if not closed_loop:
                    setpoint = self._hold_setpoint() or setpoint
                frames.append(encode_set_input_pos(node, setpoint, self.settings.input_vel_scale,
                                                   self.settings.input_torque_scale))
                self.setpoints_sent += 1
            if not closed_loop and (clearing or self._may_request(self._closed_loop_requested_s,
                                                                   now)):
                frames.extend(self._closed_loop_request(now))
        elif closed_loop and self._may_request(self._idle_requested_s, now):
            self._closed_loop_requested_s = None
            self._idle_requested_s = now
            frames.append(encode_set_axis_state(node, AxisState.IDLE))
        return frames

    def _may_request(self, last_s: float | None, now: float) -> bool:
        if self.axis_error or self.heartbeat is None:
            return False  # latched error: only Clear_Errors (request_fault_reset) helps
        return last_s is None or now - last_s >= STATE_REQUEST_RETRY_S

    def _may_clear(self, now: float) -> bool:
        if self._clear_sent_s is not None and now - self._clear_sent_s < STATE_REQUEST_RETRY_S:
            return False
        self._clear_sent_s = now
        return True

    def _hold_setpoint(self) -> InputPos | None:
        latest = self._encoder.latest
        if latest is None:
            return None
        return InputPos(turns_from_rad(latest.position_rad, self.settings.gear_ratio), 0.0, 0.0)

    def _closed_loop_request(self, now: float) -> list[can.Message]:
        frames: list[can.Message] = []
        if not self._mode_sent:
            frames.append(encode_set_controller_mode(self.node_id, ControlMode.POSITION,
                                                     InputMode.PASSTHROUGH))
            self._mode_sent = True
        hold = self._hold_setpoint()
        if hold is not None and self._closed_loop_requested_s is None:
            # The axis enters closed loop at the measured position, not at a stale input_pos.
            frames.append(encode_set_input_pos(self.node_id, hold, self.settings.input_vel_scale,
                                               self.settings.input_torque_scale))
        frames.append(encode_set_axis_state(self.node_id, AxisState.CLOSED_LOOP_CONTROL))
        self._closed_loop_requested_s = now
        return frames

    def request_fault_reset(self) -> None:
        self._reset_requested = True

    def request_estop(self) -> None:
        """Send ODrive's Estop with the next frames (the axis latches ESTOP_REQUESTED)."""
        self._estop_requested = True

    # -- what the controller sees ---------------------------------------------------------------
    def _drive_state(self) -> DriveState:
        if self.expected_idle_error:
            return DriveState.DISABLED
        if self.axis_error:
            return DriveState.FAULT
        state = self.axis_state
        if state is AxisState.CLOSED_LOOP_CONTROL:
            return DriveState.ENABLED
        if state is AxisState.IDLE:
            return DriveState.DISABLED
        # Undefined, start-up, calibration, homing, lock-in spin or sensorless control: none
        # of them is position control on our setpoints, so the axis is not enabled.
        return DriveState.STARTING

    def status(self) -> DriveReading | None:
        reading = self.latest_reading()
        if reading is None:
            return None
        latest, received_s = reading
        error = 0 if self.expected_idle_error else self.axis_error
        return reading_of(latest.position_rad, latest.velocity_rad_s, self._drive_state(),
                          drive_fault_of_axis_error(error), received_s, 0)

    def health(self, now: float) -> Health:
        state, detail = self._health_state(now)
        return self.health_record(state, detail)

    def health_state(self, now: float) -> HealthState:
        return self._health_state(now)[0]

    def _health_state(self, now: float) -> tuple[HealthState, str]:
        if self._heartbeat_s is not None:
            age_s = now - self._heartbeat_s
            if age_s > self.settings.heartbeat_timeout_s:
                hint = f"; {self.heartbeat_check}" if self.heartbeat_check else ""
                return HealthState.FAULTED, f"heartbeat lost ({age_s:.3f} s since the last){hint}"
        if self._encoder.freshness(now) is HealthState.STALE:
            return HealthState.STALE, ""
        if self.heartbeat is None:
            return HealthState.STALE, "no heartbeat yet"
        if self.axis_error and not self.expected_idle_error:
            return HealthState.FAULTED, f"axis error {describe_axis_error(self.axis_error)}"
        return HealthState.FRESH, ""


def odrive_settings(config: BusConfig, index: int) -> OdriveSettings:
    """The settings of drive `index` (0 or 1) of a bus configuration."""
    node_id, drive = config.drives[index].node_id, config.drives[index].settings
    return OdriveSettings(
        node_id=node_id, gear_ratio=drive.gear_ratio,
        heartbeat_timeout_s=drive.heartbeat_timeout_s,
        position_limit_rad=config.limits.pulley_position_limit_rad,
        velocity_limit_rad_s=config.limits.pulley_velocity_limit_rad_s,
        stale_after_s=config.timing.drive_stale_after_s,
        log_interval_s=config.timing.log_interval_s,
        input_vel_scale=drive.input_vel_scale, input_torque_scale=drive.input_torque_scale,
        torque_constant_nm_per_a=drive.torque_constant_nm_per_a,
        torque_stale_after_s=config.timing.torque_stale_after_s)
