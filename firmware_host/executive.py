"""The executive: read -> update -> write against absolute deadlines, with the state machine.

One `cycle(now, dt)` is: drain the bus into the drivers, take a health snapshot, let the
watchdog and the state machine decide, run the pure control law in the mode the state asks for,
and send every command frame of the cycle together. Any exception inside a cycle is caught at
the cycle boundary: the executive goes to FAULT (CONTROL_ERROR), commands the safe action and
keeps running and logging (a fault changes state, not the process).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence

import can

from controller.config import ArmConfig, ConfigError
from controller.control_config import ControlConfig
from controller.control_law import ControlOutput, Mode, TensionController
from controller.control_types import input_of
from controller.experiment import ExperimentProgram
from controller.teleop import TargetGenerator
from drivers import (
    BusConfig,
    BusReader,
    BusWriter,
    LoadCell,
    MotorDrive,
    OperatorInput,
    make_drives,
)
from drivers.config import FrameIds
from drivers.health import HealthState
from drivers.jog import JogReading
from drivers.wirearm_codec import ControllerCommandKind, DriveState, Heartbeat, encode_heartbeat
from firmware_host.command_guard import CommandGuard
from firmware_host.cycle_report import CycleReport, telemetry_record
from firmware_host.drive_enable import DriveEnables
from firmware_host.remote_jog import RemoteJog
from firmware_host.state_machine import Event, FaultReason, State, StateMachine
from firmware_host.telemetry import TelemetrySink
from firmware_host.tension_check import TensionBound, TensionCrossCheck
from firmware_host.torque_check import TorqueCrossCheck
from firmware_host.watchdog import DeviceSnapshot, Watchdog

log = logging.getLogger("firmware_host.executive")

__all__ = ["CycleReport", "Executive"]

_TRACKING_STATES = (State.READY, State.RUN)
_SUPERVISED_STATES = (State.PRETENSION, State.READY, State.RUN)
# Faults after which the drives and load cells are known good, so moving back to the pretension
# zero is safe; every other fault holds.
_RETURNABLE_FAULTS = frozenset({FaultReason.JOG_LOST, FaultReason.OVERRUN_STREAK})
_COMMAND_EVENTS = {
    ControllerCommandKind.RESET: Event.RESET,
    ControllerCommandKind.RUN: Event.RUN,
    ControllerCommandKind.STOP: Event.STOP,
}


class Executive:
    """Owns the drivers, the control law, the target generator and the state machine."""

    def __init__(self, bus: can.BusABC, arm: ArmConfig, control: ControlConfig,
                 bus_config: BusConfig, *, telemetry: TelemetrySink | None = None,
                 truth_tip_angle: Callable[[], float] | None = None,
                 drives: Sequence[MotorDrive] | None = None,
                 experiment: ExperimentProgram | None = None,
                 remote_jog: RemoteJog | None = None) -> None:
        self.bus = bus
        self.control = control
        self.ids = FrameIds(bus_config)
        self.drives = list(drives) if drives is not None else make_drives(bus_config)
        if len(self.drives) != 2:  # one per wire: the cycle reads and commands exactly two
            raise ValueError(f"the executive needs 2 drives, got {len(self.drives)}")
        self.load_cells = [LoadCell.from_config(bus_config, index) for index in range(2)]
        self.operator = OperatorInput.from_config(bus_config)
        self.remote_jog = remote_jog  # a second jog source (Foxglove's Teleop panel), or None
        timing = bus_config.timing
        # A reading older than its freshness window when drained is dropped, not used as new;
        # operator frames are not (an e-stop or a STOP late is still one).
        self.reader = BusReader(bus, [*self.drives, *self.load_cells, self.operator],
                                log_interval_s=timing.log_interval_s,
                                max_age_s=min(timing.drive_stale_after_s,
                                              timing.tension_stale_after_s),
                                keep_ids=self.operator.receive_ids())
        self.writer = BusWriter(bus, send_timeout_s=bus_config.bus.send_timeout_s,
                                log_interval_s=bus_config.timing.log_interval_s)
        # With an experiment (wirearm calibrate), RUN runs it instead of tracking the tip.
        self.controller = TensionController(arm, control, experiment)
        low, high = self.controller.reachable_tip_angle_rad
        self.targets = TargetGenerator(low, high, control.jog_max_rate_rad_s,
                                       control.jog_max_accel_rad_s2,
                                       self.controller.reference_tip_angle_rad)
        self.watchdog = Watchdog(control)
        self.machine = StateMachine()
        self.telemetry = telemetry
        self.truth_tip_angle = truth_tip_angle
        self.cycle_count = 0
        self.overrun_streak = 0
        self.missed_deadlines = 0
        self.last_report: CycleReport | None = None
        self._pretension_ok_since: float | None = None
        self._next_heartbeat_s = -math.inf
        self._pending: list[Event] = []
        self._estop_presses_seen = 0
        self._safe_mode: Mode | None = None  # chosen when a fault or e-stop begins
        self.enables = DriveEnables(self.drives)
        self.guard = CommandGuard(self.drives, control)
        self.tension_check = TensionCrossCheck(
            self.controller.compliance_m_per_n, arm.pulley_radius_m,
            TensionBound.from_config(control, self.controller.pretension_n))
        self.torque_check = TorqueCrossCheck.for_bus(bus_config, arm.pulley_radius_m)
        self._dt = control.period_s  # this cycle's period, for the guard's rate bound
        self.safe_frame_errors = 0
        self.resets_refused = 0  # RESETs while an e-stop was still pressed
        _check_freshness_windows(bus_config, control)

    # -- operator requests (from the command line, a test, or a CAN command) -------------------
    def request(self, event: Event) -> None:
        """Queue RUN, STOP or RESET for the next cycle (applied at the cycle boundary)."""
        if event not in (Event.RUN, Event.STOP, Event.RESET):
            raise ValueError(f"only RUN, STOP and RESET can be requested, got {event}")
        self._pending.append(event)

    def startup(self, now: float) -> None:
        """Once before the loop: drive start-up sequences, then wait for the devices."""
        for drive in self.drives:
            drive.startup(self.bus)
        self.machine.fire(Event.START, now)

    def shutdown(self, now: float) -> None:
        """Leaving the loop: hold both pulleys, disabled (the drives brake), once, and what
        makes that take effect with no cycle after it (the CiA 402 SYNC)."""
        frames = self._safe_frames(now, enable=False)
        for drive in self.drives:
            try:
                frames.extend(drive.final_frames())
            except Exception:
                log.exception("no final frames for %s", drive.name)
        self.writer.send_all(frames, now)

    # -- the cycle ---------------------------------------------------------------------------
    def cycle(self, now: float, dt: float, lateness_s: float = 0.0,
              compute_s: float = 0.0) -> CycleReport:
        """One read -> update -> write cycle at time `now` (s) with period `dt` (s)."""
        output: ControlOutput | None = None
        snapshot: DeviceSnapshot | None = None
        self._dt = dt
        try:
            self.reader.drain(now)
            snapshot = self._snapshot(now)  # read once: everything below uses this snapshot
            self._supervise(snapshot, now)
            output = self._control(snapshot, now, dt)
            frames = self._command_frames(output, now)
        except Exception:  # the cycle boundary: a fault changes state, not the process
            log.exception("cycle %d failed; going to FAULT", self.cycle_count)
            self.machine.fire(Event.FAULT, now, FaultReason.CONTROL_ERROR)
            frames = self._safe_frames(now)
        if not now < self._next_heartbeat_s:  # due at 10 Hz: most cycles skip the call
            frames.extend(self._heartbeat(now))
        self.writer.send_all(frames, now)
        tension_n, pulley_angle_rad = self._report_readings(snapshot)
        report = CycleReport(now, self.machine.state, self.machine.fault_reason, output,
                             tension_n, pulley_angle_rad)
        self._record(report, lateness_s, compute_s)
        self.last_report = report
        self.cycle_count += 1
        return report

    def _report_readings(self, snapshot: DeviceSnapshot | None) -> tuple[
            tuple[float | None, float | None], tuple[float | None, float | None]]:
        """(tensions, pulley angles) for the report; (None, None) each where a cycle that failed
        before its snapshot cannot read them either."""
        if snapshot is not None:
            return snapshot.tension_n, snapshot.pulley_angle_rad
        try:
            readings = [(cell.tension_n(), _position(drive))
                        for cell, drive in zip(self.load_cells, self.drives, strict=True)]
        except Exception:
            log.exception("no readings for the report of a failed cycle")
            return (None, None), (None, None)
        return (readings[0][0], readings[1][0]), (readings[0][1], readings[1][1])

    def _snapshot(self, now: float) -> DeviceSnapshot:
        # Once per cycle, so spelled out for the two drives and cells (no lists, no Health
        # objects: the cycle only decides on the health states).
        jog = self._jog(now)
        drive1, drive2 = self.drives
        cell1, cell2 = self.load_cells
        status1, status2 = drive1.status(), drive2.status()
        last_output = None if self.last_report is None else self.last_report.output
        return DeviceSnapshot(
            load_cell_health=(cell1.health_state(now), cell2.health_state(now)),
            drive_health=(drive1.health_state(now), drive2.health_state(now)),
            tension_n=(cell1.tension_n(), cell2.tension_n()),
            bus_off=self.reader.bus_off,
            jog_fresh=jog.fresh,
            jog_deadman=jog.deadman,
            overrun_streak=self.overrun_streak,
            drive_states=(None if status1 is None else status1.state,
                          None if status2 is None else status2.state),
            pulley_angle_rad=(None if status1 is None else status1.position_rad,
                              None if status2 is None else status2.position_rad),
            pulley_command_rad=self.controller.last_command_rad,
            desired_tension_n=None if last_output is None else last_output.desired_tension_n,
            jog_rate_rad_s=jog.tip_angle_rate_rad_s,
        )

    def _jog(self, now: float) -> JogReading:
        """The pendant's jog, or a remote session's while the pendant's deadman is not held
        (an e-stop request refuses remote jogging: `firmware_host.remote_jog`)."""
        jog = self.operator.jog(now)
        if self.remote_jog is None:
            return jog
        remote = self.remote_jog.jog(now, refuse=self.operator.estop_requested)
        return jog if remote is None or jog.deadman else remote

    def _supervise(self, snapshot: DeviceSnapshot, now: float) -> None:
        """Apply requests, e-stop and watchdogs, then the state's own progress condition."""
        operator = self.operator
        # Swapped: a request from another thread lands in this cycle or the next, never lost
        # (and with none pending, as in almost every cycle, no new list).
        pending: list[Event] = []
        if self._pending:
            pending, self._pending = self._pending, []
        operator.supervise_estop(now)
        command = operator.take_command()
        if command is not None:
            pending.append(_COMMAND_EVENTS[command])
        # An e-stop pressed in this cycle's drain outranks a RESET in the same drain.
        presses = operator.estop_presses
        pressed_now = presses != self._estop_presses_seen
        self._estop_presses_seen = presses
        for event in pending:
            if not (event is Event.RESET and pressed_now):
                self._apply_request(event, now)
        machine = self.machine
        if operator.estop_requested and machine.state is not State.ESTOP:
            machine.fire(Event.ESTOP, now)
        if machine.state in (State.FAULT, State.ESTOP):
            self._supervise_safe_action(snapshot)
        elif machine.state in _SUPERVISED_STATES:
            enabled_by_now = self.enables.enabled_longer_than(self.control.drive_enable_grace_s,
                                                              now)
            reason = self.watchdog.check(snapshot, machine.state in _TRACKING_STATES,
                                         enabled_by_now)  # tracking, drives_enabled
            if reason is FaultReason.NONE and self._tensions_mismatch(snapshot, now):
                reason = FaultReason.TENSION_MISMATCH
            if reason is FaultReason.NONE and self.torque_check is not None and \
                    self.torque_check.check(self.drives, snapshot.drive_states,
                                            snapshot.tension_n, now):
                reason = FaultReason.TORQUE_MISMATCH
            if reason is not FaultReason.NONE:
                machine.fire(Event.FAULT, now, reason)
                log.error("FAULT: %s", reason.name)
        state = machine.state
        if state is State.WAIT_DEVICES:
            self._wait_devices(snapshot, now)
        elif state is State.PRETENSION:
            self._check_pretension(snapshot, now)

    def _apply_request(self, event: Event, now: float) -> None:
        state = self.machine.state
        if event is Event.RESET and state in (State.FAULT, State.ESTOP):
            if self.operator.estop_asserted:
                # Releasing the e-stop is its own deliberate act (ISO 13850): a RESET cannot
                # stand in for it, and pretension would move the arm.
                self.resets_refused += 1
                log.warning("RESET refused: the e-stop of node %s is still pressed; release "
                            "it there first", self.operator.estop_pressed_by)
                return
            self.operator.clear_estop()
            self.operator.take_target()  # a target sent while faulted must not run afterwards
            self.watchdog.reset()
            self.controller.reset()
            self._safe_mode = None
            self.enables.end_fault()
            self.guard.restart()
            self.tension_check.reset()
            if self.torque_check is not None:
                self.torque_check.reset()
            for drive in self.drives:
                drive.request_fault_reset()
        elif event is Event.STOP and state is State.RUN:
            # Stand still where the target is: a goal or a jog rate must not resume on RUN.
            self.targets.reset(self.targets.target_rad)
        self.machine.fire(event, now)

    def _tensions_mismatch(self, snapshot: DeviceSnapshot, now: float) -> bool:
        """The load cells against the model's prediction from the pulleys (tracking only)."""
        last = self.last_report
        if self.machine.state not in _TRACKING_STATES or last is None or last.output is None:
            return False
        return self.tension_check.check(last.output, self.controller,
                                        snapshot.pulley_angle_rad, snapshot.tension_n, now)

    def _wait_devices(self, snapshot: DeviceSnapshot, now: float) -> None:
        if self.watchdog.devices_present(snapshot):
            self._pretension_ok_since = None
            self.enables.new_period()  # a new enable period starts with pretension
            self.machine.fire(Event.DEVICES_READY, now)
        elif self.machine.time_in_state(now) > self.control.device_wait_timeout_s:
            self.machine.fire(Event.FAULT, now, FaultReason.DEVICE_TIMEOUT)

    def _check_pretension(self, snapshot: DeviceSnapshot, now: float) -> None:
        tensions = snapshot.tension_n
        target = self.controller.pretension_n
        close = all(t is not None and abs(t - target) <= self.control.pretension_tolerance_n
                    for t in tensions)
        if not close:
            self._pretension_ok_since = None
        elif self._pretension_ok_since is None:
            self._pretension_ok_since = now
        elif now - self._pretension_ok_since >= self.control.pretension_settle_s:
            self.controller.take_zero()
            self.targets.reset(self.controller.reference_tip_angle_rad)
            self.machine.fire(Event.PRETENSIONED, now)
            if self.control.auto_run:  # once, here: a later STOP must keep the arm in READY
                self.machine.fire(Event.RUN, now)
            return
        if self.machine.time_in_state(now) > self.control.pretension_timeout_s:
            self.machine.fire(Event.FAULT, now, FaultReason.PRETENSION_TIMEOUT)

    def _control(self, snapshot: DeviceSnapshot, now: float,
                 dt: float) -> ControlOutput | None:
        state = self.machine.state
        if state in (State.STARTUP, State.WAIT_DEVICES):
            return None
        goal = self.operator.take_target()  # consumed every cycle, acted on only in RUN
        if state is State.RUN:
            if goal is not None:
                self.targets.set_goal(goal)
            self.targets.update(snapshot.jog_rate_rad_s, dt)
        if state is State.ESTOP:
            mode = Mode.HOLD  # the drives are disabled: nothing may move
        elif state is State.FAULT:
            mode = self._safe_mode or Mode.HOLD
        elif state is State.PRETENSION:
            mode = Mode.PRETENSION
        elif state is State.RUN and self.controller.experiment is not None:
            mode = Mode.EXPERIMENT
        else:
            mode = Mode.TRACK
        position1, position2 = snapshot.pulley_angle_rad
        if (position1 is None or position2 is None) and not self.controller.has_command:
            return None
        tension1, tension2 = snapshot.tension_n
        cell1, cell2 = snapshot.load_cell_health
        inputs = input_of(
            mode=mode,
            target_tip_angle_rad=self.targets.target_rad,
            tension_n=(tension1 or 0.0, tension2 or 0.0),
            tension_valid=(cell1 is HealthState.FRESH and cell2 is HealthState.FRESH
                           and tension1 is not None and tension2 is not None),
            pulley_angle_rad=(0.0 if position1 is None else position1,
                              0.0 if position2 is None else position2),
        )
        return self.controller.update(inputs, dt)

    def _command_frames(self, output: ControlOutput | None, now: float) -> list[can.Message]:
        if output is None:
            return self._safe_frames(now)
        enables = self.enables.decide(self.machine.state, self.controller.zeroed, now)
        frames: list[can.Message] = []
        guard, dt = self.guard, self._dt
        for index, drive in enumerate(self.drives):
            setpoint, enable = guard.bound(index, output.pulley_command_rad[index],
                                           enables[index], dt, now)
            frames.extend(drive.poll(now))
            frames.extend(drive.command_frames(setpoint, output.pulley_velocity_rad_s[index],
                                               enable, now))
        return frames

    def _safe_frames(self, now: float, enable: bool | None = None) -> list[can.Message]:
        """Hold each drive where it is (or was last commanded); enabled only where the state
        says so. Never raises: a drive whose frame cannot be built gets none this cycle (its
        own watchdog then stops it), counted in `safe_frame_errors`."""
        # Never raises: a drive whose state cannot be read is decided disabled.
        enables = (self.enables.decide(self.machine.state, self.controller.zeroed, now)
                   if enable is None else self.enables.uniform(enable, now))
        frames: list[can.Message] = []
        held = self.controller.last_command_rad
        for index, drive in enumerate(self.drives):
            try:
                position = held[index] if held is not None else _position(drive) or 0.0
                position, enable = self.guard.bound(index, position, enables[index],
                                                    self._dt, now)
                frames.extend(drive.poll(now))
                frames.extend(drive.command_frames(position, 0.0, enable, now))
            except Exception:  # the fallback of the cycle boundary must not raise itself
                self.safe_frame_errors += 1
                log.exception("no safe frame for %s", drive.name)
        return frames

    def _supervise_safe_action(self, snapshot: DeviceSnapshot) -> None:
        """Pick the safe action once per fault and keep it safe while it runs.

        Moving back to the pretension zero is only for faults that leave the drives and load
        cells healthy (a lost pendant, overruns): with a faulted or stuck drive, a broken wire
        or blind load cells, moving the other pulley would pull against what cannot move. The
        motion is interlocked: any device unhealthy or a tension above max_tension_n, and it
        becomes a hold for the rest of the fault.
        """
        state, reason = self.machine.state, self.machine.fault_reason
        # Both pulleys must be able to follow: a drive that dropped out (or is not held) turns
        # the move into a hold, or the other pulley alone would pull the arm off the zero.
        healthy = (snapshot.all_fresh
                   and all(t is not None and t <= self.control.max_tension_n
                           for t in snapshot.tension_n)
                   and all(s is DriveState.ENABLED for s in snapshot.drive_states))
        if self._safe_mode is None:
            returnable = (self.control.safe_action == "pretension" and state is State.FAULT
                          and reason in _RETURNABLE_FAULTS and self.controller.zeroed)
            self._safe_mode = Mode.RETURN_TO_ZERO if returnable and healthy else Mode.HOLD
        elif self._safe_mode is Mode.RETURN_TO_ZERO and not healthy:
            self._safe_mode = Mode.HOLD
            log.error("safe action interrupted: holding (devices or tensions out of bounds)")

    def _heartbeat(self, now: float) -> list[can.Message]:
        if now < self._next_heartbeat_s:
            return []
        period = 1.0 / self.control.heartbeat_rate_hz
        # On a fixed grid (no drift from the loop's phase); after a long gap, restart it.
        self._next_heartbeat_s = max(self._next_heartbeat_s + period, now)
        beat = Heartbeat(int(self.machine.state), int(self.machine.fault_reason),
                         self.cycle_count & 0xFFFFFFFF)
        return [encode_heartbeat(self.ids.heartbeat, beat)]

    def _record(self, report: CycleReport, lateness_s: float, compute_s: float) -> None:
        if self.telemetry is not None:
            truth = self.truth_tip_angle() if self.truth_tip_angle is not None else math.nan
            self.telemetry.record(telemetry_record(report, lateness_s, compute_s, truth,
                                                   self.missed_deadlines))


def _position(drive: MotorDrive) -> float | None:
    status = drive.status()
    return None if status is None else status.position_rad


def _check_freshness_windows(bus_config: BusConfig, control: ControlConfig) -> None:
    """A freshness window shorter than two loop periods would call every device stale."""
    minimum = 2.0 / control.loop_rate_hz
    for key in ("drive_stale_after_s", "tension_stale_after_s"):
        value = getattr(bus_config.timing, key)
        if value < minimum:
            raise ConfigError("bus config", f"timing.{key}", value,
                              f"must be at least two loop periods ({minimum:g} s at "
                              f"loop_rate_hz = {control.loop_rate_hz:g})")
