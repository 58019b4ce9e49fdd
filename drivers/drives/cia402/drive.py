"""`Cia402Drive`: a CiA 402 servo (EPOS4, Faulhaber, Copley, ...) behind `MotorDrive`.

Start-up (blocking, before the loop) is `drivers.drives.cia402.startup`. In the loop, each cycle:

- `handle` decodes TPDO1 (statusword, position), TPDO2 (velocity), the heartbeat and EMCY;
- `command_frames` returns RPDO1 (controlword from the power-state table + target position),
  and for the one drive that produces it (the first CiA 402 drive) the SYNC *before* it, so
  the SYNC is the first CiA 402 frame of the cycle. A synchronous RPDO is applied at the next
  SYNC: every drive applies the previous cycle's RPDO at this SYNC, a constant one-period
  latency whatever order the CAN controller transmits in. (SYNC last would depend on FIFO
  transmission: a controller that picks pending TX buffers by ID sends SYNC 0x080 before a
  still-pending RPDO 0x202, so one drive would apply its setpoint a cycle later than the
  other, depending on timing.) The SYNC comes from the loop, so it stops when the loop stops
  and the drive's RPDO deadline trips.
- `health`: STALE without a fresh TPDO1; FAULTED on a lost heartbeat (consumer side), an NMT
  state other than operational, a FAULT statusword, an active EMCY, or a failed start-up.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import can

from drivers.drives.base import DriveFault, DriveReading, DriveState, MotorDrive, reading_of
from drivers.drives.cia402.codec import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    TPDO1_BASE,
    TPDO2_BASE,
    Emcy,
    NmtState,
    Rpdo1,
    decode_emcy,
    decode_heartbeat,
    decode_tpdo1,
    decode_tpdo2_torque,
    describe_emcy,
    drive_fault_of_emcy,
    encode_rpdo1,
    encode_sync,
    increments_from_rad,
    rad_from_increments,
    velocity_units_per_rad_s,
)
from drivers.drives.cia402.startup import (
    MODE_PROFILE_POSITION,
    DriveStartupError,
    StartupSettings,
    configure_drive,
)
from drivers.drives.cia402.states import (
    CW_FAULT_RESET,
    CW_PP_CHANGE_IMMEDIATELY,
    CW_PP_NEW_SETPOINT,
    Goal,
    State402,
    controlword_toward,
    state_from_statusword,
)
from drivers.errors import FrameError
from drivers.frame_supervisor import FrameSupervisor, outside, position_jump
from drivers.health import Health, HealthState, RejectionCounter, RejectReason
from drivers.supervised import SupervisedDevice
from drivers.torque_reading import TorqueReading, pulley_torque_of_permille

if TYPE_CHECKING:  # only for the settings functions: config.py builds on this package
    from drivers.config import BusConfig

log = logging.getLogger("drivers.cia402")

FAULT_RESET_TIMEOUT_S = 0.5  # a fault reset not carried out by then is dropped (and logged)
_FAULTED = (State402.FAULT, State402.FAULT_REACTION_ACTIVE)

_DRIVE_STATE = {
    State402.OPERATION_ENABLED: DriveState.ENABLED,
    State402.FAULT: DriveState.FAULT,
    State402.FAULT_REACTION_ACTIVE: DriveState.FAULT,
    State402.NOT_READY_TO_SWITCH_ON: DriveState.STARTING,
}


@dataclass(frozen=True)
class Cia402Feedback:
    """TPDO1 in our units."""

    statusword: int
    state: State402
    position_rad: float


@dataclass(frozen=True)
class Cia402Settings:
    """Everything a `Cia402Drive` needs from `configs/bus.yaml` (see `DriveConfig`)."""

    node_id: int
    eds_path: Path
    counts_per_rev: int
    gear_ratio: float
    cycle_period_s: float
    heartbeat_producer_ms: int
    heartbeat_timeout_s: float
    rpdo_timeout_ms: int
    position_limit_rad: float
    velocity_limit_rad_s: float
    stale_after_s: float
    log_interval_s: float = 1.0
    sdo_timeout_s: float = 0.3
    velocity_unit: str = "inc/s"  # of 0x606C and 0x6081 (codec.VELOCITY_UNITS)
    rated_torque_nm: float = 0.5  # 0x6076: the unit of 0x6077 x 1000
    torque_stale_after_s: float = 0.05


class Cia402Drive(SupervisedDevice[Cia402Feedback], MotorDrive):
    """One CiA 402 drive; `produces_sync` for exactly one drive on the bus."""

    def __init__(self, name: str, settings: Cia402Settings, *, produces_sync: bool) -> None:
        self.name = name
        self.settings = settings
        self.node_id = settings.node_id
        self.produces_sync = produces_sync
        self._scale = (settings.counts_per_rev, settings.gear_ratio)
        self._velocity_per_rad_s = velocity_units_per_rad_s(settings.velocity_unit,
                                                            *self._scale)
        self.rejections = RejectionCounter(name, log_interval_s=settings.log_interval_s)
        self._tpdo1 = FrameSupervisor(
            name, TPDO1_BASE + self.node_id, self._decode_tpdo1, None, self._implausible,
            stale_after_s=settings.stale_after_s, max_counter_step=2,
            log_interval_s=settings.log_interval_s, rejections=self.rejections,
            continuous=self._discontinuous)
        self._rx = self._tpdo1  # the reading and freshness of `SupervisedDevice`
        self._velocity_rad_s = 0.0
        self.torque = TorqueReading(settings.torque_stale_after_s)
        self._heartbeat_s: float | None = None
        self.nmt_state: NmtState | None = None
        self.emcy: Emcy | None = None  # the active EMCY (None after an error reset)
        self.emcy_count = 0
        self.mode: int | None = None  # set by a successful start-up
        self.startup_error: str | None = None
        self._reset_requested = False
        self._reset_since_s: float | None = None  # the first cycle of the pending request
        self._reset_saw_fault = False  # the drive was seen faulted since the request
        self._pp_toggle = False
        self.last_controlword: int | None = None
        self.syncs_sent = 0

    # -- start-up -------------------------------------------------------------------------------
    @classmethod
    def from_config(cls, config: BusConfig, index: int) -> Cia402Drive:
        """Drive `index` of a bus configuration. Of the CiA 402 drives, the first one produces
        the bus's SYNC (one per cycle, before every RPDO of the cycle: the executive asks the
        drives for their frames in order), so every drive applies the previous cycle's RPDO at
        it, whatever order the controller transmits."""
        first = next(i for i, d in enumerate(config.drives) if d.protocol == "cia402")
        return cls(f"drive{index + 1}", cia402_settings(config, index),
                   produces_sync=index == first)

    def startup(self, bus: can.BusABC) -> None:
        """NMT/SDO configuration (blocks). A failure is logged and reported by `health`
        (FAULTED with the step that failed) rather than raised: a fault changes state, not
        the process. Idempotent: a second call on a configured drive does nothing."""
        if self.mode is not None:
            return
        s = self.settings
        settings = StartupSettings(
            node_id=s.node_id, eds_path=s.eds_path,
            heartbeat_producer_ms=s.heartbeat_producer_ms, rpdo_timeout_ms=s.rpdo_timeout_ms,
            cycle_period_us=round(s.cycle_period_s * 1e6),
            profile_velocity=round(s.velocity_limit_rad_s * self._velocity_per_rad_s),
            sdo_timeout_s=s.sdo_timeout_s)
        try:
            result = configure_drive(bus, settings)
        except DriveStartupError as err:
            self.startup_error = str(err)
            log.error("%s: %s", self.name, err)
            return
        self.mode = result.mode
        self.startup_error = None

    # -- receive --------------------------------------------------------------------------------
    def receive_ids(self) -> Sequence[int]:
        node = self.node_id
        return (TPDO1_BASE + node, TPDO2_BASE + node, HEARTBEAT_BASE + node, EMCY_BASE + node)

    def _decode_tpdo1(self, msg: can.Message) -> Cia402Feedback:
        tpdo = decode_tpdo1(msg)
        return Cia402Feedback(tpdo.statusword, state_from_statusword(tpdo.statusword),
                              rad_from_increments(tpdo.position_actual_inc, *self._scale))

    def _discontinuous(self, previous: Cia402Feedback, feedback: Cia402Feedback,
                       elapsed_s: float) -> str | None:
        return position_jump(previous.position_rad, feedback.position_rad, elapsed_s,
                             self.settings.velocity_limit_rad_s)

    def _implausible(self, feedback: Cia402Feedback) -> str | None:
        limit = self.settings.position_limit_rad
        if outside(feedback.position_rad, limit):
            return f"position {feedback.position_rad:g} rad beyond {limit:g}"
        return None

    def handle(self, msg: can.Message, now: float) -> bool:
        frame_id = msg.arbitration_id - self.node_id
        try:
            if frame_id == TPDO1_BASE:
                return self._tpdo1.handle(msg, now) is not None
            if frame_id == TPDO2_BASE:
                return self._handle_velocity(msg, now)
            if frame_id == HEARTBEAT_BASE:
                self.nmt_state = decode_heartbeat(msg)
                self._heartbeat_s = now
                return True
            if frame_id == EMCY_BASE:
                return self._handle_emcy(decode_emcy(msg), now)
        except FrameError as err:
            self.rejections.reject(err.reason, now, msg, err.detail)
        return False

    def _handle_velocity(self, msg: can.Message, now: float) -> bool:
        velocity_units, torque_permille = decode_tpdo2_torque(msg)
        velocity = velocity_units / self._velocity_per_rad_s
        if outside(velocity, self.settings.velocity_limit_rad_s):
            self.rejections.reject(RejectReason.OUT_OF_RANGE, now, msg,
                                   f"velocity {velocity:g} rad/s")
            return False
        self._velocity_rad_s = velocity
        if torque_permille is not None:
            self.torque.update(pulley_torque_of_permille(
                torque_permille, self.settings.rated_torque_nm, self.settings.gear_ratio), now)
        return True

    def _handle_emcy(self, emcy: Emcy, now: float) -> bool:
        del now
        self.emcy_count += 1
        if emcy.error_code == 0x0000:
            self.emcy = None  # "error reset or no error": the drive cleared its errors
            return True
        self.emcy = emcy
        log.error("%s: EMCY 0x%04x (%s), error register 0x%02x", self.name, emcy.error_code,
                  describe_emcy(emcy.error_code), emcy.error_register)
        return True

    # -- transmit -------------------------------------------------------------------------------
    def state402(self) -> State402:
        latest = self._tpdo1.latest
        return State402.NOT_READY_TO_SWITCH_ON if latest is None else latest.state

    def command_frames(self, position_rad: float, velocity_rad_s: float, enable: bool,
                       now: float) -> list[can.Message]:
        """RPDO1 (after the cycle's SYNC if this drive produces it); FrameEncodeError (a
        ValueError) if the target does not fit INT32 increments. Velocity feed-forward is not
        sent: a CSP drive derives it from consecutive targets (its 0x1006 period)."""
        del velocity_rad_s
        state = self.state402()
        goal = Goal.ENABLED if enable else Goal.DISABLED
        controlword = controlword_toward(state, goal,
                                         fault_reset=self._fault_reset_now(state, now))
        latest = self._tpdo1.latest
        if state is not State402.OPERATION_ENABLED and latest is not None:
            # The target follows the actual position until the drive is enabled, so enabling
            # never starts with a jump to a setpoint the drive was not tracking.
            position_rad = latest.position_rad
        if self.mode == MODE_PROFILE_POSITION and state is State402.OPERATION_ENABLED:
            # Profile position: a new set-point on each rising edge of bit 4, applied at once
            # (bit 5), so a set-point reaches the drive every second cycle.
            self._pp_toggle = not self._pp_toggle
            controlword |= CW_PP_CHANGE_IMMEDIATELY | (CW_PP_NEW_SETPOINT if self._pp_toggle
                                                       else 0)
        target = increments_from_rad(position_rad, *self._scale)
        rpdo = encode_rpdo1(self.node_id, Rpdo1(controlword, target))
        self.last_controlword = controlword
        if not self.produces_sync:
            return [rpdo]
        self.syncs_sent += 1
        return [encode_sync(), rpdo]

    def final_frames(self) -> list[can.Message]:
        """The SYNC that applies the last RPDOs (from the drive that produces SYNC): with the
        SYNC first in each cycle, a last disable would otherwise wait for one that never
        comes, until the drive's RPDO deadline faults it."""
        if not self.produces_sync:
            return []
        self.syncs_sent += 1
        return [encode_sync()]

    def _fault_reset_now(self, state: State402, now: float) -> bool:
        """Whether this cycle's controlword is the fault reset (CiA 402 transition 15: a
        rising edge of bit 7 while the drive is in FAULT).

        A request stays pending until it is carried out: the drive seen in FAULT and bit 7
        sent high after a word with it low (0x0000, then 0x0080), or the drive out of FAULT
        by itself. While the last TPDO shows FAULT REACTION ACTIVE, or lags (not fresh, or
        not yet faulted with an EMCY active), the word keeps bit 7 low and the request
        waits, for at most FAULT_RESET_TIMEOUT_S. A fresh drive that is not faulted and has
        no active EMCY has nothing to reset: the request ends at once.
        """
        if not self._reset_requested:
            return False
        if self._reset_since_s is None:
            self._reset_since_s = now
        faulted = state in _FAULTED
        self._reset_saw_fault |= faulted
        if not faulted and (self._reset_saw_fault or (
                self.emcy is None and self._tpdo1.freshness(now) is HealthState.FRESH)):
            self._end_fault_reset(clear_emcy=True)  # out of FAULT, or never in it
            return False
        if now - self._reset_since_s > FAULT_RESET_TIMEOUT_S:
            log.warning("%s: fault reset dropped after %.3f s: the drive stayed %s", self.name,
                        now - self._reset_since_s, state.value)
            self._end_fault_reset(clear_emcy=not faulted)
            return False
        previous = self.last_controlword
        if state is not State402.FAULT or previous is None or previous & CW_FAULT_RESET:
            return False  # not yet: this word keeps bit 7 low, so that it can rise
        self._end_fault_reset(clear_emcy=True)  # the EMCY the reset answers is history
        return True

    def _end_fault_reset(self, *, clear_emcy: bool) -> None:
        self._reset_requested = False
        self._reset_since_s = None
        self._reset_saw_fault = False
        if clear_emcy:
            self.emcy = None

    def request_fault_reset(self) -> None:
        """Reset a FAULT with the next frames that can (see `_fault_reset_now`)."""
        self._reset_requested = True
        self._reset_since_s = None
        self._reset_saw_fault = False

    # -- what the controller sees ---------------------------------------------------------------
    def status(self) -> DriveReading | None:
        reading = self.latest_reading()
        if reading is None:
            return None
        latest, received_s = reading
        state = _DRIVE_STATE.get(latest.state, DriveState.DISABLED)
        faults = DriveFault.NONE if self.emcy is None else drive_fault_of_emcy(
            self.emcy.error_code)
        # No command counter in CiA 402: a synchronous RPDO is applied at the SYNC after it.
        return reading_of(latest.position_rad, self._velocity_rad_s, state, faults,
                          received_s, 0)

    def pulley_torque_nm(self, now: float) -> float | None:
        return self.torque.fresh(now)

    def health(self, now: float) -> Health:
        state, detail = self._health_state(now)
        return self.health_record(state, detail)

    def health_state(self, now: float) -> HealthState:
        return self._health_state(now)[0]

    def _health_state(self, now: float) -> tuple[HealthState, str]:
        if self.startup_error is not None:
            return HealthState.FAULTED, self.startup_error
        if self._heartbeat_s is not None:
            age_s = now - self._heartbeat_s
            if age_s > self.settings.heartbeat_timeout_s:
                return HealthState.FAULTED, f"heartbeat lost ({age_s:.3f} s since the last)"
            if self.nmt_state is not NmtState.OPERATIONAL:
                name = "unknown" if self.nmt_state is None else self.nmt_state.name
                return HealthState.FAULTED, f"NMT state {name}"
        freshness = self._tpdo1.freshness(now)
        if freshness is HealthState.STALE:
            return HealthState.STALE, "no TPDO1" if self._tpdo1.latest is None else ""
        if self._heartbeat_s is None:
            return HealthState.STALE, "no heartbeat yet"
        if self.emcy is not None:
            code = self.emcy.error_code
            return HealthState.FAULTED, (f"EMCY 0x{code:04x} ({describe_emcy(code)}), "
                                         f"register 0x{self.emcy.error_register:02x}")
        state = self.state402()
        if state in (State402.FAULT, State402.FAULT_REACTION_ACTIVE):
            return HealthState.FAULTED, f"CiA 402 state {state.value}"
        return HealthState.FRESH, ""


def cia402_settings(config: BusConfig, index: int) -> Cia402Settings:
    """The settings of drive `index` (0 or 1) of a bus configuration."""
    node_id, drive = config.drives[index].node_id, config.drives[index].settings
    return Cia402Settings(
        node_id=node_id, eds_path=drive.eds_path(), counts_per_rev=drive.counts_per_rev,
        gear_ratio=drive.gear_ratio, cycle_period_s=drive.cycle_period_s,
        heartbeat_producer_ms=max(1, round(drive.heartbeat_period_s * 1000)),
        heartbeat_timeout_s=drive.heartbeat_timeout_s,
        rpdo_timeout_ms=round(drive.watchdog_timeout_s * 1000),
        sdo_timeout_s=drive.sdo_timeout_s, velocity_unit=drive.velocity_unit,
        rated_torque_nm=drive.rated_torque_nm,
        torque_stale_after_s=config.timing.torque_stale_after_s,
        position_limit_rad=config.limits.pulley_position_limit_rad,
        velocity_limit_rad_s=config.limits.pulley_velocity_limit_rad_s,
        stale_after_s=config.timing.drive_stale_after_s,
        log_interval_s=config.timing.log_interval_s)
