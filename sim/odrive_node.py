"""An emulated ODrive axis (CAN Simple, firmware 0.6 layouts) in front of a plant motor.

What it does: IDLE <-> CLOSED_LOOP_CONTROL on Set_Axis_State (4 or the DBC's 8 bytes; closed
loop only in POSITION control, without an axis error, and after the motor's power-up); in
closed loop each Set_Input_Pos moves the motor's setpoint (position + velocity feed-forward,
Vel_FF scaled by `input_vel_scale`). Like the firmware, every command to the axis (any id of
its block it does not send itself) feeds the watchdog (`axis.config.watchdog_timeout`), and
the watchdog is checked in every state: it expires in IDLE too, latching
WATCHDOG_TIMER_EXPIRED until Clear_Errors. A watchdog expiry, Estop, the wirearm e-stop or a
motor fault latch an axis error and drop to IDLE; Clear_Errors clears it. It sends Heartbeat
every `heartbeat_period_s`, Get_Encoder_Estimates on the plant's status schedule
(`encoder_msg_rate_ms`) and Get_Iq on every tenth (`iq_msg_rate_ms`). Frames are built and
parsed with `drivers.drives.odrive.codec` only; a frame it cannot use is counted in `rejections`
(by reason) and ignored, never raised.
"""

from __future__ import annotations

import collections
import logging
import math

import can

from drivers.config import DriveConfig
from drivers.drives.base import DriveFault
from drivers.drives.odrive.codec import (
    CMD_MASK,
    TORQUE_FF_SCALE,
    VEL_FF_SCALE,
    AxisError,
    AxisState,
    Cmd,
    ControlMode,
    EncoderEstimates,
    Iq,
    OdriveHeartbeat,
    decode_set_axis_state,
    decode_set_controller_mode,
    decode_set_input_pos,
    encode_encoder_estimates,
    encode_heartbeat,
    encode_iq,
    frame_id,
    rad_from_turns,
    turns_from_rad,
)
from drivers.errors import FrameError
from drivers.wirearm_codec import DriveControl
from sim.devices import SimDrive
from sim.motor_link import MotorLink

log = logging.getLogger("sim.odrive")

_ERROR_OF_FAULT = (
    (DriveFault.OVERCURRENT, AxisError.DC_BUS_OVER_CURRENT),
    (DriveFault.UNDERVOLTAGE, AxisError.DC_BUS_UNDER_VOLTAGE),
    (DriveFault.OVERTEMPERATURE, AxisError.MOTOR_OVER_TEMP),
    (DriveFault.FOLLOWING_ERROR, AxisError.POSITION_LIMIT_VIOLATION),
    (DriveFault.COMMAND_TIMEOUT, AxisError.WATCHDOG_TIMER_EXPIRED),
)
# Get_Iq every 10th encoder estimate (iq_msg_rate_ms 10 at encoder_msg_rate_ms 1): the torque
# cross-check needs it within its freshness window, not every cycle.
IQ_EVERY_STATUS = 10
_SENT = (Cmd.HEARTBEAT, Cmd.GET_ENCODER_ESTIMATES, Cmd.GET_IQ)  # the axis's own cyclic frames


class OdriveNode:
    """One emulated ODrive axis."""

    def __init__(self, motor: SimDrive, node_id: int, *, gear_ratio: float,
                 heartbeat_period_s: float, watchdog_timeout_s: float,
                 start_s: float = 0.0, input_vel_scale: float = VEL_FF_SCALE,
                 input_torque_scale: float = TORQUE_FF_SCALE,
                 torque_constant_nm_per_a: float = 0.04) -> None:
        """`torque_constant_nm_per_a`: the motor's (motor.config.torque_constant), for Iq."""
        self.link = MotorLink(motor)
        self.torque_constant_nm_per_a = torque_constant_nm_per_a
        self._status_ticks = 0
        self.input_vel_scale = input_vel_scale
        self.input_torque_scale = input_torque_scale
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
        self.rejections: collections.Counter[str] = collections.Counter()
        self.internal_errors = 0
        first = frame_id(self.node_id, Cmd.HEARTBEAT) & ~CMD_MASK
        sent = {frame_id(self.node_id, cmd) for cmd in _SENT}
        self._receive_ids = set(range(first, first + CMD_MASK + 1)) - sent

    @property
    def commands_rejected(self) -> int:
        return sum(self.rejections.values())

    def receive_ids(self) -> set[int]:
        return self._receive_ids

    def handle(self, msg: can.Message, now_s: float) -> bool:
        """One frame at now_s; True if the axis used it. Never raises."""
        if msg.is_extended_id or msg.is_error_frame or msg.arbitration_id not in self._receive_ids:
            return False
        self._last_feed_s = now_s  # every command to the axis feeds its watchdog
        try:
            return self._handle(msg.arbitration_id & CMD_MASK, msg, now_s)
        except FrameError as err:
            self.rejections[f"0x{msg.arbitration_id & CMD_MASK:02x} {err.reason.name}"] += 1
            return False
        except Exception:  # a bug, not a frame: keep the axis running, count it
            self.internal_errors += 1
            log.exception("node %d: frame 0x%03x dropped", self.node_id, msg.arbitration_id)
            return False

    def _handle(self, cmd: int, msg: can.Message, now_s: float) -> bool:
        if msg.is_remote_frame:
            self.rejections["remote request (not emulated)"] += 1
            return False
        if cmd == Cmd.SET_INPUT_POS:
            setpoint = decode_set_input_pos(msg, self.input_vel_scale, self.input_torque_scale)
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
        self.rejections[f"0x{cmd:02x} not emulated"] += 1  # fed the watchdog, nothing else
        return False

    def _request_state(self, requested: int, now_s: float) -> None:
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
        """Watchdog (every state), motor faults and e-stop, and the motor command, each tick."""
        try:
            self._advance(now_s)
        except Exception:
            self.internal_errors += 1
            log.exception("node %d: advance", self.node_id)

    def _advance(self, now_s: float) -> None:
        if self.watchdog_timeout_s > 0.0 and now_s - self._last_feed_s > self.watchdog_timeout_s:
            if not self.axis_error & AxisError.WATCHDOG_TIMER_EXPIRED:
                self._error(AxisError.WATCHDOG_TIMER_EXPIRED, now_s)
            return
        if self.axis_state is not AxisState.CLOSED_LOOP_CONTROL:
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
        frames = [encode_encoder_estimates(self.node_id, EncoderEstimates(position, velocity))]
        self._status_ticks += 1
        if self._status_ticks % IQ_EVERY_STATUS == 0:
            # The motor current that makes its torque, through the gear.
            iq_a = (self.link.motor.motor_torque_nm() / self.gear_ratio
                    / self.torque_constant_nm_per_a)
            frames.append(encode_iq(self.node_id, Iq(iq_a, iq_a)))
        return frames


def emulate_odrive(motor: SimDrive, drive: DriveConfig, start_s: float) -> OdriveNode:
    """The ODrive protocol's emulation (its registry entry's `emulation`): an axis with the
    drive's settings in front of `motor`."""
    settings = drive.settings
    return OdriveNode(motor, drive.node_id, gear_ratio=settings.gear_ratio,
                      heartbeat_period_s=settings.heartbeat_period_s,
                      watchdog_timeout_s=settings.watchdog_timeout_s, start_s=start_s,
                      input_vel_scale=settings.input_vel_scale,
                      input_torque_scale=settings.input_torque_scale,
                      torque_constant_nm_per_a=settings.torque_constant_nm_per_a)
