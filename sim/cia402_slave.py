"""An emulated CiA 402 servo: canopen's `LocalNode` (same EDS as the master) on the plant's clock.

canopen provides the object dictionary, the SDO server, the NMT slave (with its heartbeat
producer) and the EMCY producer. `SimNetwork` makes them deterministic: frames they send go to
an outbox the plant returns from `outgoing`, and periodic sends (the heartbeat) are emitted on
plant time instead of python-can's threads. This module adds what canopen leaves to the
application: PDOs from the mapping the master wrote (read from the object dictionary at each
use), SYNC-driven CSP (RPDO data applied and TPDOs sampled at SYNC, the velocity between targets
over the interpolation time period 0x60C2), profile position on the new-set-point edge, the
RPDO deadline (0x1400:05), the 402 power state machine (`drivers.cia402_states`), and EMCY +
FAULT when the motor faults.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import can
import canopen
from canopen.network import PeriodicMessageTask
from canopen.sdo.exceptions import SdoAbortedError

from drivers.cia402_codec import (
    HEARTBEAT_BASE,
    NMT_ID,
    SDO_REQUEST_BASE,
    SYNC_ID,
    increments_per_rad,
    velocity_units_per_rad_s,
)
from drivers.cia402_states import (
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
from drivers.codec import DriveControl, DriveFault
from sim.devices import SimDrive
from sim.motor_link import MotorLink

MODE_PP, MODE_CSP = 1, 8
ABORT_VALUE_RANGE = 0x06090030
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


class SimPeriodicTask(PeriodicMessageTask):
    """canopen's periodic send on plant time (first frame one period after the start)."""

    def __init__(self, network: SimNetwork, can_id: int, data: bytes, period_s: float) -> None:
        # No super().__init__: it would start a python-can thread on a bus we do not have.
        self.msg = can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=False)
        self.period = period_s
        self._network = network
        self.next_s = network.now_s + period_s
        self.active = True

    def stop(self) -> None:
        self.active = False

    def update(self, data: bytes) -> None:
        self.msg = can.Message(arbitration_id=self.msg.arbitration_id, data=bytes(data),
                               is_extended_id=False)


class SimNetwork(canopen.Network):
    """A canopen network with no bus: an outbox and plant-time periodic tasks."""

    def __init__(self) -> None:
        super().__init__(bus=None)
        self.now_s = 0.0
        self.outbox: list[can.Message] = []
        self.tasks: list[SimPeriodicTask] = []

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self.outbox.append(can.Message(arbitration_id=can_id, data=bytes(data),
                                       is_extended_id=False, is_remote_frame=remote))

    def send_periodic(self, can_id: int, data: bytes, period: float,
                      remote: bool = False) -> PeriodicMessageTask:
        del remote
        task = SimPeriodicTask(self, can_id, data, period)
        self.tasks = [t for t in self.tasks if t.active] + [task]
        return task

    def take(self, now_s: float) -> list[can.Message]:
        """Periodic frames due by now_s (one per task even if late), then the outbox."""
        frames: list[can.Message] = []
        for task in self.tasks:
            if task.active and task.next_s <= now_s + 1e-9:
                frames.append(task.msg)
                task.next_s = max(task.next_s + task.period, now_s)
        frames.extend(self.outbox)
        self.outbox = []
        return frames


