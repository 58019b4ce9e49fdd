"""An emulated CiA 402 servo: a `CanopenSlave` (same EDS as the master) in front of a plant motor.

`sim.canopen_device` is the CiA 301 node (NMT, SDO, SYNC, PDOs, rejections); this module is
the drive behind it:

- the power state machine (`drivers.drives.cia402.states`) acts on the controlword when it
  is written, whatever wrote it and in any NMT state the master can reach (an SDO, an
  event-driven RPDO on arrival, a synchronous RPDO at its SYNC);
- CSP (8) is synchronous: at each SYNC the target position 0x607A becomes the end of a new
  segment, which the drive interpolates to linearly over the interpolation time period 0x60C2
  (velocity feed-forward = the segment's slope), then holds; statusword bit 12 (follows the
  command value) in operation, bit 13 (following error) beyond the window 0x6065 or when the
  motor latched a following error;
- profile position (1) moves on the rising edge of controlword bit 4 (acknowledged in bit 12);
- the RPDO deadline (0x1400:05), a motor fault and EMCY + FAULT; NMT STOPPED takes voltage off
  (the master can no longer reach the drive); reset node restores every default and leaves
  the drive SWITCH ON DISABLED, as does reset communication (its command channel is gone).
"""

from __future__ import annotations

import logging
import math
import struct
from pathlib import Path

import can
from canopen.sdo.exceptions import SdoAbortedError

from drivers.config import DriveConfig
from drivers.drives.base import DriveFault
from drivers.drives.cia402.codec import increments_per_rad, velocity_units_per_rad_s
from drivers.drives.cia402.states import (
    CW_PP_NEW_SETPOINT,
    STATE_STATUSWORD,
    SW_PP_SETPOINT_ACK,
    SW_REMOTE,
    SW_VOLTAGE_ENABLED,
    Command402,
    State402,
    command_of_controlword,
    drive_transition,
)
from drivers.wirearm_codec import DriveControl
from sim.canopen_device import CanopenSlave
from sim.canopen_network import ABORT_VALUE_RANGE
from sim.devices import SimDrive
from sim.motor_link import MotorLink

log = logging.getLogger("sim.cia402")

MODE_PP, MODE_CSP = 1, 8
SW_FOLLOWS_COMMAND = 0x1000  # CSP: bit 12, the target is used as the position loop's input
SW_FOLLOWING_ERROR = 0x2000  # CSP: bit 13
_WINDOW_OFF = 0xFFFFFFFF  # 0x6065 = this: following error window monitoring off
# statusword, position, velocity and torque actual value
_LIVE = (0x6041, 0x6064, 0x606C, 0x6077)
_POWERED = (State402.READY_TO_SWITCH_ON, State402.SWITCHED_ON, State402.OPERATION_ENABLED,
            State402.QUICK_STOP_ACTIVE)
# Motor faults as EMCY (error code, error register bits: 1 generic, 2 current, 4 voltage,
# 8 temperature, 0x10 communication).
_EMCY_OF_FAULT = (
    (DriveFault.OVERCURRENT, 0x2310, 0x03),
    (DriveFault.UNDERVOLTAGE, 0x3220, 0x05),
    (DriveFault.OVERTEMPERATURE, 0x4310, 0x09),
    (DriveFault.FOLLOWING_ERROR, 0x8611, 0x01),
    (DriveFault.COMMAND_TIMEOUT, 0x8250, 0x11),
)


