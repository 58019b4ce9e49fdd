"""An emulated ODrive axis (CAN Simple, firmware 0.6 layouts) in front of a plant motor.

What it does: IDLE <-> CLOSED_LOOP_CONTROL on Set_Axis_State (closed loop only in POSITION
control, without an axis error, and after the motor's power-up); in closed loop each
Set_Input_Pos moves the motor's setpoint (position + velocity feed-forward) and feeds the
watchdog (`axis.config.watchdog_timeout`); a watchdog expiry, Estop, the wirearm e-stop or a
motor fault latch an axis error and drop to IDLE; Clear_Errors clears it. It sends Heartbeat
every `heartbeat_period_s` and Get_Encoder_Estimates on the plant's status schedule
(`encoder_msg_rate_ms`). Frames are built and parsed with `drivers.odrive_codec` only.
"""

from __future__ import annotations

import math

import can

from drivers.codec import DriveControl, DriveFault
from drivers.errors import FrameError
from drivers.odrive_codec import (
    AxisError,
    AxisState,
    Cmd,
    ControlMode,
    EncoderEstimates,
    OdriveHeartbeat,
    decode_set_axis_state,
    decode_set_controller_mode,
    decode_set_input_pos,
    encode_encoder_estimates,
    encode_heartbeat,
    frame_id,
    rad_from_turns,
    split_frame_id,
    turns_from_rad,
)
from sim.devices import SimDrive
from sim.motor_link import MotorLink

_ERROR_OF_FAULT = (
    (DriveFault.OVERCURRENT, AxisError.DC_BUS_OVER_CURRENT),
    (DriveFault.UNDERVOLTAGE, AxisError.DC_BUS_UNDER_VOLTAGE),
    (DriveFault.OVERTEMPERATURE, AxisError.MOTOR_OVER_TEMP),
    (DriveFault.FOLLOWING_ERROR, AxisError.POSITION_LIMIT_VIOLATION),
    (DriveFault.COMMAND_TIMEOUT, AxisError.WATCHDOG_TIMER_EXPIRED),
)
_RECEIVED = (Cmd.ESTOP, Cmd.SET_AXIS_STATE, Cmd.SET_CONTROLLER_MODE, Cmd.SET_INPUT_POS,
             Cmd.CLEAR_ERRORS)