class Cia402Slave:
    """One emulated CiA 402 drive in front of a plant motor."""

    def __init__(self, motor: SimDrive, node_id: int, eds_path: Path, *, counts_per_rev: int,
                 gear_ratio: float, supported_modes: int = 0x81, start_s: float = 0.0,
                 mode_display_lag_reads: int = 0, velocity_unit: str = "inc/s") -> None:
        """`mode_display_lag_reads`: after a write of 0x6060, this many reads of 0x6061 still
        show the previous mode (a drive that switches modes in its own time).
        `velocity_unit`: of 0x606C, as `drivers.cia402_codec.VELOCITY_UNITS`."""
        self.link = MotorLink(motor)
        self.node_id = node_id
        self.network = SimNetwork()
        self.network.now_s = start_s
        self.node = canopen.LocalNode(node_id, str(eds_path))
        self.network.add_node(self.node)
        self.node.set_data(0x6502, 0, struct.pack("<I", supported_modes))
        self.node.add_write_callback(self._on_write)  # type: ignore[no-untyped-call]
        self.node.add_read_callback(self._on_read)  # type: ignore[no-untyped-call]
        self._mode_display_lag_reads = mode_display_lag_reads
        self._lagging_reads = 0
        self._previous_mode = 0
        self._inc_per_rad = increments_per_rad(counts_per_rev, gear_ratio)
        self._velocity_per_rad_s = velocity_units_per_rad_s(velocity_unit, counts_per_rev,
                                                            gear_ratio)
        self.state = State402.NOT_READY_TO_SWITCH_ON
        self._controlword = 0
        self._pending_rpdo: dict[int, bytes] = {}
        self._last_rpdo_s: float | None = None
        self._last_sync_s: float | None = None
        self._previous_target: int | None = None
        self._sync_count = 0
        self._setpoint_ack = False
        self.emcy_sent: list[int] = []
        self.syncs = 0
        # Power-up: boot-up message, then pre-operational (canopen starts the heartbeat here
        # if 0x1017 is already non-zero).
        self.network.send_message(HEARTBEAT_BASE + node_id, bytes((0,)))
        self.node.nmt.state = "PRE-OPERATIONAL"

    # -- object dictionary ----------------------------------------------------------------------
    def _u(self, index: int, subindex: int = 0) -> int:
        return int.from_bytes(self.node.get_data(index, subindex), "little", signed=False)

    def _i(self, index: int) -> int:
        return int.from_bytes(self.node.get_data(index, 0), "little", signed=True)

    def _put(self, index: int, fmt: str, value: int) -> None:
        self.node.set_data(index, 0, struct.pack(fmt, value))

    def _on_write(self, index: int, subindex: int, od: object, data: bytes) -> None:
        del subindex, od
        if index == 0x6060:
            (mode,) = struct.unpack("<b", data)
            if mode not in (MODE_PP, MODE_CSP) or not self._u(0x6502) & (1 << (mode - 1)):
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            display = self.node.data_store.setdefault(0x6061, {})
            self._previous_mode = struct.unpack("<b", display.get(0, b"\x00"))[0]
            self._lagging_reads = self._mode_display_lag_reads
            display[0] = bytes(data)

    def _on_read(self, index: int, subindex: int, od: object) -> int | None:
        del subindex, od
        if index == 0x6061 and self._lagging_reads > 0:
            self._lagging_reads -= 1
            return self._previous_mode  # the drive has not switched yet
        return None

    def _mapping(self, map_index: int) -> list[tuple[int, int, int]]:
        """(index, subindex, bits) of each entry of a PDO mapping object."""
        entries = []
        for sub in range(1, self._u(map_index, 0) + 1):
            entry = self._u(map_index, sub)
            entries.append((entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF))
        return entries

    def _pdo_cob_ids(self, comm_base: int) -> list[tuple[int, int]]:
        """(number, COB-ID) of the valid PDOs (bit 31 clear) with comm objects at comm_base."""
        found = []
        for number in range(512):
            index = comm_base + number
            if index not in self.node.object_dictionary:
                break
            cob_id = self._u(index, 1)
            if not cob_id & 0x80000000:
                found.append((number, cob_id & 0x7FF))
        return found

    # -- receive --------------------------------------------------------------------------------
    @property
    def operational(self) -> bool:
        return self.node.nmt.state == "OPERATIONAL"

    def receive_ids(self) -> set[int]:
        ids = {NMT_ID, SYNC_ID, SDO_REQUEST_BASE + self.node_id}
        ids.update(cob for _, cob in self._pdo_cob_ids(0x1400))
        return ids

    def handle(self, msg: can.Message, now_s: float) -> bool:
        self.network.now_s = now_s
        frame_id = msg.arbitration_id
        if frame_id == SYNC_ID:
            if self.operational:
                self._on_sync(now_s)
            return True
        for number, cob_id in self._pdo_cob_ids(0x1400):
            if frame_id == cob_id:
                if not self.operational:
                    return False
                self._pending_rpdo[number] = bytes(msg.data)
                self._last_rpdo_s = now_s
                return True
        if frame_id in (NMT_ID, SDO_REQUEST_BASE + self.node_id):
            self.network.notify(frame_id, bytearray(msg.data), now_s)
            if self.node.nmt.state == "INITIALISING":  # after a reset: boot-up, then pre-op
                self.node.nmt.state = "PRE-OPERATIONAL"
            return True
        return False

    # -- SYNC: apply RPDOs, run the state machine, command the motor, send TPDOs --------------
    def _on_sync(self, now_s: float) -> None:
        self.syncs += 1
        for number, data in sorted(self._pending_rpdo.items()):
            self._apply_rpdo(0x1600 + number, data)
        new_setpoint = bool(self._pending_rpdo) or self._previous_target is None
        self._pending_rpdo = {}
        controlword = self._u(0x6040)
        self._step_state(command_of_controlword(controlword, self._controlword), now_s)
        self._command_motor(controlword, now_s, new_setpoint)
        self._controlword = controlword
        self._last_sync_s = now_s
        self._sync_count += 1
        self._publish_status()
        for number, cob_id in self._pdo_cob_ids(0x1800):
            trans_type = self._u(0x1800 + number, 2)
            if 1 <= trans_type <= 240 and self._sync_count % trans_type == 0:
                data = b"".join(self.node.get_data(i, s) for i, s, _ in
                                self._mapping(0x1A00 + number))
                self.network.send_message(cob_id, data)

    def _apply_rpdo(self, map_index: int, data: bytes) -> None:
        offset = 0
        for index, subindex, bits in self._mapping(map_index):
            size = bits // 8
            self.node.set_data(index, subindex, data[offset:offset + size])
            offset += size

    def _step_state(self, command: Command402, now_s: float) -> None:
        previous = self.state
        if self.state is State402.NOT_READY_TO_SWITCH_ON and self.link.ready:
            self.state = State402.SWITCH_ON_DISABLED
        self.state = drive_transition(self.state, command)
        if previous is State402.FAULT and self.state is not State402.FAULT:
            self.link.command(DriveControl.FAULT_RESET, now_s)
            self._put(0x603F, "<H", 0)
            self.node.set_data(0x1001, 0, b"\x00")
            self.node.emcy.reset()
        if self.state is State402.OPERATION_ENABLED and previous is not self.state:
            self._previous_target = None

    def _command_motor(self, controlword: int, now_s: float, new_setpoint: bool) -> None:
        if self.state is not State402.OPERATION_ENABLED:
            if self.link.control is DriveControl.ENABLE:
                self.link.command(DriveControl.DISABLE, now_s)
            self._previous_target = None
            return
        target = self._i(0x607A)
        mode = self._i(0x6061)
        if mode == MODE_PP:
            edge = controlword & CW_PP_NEW_SETPOINT and not self._controlword & CW_PP_NEW_SETPOINT
            self._setpoint_ack = bool(edge)
            if edge or self.link.control is not DriveControl.ENABLE:
                self.link.command(DriveControl.ENABLE, now_s, target / self._inc_per_rad)
            return
        feedforward = 0.0
        period_s = self._interpolation_period_s()
        if period_s <= 0.0 and self._last_sync_s is not None:
            period_s = now_s - self._last_sync_s
        if self._previous_target is not None and new_setpoint and period_s > 0.0:
            feedforward = (target - self._previous_target) / self._inc_per_rad / period_s
        self._previous_target = target
        self.link.command(DriveControl.ENABLE, now_s, target / self._inc_per_rad, feedforward)
        if not self.link.enabled:  # the motor refused (e-stop inhibit): like STO
            self.state = State402.SWITCH_ON_DISABLED

    def _interpolation_period_s(self) -> float:
        """The time each CSP target is interpolated over: 0x60C2 (value x 10^index s; the
        EDS default, 1 ms, until the master writes it), else 0x1006, else 0 (measured)."""
        value = self._u(0x60C2, 1)
        if value:
            index = int.from_bytes(self.node.get_data(0x60C2, 2), "little", signed=True)
            return float(value * 10.0 ** index)
        return self._u(0x1006) * 1e-6

    def _publish_status(self) -> None:
        statusword = STATE_STATUSWORD[self.state] | SW_REMOTE
        if self.state in _POWERED:
            statusword |= SW_VOLTAGE_ENABLED
        if self._setpoint_ack:
            statusword |= SW_PP_SETPOINT_ACK
        self._put(0x6041, "<H", statusword)
        self._put(0x6064, "<i", _clamp_i32(self.link.position_rad() * self._inc_per_rad))
        self._put(0x606C, "<i", _clamp_i32(self.link.velocity_rad_s()
                                           * self._velocity_per_rad_s))

    # -- every plant tick -----------------------------------------------------------------------
    def advance(self, now_s: float) -> None:
        """Faults, the RPDO deadline and the motor command; before `outgoing` at now_s."""
        self.network.now_s = now_s
        if self.state is State402.NOT_READY_TO_SWITCH_ON and self.link.ready:
            self.state = State402.SWITCH_ON_DISABLED
            self._publish_status()
        deadline_ms = self._u(0x1400, 5)
        if (self.state is State402.OPERATION_ENABLED and deadline_ms > 0
                and self._last_rpdo_s is not None
                and now_s - self._last_rpdo_s > deadline_ms * 1e-3):
            self.link.motor.raise_fault(DriveFault.COMMAND_TIMEOUT)
        if self.link.faulted and self.state not in (State402.FAULT,
                                                     State402.FAULT_REACTION_ACTIVE):
            self._fault(self.link.faults)
        if self.state is State402.OPERATION_ENABLED:
            self.link.refresh(now_s)

    def _fault(self, faults: DriveFault) -> None:
        code, register = 0x1000, 0x01
        for flag, flag_code, flag_register in _EMCY_OF_FAULT:
            if faults & flag:
                code, register = flag_code, flag_register
                break
        # FAULT REACTION ACTIVE lasts no time here: the motor already holds (brake).
        self.state = State402.FAULT
        self._put(0x603F, "<H", code)
        self.node.set_data(0x1001, 0, bytes((register,)))
        self.node.emcy.send(code, register)
        self.emcy_sent.append(code)
        self._publish_status()

    def outgoing(self, now_s: float) -> list[can.Message]:
        """Everything the drive sent since the last call (SDO, TPDO, EMCY) and heartbeats due."""
        return self.network.take(now_s)

    def status_frames(self, now_s: float) -> list[can.Message]:
        """Nothing on the plant's status schedule: TPDOs go out on SYNC."""
        del now_s
        return []


def _clamp_i32(value: float) -> int:
    if not math.isfinite(value):
        return 0
    return max(-(1 << 31), min((1 << 31) - 1, round(value)))