class Cia402Slave(CanopenSlave):
    """One emulated CiA 402 drive in front of a plant motor."""

    def __init__(self, motor: SimDrive, node_id: int, eds_path: Path, *, counts_per_rev: int,
                 gear_ratio: float, supported_modes: int = 0x81, start_s: float = 0.0,
                 mode_display_lag_reads: int = 0, velocity_unit: str = "inc/s",
                 rated_torque_nm: float = 0.5) -> None:
        """`mode_display_lag_reads`: after a write of 0x6060, this many reads of 0x6061 still
        show the previous mode (a drive that switches modes in its own time).
        `velocity_unit`: of 0x606C, as `drivers.drives.cia402.codec.VELOCITY_UNITS`.
        `rated_torque_nm`: the motor's rated torque (0x6076), the unit of 0x6077 x 1000."""
        self.link = MotorLink(motor)
        self.state = State402.NOT_READY_TO_SWITCH_ON
        self._supported_modes = supported_modes
        self._mode_display_lag_reads = mode_display_lag_reads
        self._lagging_reads = 0
        self._previous_mode = 0
        self._inc_per_rad = increments_per_rad(counts_per_rev, gear_ratio)
        self._gear_ratio = gear_ratio
        self._rated_torque_mnm = max(1, round(rated_torque_nm * 1e3))
        self._velocity_per_rad_s = velocity_units_per_rad_s(velocity_unit, counts_per_rev,
                                                            gear_ratio)
        self._controlword = 0
        self._controlword_written = False
        self._segment: tuple[float, float, float, float] | None = None  # t0, from, to, T
        self._last_advance_s = start_s
        self._tick_s = 0.0
        self._setpoint_ack = False
        self.emcy_sent: list[int] = []
        super().__init__(node_id, eds_path, start_s)
        self.node.add_write_callback(self._on_write)  # type: ignore[no-untyped-call]
        self.node.add_read_callback(self._on_read)  # type: ignore[no-untyped-call]
        self._restore_application_defaults()

    def _restore_application_defaults(self) -> None:
        self._store(0x6502, "<I", self._supported_modes)
        if 0x6076 in self.node.object_dictionary:
            self._store(0x6076, "<I", self._rated_torque_mnm)
        self._controlword, self._setpoint_ack, self._segment = 0, False, None
        self._lagging_reads = 0
        self._publish_status()

    # -- object dictionary callbacks ----------------------------------------------------------
    def _on_write(self, index: int, subindex: int, od: object, data: bytes) -> None:
        del subindex, od
        if index == 0x6040:
            self._controlword_written = True
        elif index == 0x6060:
            (mode,) = struct.unpack("<b", data)
            if mode not in (MODE_PP, MODE_CSP) or not self._u(0x6502) & (1 << (mode - 1)):
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            display = self.node.data_store.setdefault(0x6061, {})
            self._previous_mode = struct.unpack("<b", display.get(0, b"\x00"))[0]
            self._lagging_reads = self._mode_display_lag_reads
            display[0] = bytes(data)
            self._segment = None  # a new mode starts from where the motor is

    def _on_read(self, index: int, subindex: int, od: object) -> int | None:
        """What a master (SDO) or a TPDO reads: the actual values now, computed on demand
        (not stored every tick), and the mode display lagging behind if configured."""
        del subindex, od
        if index in _LIVE:
            return self._live(index)
        if index == 0x6061 and self._lagging_reads > 0:
            self._lagging_reads -= 1
            return self._previous_mode  # the drive has not switched yet
        return None

    def _live(self, index: int) -> int:
        if index == 0x6041:
            return self._statusword()
        if index == 0x6064:
            return _clamp_i32(self.link.position_rad() * self._inc_per_rad)
        if index == 0x6077:  # per mille of the rated torque, at the motor (through the gear)
            motor_mnm = 1e3 * self.link.motor.motor_torque_nm() / self._gear_ratio
            return max(-32768, min(32767, round(1e3 * motor_mnm / self._rated_torque_mnm)))
        return _clamp_i32(self.link.velocity_rad_s() * self._velocity_per_rad_s)

    # -- hooks of the CiA 301 node --------------------------------------------------------------
    def _after_write(self, now_s: float) -> None:
        if not self._controlword_written:
            return
        self._controlword_written = False
        controlword = self._u(0x6040)
        self._step_state(command_of_controlword(controlword, self._controlword), now_s)
        if self.state is State402.OPERATION_ENABLED and self._i(0x6061) == MODE_PP:
            edge = controlword & CW_PP_NEW_SETPOINT and not self._controlword & CW_PP_NEW_SETPOINT
            self._setpoint_ack = bool(edge)
            if edge:
                self._enable(now_s, self._i(0x607A) / self._inc_per_rad)
        self._controlword = controlword
        self._publish_status()

    def _on_sync_app(self, now_s: float) -> None:
        if self.state is State402.OPERATION_ENABLED and self._i(0x6061) == MODE_CSP:
            start = self._setpoint_increments(now_s)
            self._segment = (now_s, start, float(self._i(0x607A)),
                             self._interpolation_period_s())
            self._command_csp(now_s)
        self._publish_status()

    def _on_stopped(self, now_s: float) -> None:
        self._step_state(Command402.DISABLE_VOLTAGE, now_s)
        self._publish_status()

    def _reset_application(self, now_s: float, *, node: bool) -> None:
        if node and self.link.faulted:
            self.link.command(DriveControl.FAULT_RESET, now_s)  # a reboot clears the latches
        self.link.command(DriveControl.DISABLE, now_s)
        self.state = (State402.SWITCH_ON_DISABLED if self.link.ready
                      else State402.NOT_READY_TO_SWITCH_ON)
        if node:
            self._restore_application_defaults()
        else:
            self._publish_status()

    def _application_error(self) -> bool:
        return self.state in (State402.FAULT, State402.FAULT_REACTION_ACTIVE)

    # -- power state machine and motor --------------------------------------------------------
    def _step_state(self, command: Command402, now_s: float) -> None:
        previous = self.state
        if self.state is State402.NOT_READY_TO_SWITCH_ON and self.link.ready:
            self.state = State402.SWITCH_ON_DISABLED
        self.state = drive_transition(self.state, command)
        if previous is State402.FAULT and self.state is not State402.FAULT:
            self.link.command(DriveControl.FAULT_RESET, now_s)
            self._store(0x603F, "<H", 0)
            self._store(0x1001, "<B", 0)
            self.node.emcy.reset()
        if self.state is State402.OPERATION_ENABLED and previous is not self.state:
            self._segment = None
            self._enable(now_s, self.link.position_rad())  # hold until a target comes
        elif self.state is not State402.OPERATION_ENABLED:
            self._segment = None
            if self.link.control is DriveControl.ENABLE:
                self.link.command(DriveControl.DISABLE, now_s)

    def _enable(self, now_s: float, setpoint_rad: float, feedforward_rad_s: float = 0.0) -> None:
        self.link.command(DriveControl.ENABLE, now_s, setpoint_rad, feedforward_rad_s)
        if not self.link.enabled and not self.link.faulted:
            self.state = State402.SWITCH_ON_DISABLED  # the motor refused (e-stop): like STO
            self.link.command(DriveControl.DISABLE, now_s)

    def _setpoint_increments(self, at_s: float) -> float:
        """Where the interpolation is at at_s (the motor's setpoint outside a segment)."""
        if self._segment is None:
            return self.link.setpoint_rad * self._inc_per_rad
        start_s, origin, target, period_s = self._segment
        if period_s <= 0.0 or at_s >= start_s + period_s:
            return target
        return origin + (target - origin) * max(0.0, at_s - start_s) / period_s

    def _command_csp(self, now_s: float) -> None:
        """The setpoint for the next plant tick: the interpolation at the middle of it (a
        ramp held for a tick is then right on average), with the segment's slope."""
        if self._segment is None:
            return
        start_s, origin, target, period_s = self._segment
        at_s = now_s + 0.5 * self._tick_s
        slope = 0.0
        if period_s > 0.0 and at_s < start_s + period_s:
            slope = (target - origin) / period_s / self._inc_per_rad
        self._enable(now_s, self._setpoint_increments(at_s) / self._inc_per_rad, slope)

    def _interpolation_period_s(self) -> float:
        """0x60C2 (value x 10^index s; the EDS default, 1 ms, until the master writes it),
        else 0x1006, else 0 (the target is taken at once)."""
        if 0x60C2 in self.node.object_dictionary:
            value = self._u(0x60C2, 1)
            if value:
                return float(value * 10.0 ** self._i(0x60C2, 2))
        return self._u(0x1006) * 1e-6

    def _publish_status(self) -> None:
        """Store the actual values (for the device's own reads; masters read them live)."""
        for index, fmt in ((0x6041, "<H"), (0x6064, "<i"), (0x606C, "<i"), (0x6077, "<h")):
            if index in self.node.object_dictionary:  # an EDS without 0x6077 has no torque
                self._store(index, fmt, self._live(index))

    def _statusword(self) -> int:
        statusword = STATE_STATUSWORD[self.state] | SW_REMOTE
        if self.state in _POWERED:
            statusword |= SW_VOLTAGE_ENABLED
        mode = self._i(0x6061)
        enabled = self.state is State402.OPERATION_ENABLED
        if (mode == MODE_PP and self._setpoint_ack) or (mode == MODE_CSP and enabled):
            statusword |= SW_PP_SETPOINT_ACK if mode == MODE_PP else SW_FOLLOWS_COMMAND
        if mode == MODE_CSP and self._following_error():
            statusword |= SW_FOLLOWING_ERROR
        return statusword

    def _following_error(self) -> bool:
        if self.link.faults & DriveFault.FOLLOWING_ERROR:
            return True
        window = self._u(0x6065) if 0x6065 in self.node.object_dictionary else _WINDOW_OFF
        if self.state is not State402.OPERATION_ENABLED or window == _WINDOW_OFF:
            return False
        error_rad = self.link.setpoint_rad - self.link.position_rad()
        return abs(error_rad * self._inc_per_rad) > window

    # -- every plant tick -----------------------------------------------------------------------
    def advance(self, now_s: float) -> None:
        """Faults, the RPDO deadline and the motor command; before `outgoing` at now_s."""
        self.network.now_s = now_s
        try:
            self._advance(now_s)
        except Exception:  # never stop the plant: the error is counted (and tested for)
            self.internal_errors += 1
            log.exception("node %d: advance", self.node_id)

    def _advance(self, now_s: float) -> None:
        if now_s > self._last_advance_s:
            self._tick_s = now_s - self._last_advance_s
        self._last_advance_s = now_s
        if self.state is State402.NOT_READY_TO_SWITCH_ON and self.link.ready:
            self.state = State402.SWITCH_ON_DISABLED
            self._publish_status()
        if self.state is State402.OPERATION_ENABLED and self.rpdo_deadline_missed(now_s):
            self.link.motor.raise_fault(DriveFault.COMMAND_TIMEOUT)
        if self.link.faulted and self.state not in (State402.FAULT,
                                                     State402.FAULT_REACTION_ACTIVE):
            self._fault(self.link.faults)
        if self.state is State402.OPERATION_ENABLED:
            if self._segment is not None:
                self._command_csp(now_s)
            else:
                self.link.refresh(now_s)
            if not self.link.enabled and not self.link.faulted:
                self.state = State402.SWITCH_ON_DISABLED  # the motor dropped out (e-stop)
                self.link.command(DriveControl.DISABLE, now_s)
                self._publish_status()

    def _fault(self, faults: DriveFault) -> None:
        code, register = 0x1000, 0x01
        for flag, flag_code, flag_register in _EMCY_OF_FAULT:
            if faults & flag:
                code, register = flag_code, flag_register
                break
        # FAULT REACTION ACTIVE lasts no time here: the motor already holds (brake).
        self.state = State402.FAULT
        self._segment = None
        self.link.command(DriveControl.DISABLE, self.network.now_s)
        self._store(0x603F, "<H", code)
        self._store(0x1001, "<B", register)
        self.node.emcy.send(code, register)
        self.emcy_sent.append(code)
        self._publish_status()

    def status_frames(self, now_s: float) -> list[can.Message]:
        """Nothing on the plant's status schedule: TPDOs go out on SYNC or on events."""
        del now_s
        return []


def _clamp_i32(value: float) -> int:
    if not math.isfinite(value):
        return 0
    return max(-(1 << 31), min((1 << 31) - 1, round(value)))


def emulate_cia402(motor: SimDrive, drive: DriveConfig, start_s: float) -> Cia402Slave:
    """The CiA 402 protocol's emulation (its registry entry's `emulation`): a slave with the
    drive's EDS and scaling in front of `motor`."""
    settings = drive.settings
    return Cia402Slave(motor, drive.node_id, settings.eds_path(),
                       counts_per_rev=settings.counts_per_rev, gear_ratio=settings.gear_ratio,
                       start_s=start_s, velocity_unit=settings.velocity_unit,
                       rated_torque_nm=settings.rated_torque_nm)