class OdriveNode:
    """One emulated ODrive axis."""

    def __init__(self, motor: SimDrive, node_id: int, *, gear_ratio: float,
                 heartbeat_period_s: float, watchdog_timeout_s: float,
                 start_s: float = 0.0) -> None:
        self.link = MotorLink(motor)
        self.node_id = node_id
        self.gear_ratio = gear_ratio
        self.heartbeat_period_s = heartbeat_period_s
        self.watchdog_timeout_s = watchdog_timeout_s  # 0: watchdog disabled
        self.axis_state = AxisState.IDLE
        self.axis_error = AxisError.NONE
        self.control_mode = ControlMode.VOLTAGE  # a fresh ODrive is not in position control
        self.input_mode = 0
        self.procedure_result = 0
        self._next_heartbeat_s = start_s
        self._last_feed_s = start_s
        self._outbox: list[can.Message] = []
        self.setpoints = 0
        self.commands_rejected = 0

    def receive_ids(self) -> set[int]:
        return {frame_id(self.node_id, cmd) for cmd in _RECEIVED}

    def handle(self, msg: can.Message, now_s: float) -> bool:
        node, cmd = split_frame_id(msg.arbitration_id)
        if node != self.node_id:
            return False
        try:
            return self._handle(cmd, msg, now_s)
        except FrameError:
            self.commands_rejected += 1
            return False

    def _handle(self, cmd: int, msg: can.Message, now_s: float) -> bool:
        if cmd == Cmd.SET_INPUT_POS:
            setpoint = decode_set_input_pos(msg)
            self._last_feed_s = now_s
            if self.axis_state is AxisState.CLOSED_LOOP_CONTROL:
                self.setpoints += 1
                self.link.command(
                    DriveControl.ENABLE, now_s,
                    rad_from_turns(setpoint.position_turns, self.gear_ratio),
                    rad_from_turns(setpoint.velocity_ff_turns_s, self.gear_ratio))
            else:  # remembered as input_pos, used when closed loop starts
                self.link.setpoint_rad = rad_from_turns(setpoint.position_turns, self.gear_ratio)
            return True
        if cmd == Cmd.SET_AXIS_STATE:
            self._request_state(decode_set_axis_state(msg), now_s)
            return True
        if cmd == Cmd.SET_CONTROLLER_MODE:
            control, self.input_mode = decode_set_controller_mode(msg)
            if control in {mode.value for mode in ControlMode}:
                self.control_mode = ControlMode(control)
            return True
        if cmd == Cmd.ESTOP:
            self._error(AxisError.ESTOP_REQUESTED, now_s)
            return True
        if cmd == Cmd.CLEAR_ERRORS:
            self.axis_error = AxisError.NONE
            if self.link.faulted:
                self.link.command(DriveControl.FAULT_RESET, now_s)
            return True
        return False

    def _request_state(self, requested: int, now_s: float) -> None:
        self._last_feed_s = now_s
        if requested == AxisState.IDLE:
            self.axis_state = AxisState.IDLE
            self.link.command(DriveControl.DISABLE, now_s)
        elif requested == AxisState.CLOSED_LOOP_CONTROL:
            ok = (not self.axis_error and self.link.ready and not self.link.faulted
                  and self.control_mode is ControlMode.POSITION)
            if not ok:
                self.procedure_result = 3  # DISARMED: the request was not carried out
                return
            self.link.command(DriveControl.DISABLE, now_s)  # enable is a transition
            self.link.command(DriveControl.ENABLE, now_s, self.link.setpoint_rad, 0.0)
            if self.link.enabled:
                self.axis_state = AxisState.CLOSED_LOOP_CONTROL
                self.procedure_result = 0

    def _error(self, error: AxisError, now_s: float) -> None:
        self.axis_error |= error
        self.axis_state = AxisState.IDLE
        self.link.command(DriveControl.DISABLE, now_s)

    def advance(self, now_s: float) -> None:
        """Watchdog, motor faults and e-stop, and the motor command, each plant tick."""
        if self.axis_state is not AxisState.CLOSED_LOOP_CONTROL:
            return
        if self.watchdog_timeout_s > 0.0 and now_s - self._last_feed_s > self.watchdog_timeout_s:
            self._error(AxisError.WATCHDOG_TIMER_EXPIRED, now_s)
            return
        if self.link.faulted:
            error = AxisError.NONE
            for fault, axis_error in _ERROR_OF_FAULT:
                if self.link.faults & fault:
                    error |= axis_error
            self._error(error or AxisError.DRV_FAULT, now_s)
            return
        self.link.refresh(now_s)
        if not self.link.enabled:  # the motor dropped out (e-stop inhibit)
            self.axis_state = AxisState.IDLE

    def outgoing(self, now_s: float) -> list[can.Message]:
        frames, self._outbox = self._outbox, []
        if self.heartbeat_period_s > 0.0 and now_s + 1e-9 >= self._next_heartbeat_s:
            self._next_heartbeat_s = max(self._next_heartbeat_s + self.heartbeat_period_s,
                                         now_s)
            # Until the motor has powered up the axis runs its start-up sequence.
            state = self.axis_state if self.link.ready else AxisState.STARTUP_SEQUENCE
            frames.append(encode_heartbeat(self.node_id, OdriveHeartbeat(
                self.axis_error, state, self.procedure_result, True)))
        return frames

    def status_frames(self, now_s: float) -> list[can.Message]:
        del now_s
        position = turns_from_rad(self.link.position_rad(), self.gear_ratio)
        velocity = turns_from_rad(self.link.velocity_rad_s(), self.gear_ratio)
        if not (math.isfinite(position) and math.isfinite(velocity)):
            return []
        return [encode_encoder_estimates(self.node_id, EncoderEstimates(position, velocity))]
