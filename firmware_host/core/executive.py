"""The executive: read -> supervise -> update -> write, once per cycle.

One `cycle(now, dt)` is: the read phase (drain the bus into the devices, then one
`CycleInputs`: device snapshot, operator requests, loop timing), the supervisor (requests,
e-stop, watchdogs and progress into the state and the control law's mode, `STATE_POLICY`),
the pure control law in that mode, and every command frame of the cycle sent together. Any
exception inside a cycle is caught at the cycle boundary: the executive goes to FAULT
(CONTROL_ERROR), commands the safe action and keeps running and logging (a fault changes
state, not the process). The devices enter through the constructor like the bus: a new
sensor is one more device the read phase drains and snapshots.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence

import can

from controller.config import ArmConfig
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
from drivers.health import HealthState, RejectReason
from drivers.jog import JogReading
from drivers.wirearm_codec import ControllerCommandKind, Heartbeat, encode_heartbeat
from firmware_host.core.command_guard import CommandGuard
from firmware_host.core.cycle_inputs import NO_EVENTS, CycleInputs, DeviceSnapshot, JogSource
from firmware_host.core.cycle_report import CycleReport, telemetry_record
from firmware_host.core.drive_enable import DriveEnables
from firmware_host.core.state_machine import STATE_POLICY, Event, FaultReason, StateMachine
from firmware_host.core.supervisor import Supervisor
from firmware_host.core.telemetry import TelemetrySink
from firmware_host.core.tension_check import TensionBound, TensionCrossCheck
from firmware_host.core.torque_check import TorqueCrossCheck
from firmware_host.core.watchdog import check_freshness_windows

log = logging.getLogger("firmware_host.executive")

__all__ = ["CycleReport", "Executive"]

_COMMAND_EVENTS = {
    ControllerCommandKind.RESET: Event.RESET,
    ControllerCommandKind.RUN: Event.RUN,
    ControllerCommandKind.STOP: Event.STOP,
}


class Executive:
    """Owns the devices, the control law, the target generator and the supervisor.

    `drives`, `load_cells` and `operator` default to the ones `bus_config` describes; a test,
    a new back-end or a new sensor passes its own (each is drained by the read phase).
    """

    def __init__(self, bus: can.BusABC, arm: ArmConfig, control: ControlConfig,
                 bus_config: BusConfig, *, telemetry: TelemetrySink | None = None,
                 drives: Sequence[MotorDrive] | None = None,
                 load_cells: Sequence[LoadCell] | None = None,
                 operator: OperatorInput | None = None,
                 experiment: ExperimentProgram | None = None,
                 remote_jog: JogSource | None = None) -> None:
        if remote_jog is not None and bus_config.auth.enabled:
            # Its messages come over a WebSocket with no tag: taking them would bypass the
            # authenticated operator frames (docs/safety.md).
            raise ValueError("a remote jog source with auth.enabled: its messages are not "
                             "authenticated, so remote jog is refused while auth is on")
        self.bus = bus
        self.control = control
        self.ids = FrameIds(bus_config)
        self.drives = list(drives) if drives is not None else make_drives(bus_config)
        self.load_cells = (list(load_cells) if load_cells is not None
                           else [LoadCell.from_config(bus_config, index) for index in range(2)])
        # One per wire: the cycle reads and commands exactly two.
        for what, devices in (("drives", self.drives), ("load cells", self.load_cells)):
            if len(devices) != 2:
                raise ValueError(f"the executive needs 2 {what}, got {len(devices)}")
        self.operator = operator if operator is not None else OperatorInput.from_config(
            bus_config)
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
        self.enables = DriveEnables(self.drives)
        self.guard = CommandGuard(self.drives, control)
        self.supervisor = Supervisor(
            control, self.controller, self.targets, self.enables,
            TensionCrossCheck(self.controller.compliance_m_per_n, arm.pulley_radius_m,
                              TensionBound.from_config(control, self.controller.pretension_n)),
            TorqueCrossCheck.for_bus(bus_config, arm.pulley_radius_m),
            on_reset=self._reset_devices, on_reset_refused=self._log_reset_refused)
        self.telemetry = telemetry
        self.cycle_count = 0
        self.last_report: CycleReport | None = None
        self.last_inputs: CycleInputs | None = None
        self._next_heartbeat_s = -math.inf
        self._pending: list[Event] = []
        self._estop_presses_seen = 0
        self._dt = control.period_s  # this cycle's period, for the guard's rate bound
        self.safe_frame_errors = 0
        check_freshness_windows(bus_config, control)

    @property
    def machine(self) -> StateMachine:
        return self.supervisor.machine

    @property
    def tension_check(self) -> TensionCrossCheck:
        return self.supervisor.tension_check

    @property
    def resets_refused(self) -> int:
        """RESETs refused while an e-stop was still pressed."""
        return self.supervisor.resets_refused

    @property
    def overrun_streak(self) -> int:
        """The overrun streak the last cycle was given (`cycle`)."""
        return 0 if self.last_inputs is None else self.last_inputs.overrun_streak

    @property
    def missed_deadlines(self) -> int:
        """The missed deadlines the last cycle was given (`cycle`)."""
        return 0 if self.last_inputs is None else self.last_inputs.missed_deadlines

    def rejections(self, now: float) -> dict[str, dict[str, int]]:
        """Frames not used (or not sent), by source and reason: `bus.rx` (unknown IDs, error
        and remote frames), each device (bad CRC, wrong DLC, counter, range), `bus.tx` (send
        errors); the `rejections` of `wirearm run --json`."""
        sources: dict[str, Mapping[RejectReason, int]] = {
            "bus.rx": self.reader.rejections.counts(),
            **{drive.name: drive.health(now).rejected for drive in self.drives},
            **{cell.name: cell.health(now).rejected for cell in self.load_cells},
            "operator": self.operator.health(now).rejected,
            "bus.tx": self.writer.rejections.counts(),
        }
        return {source: {reason.value: count for reason, count in counts.items()}
                for source, counts in sources.items()}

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
        frames = self._safe_frames(now, None, enable=False)
        for drive in self.drives:
            try:
                frames.extend(drive.final_frames())
            except Exception:
                log.exception("no final frames for %s", drive.name)
        self.writer.send_all(frames, now)

    # -- the cycle ---------------------------------------------------------------------------
    def cycle(self, now: float, dt: float, lateness_s: float = 0.0, compute_s: float = 0.0, *,
              overrun_streak: int = 0, missed_deadlines: int = 0) -> CycleReport:
        """One read -> update -> write cycle at time `now` (s) with period `dt` (s).

        The loop's timing comes in as arguments (`firmware_host.core.realtime_loop.run_loop`): this
        cycle's lateness, the previous cycle's compute time, the overrun streak so far (the
        watchdog faults on a long one) and the missed deadlines (telemetry)."""
        output: ControlOutput | None = None
        inputs: CycleInputs | None = None
        self._dt = dt
        try:
            inputs = self.read(now, lateness_s, compute_s, overrun_streak, missed_deadlines)
            last = self.last_report
            mode = self.supervisor.supervise(inputs, None if last is None else last.output, now)
            output = self._update(inputs, mode, dt)
            frames = self._command_frames(output, inputs.devices, now)
        except Exception:  # the cycle boundary: a fault changes state, not the process
            log.exception("cycle %d failed; going to FAULT", self.cycle_count)
            self.machine.fire(Event.FAULT, now, FaultReason.CONTROL_ERROR)
            frames = self._safe_frames(now, None if inputs is None else inputs.devices)
        if not now < self._next_heartbeat_s:  # due at 10 Hz: most cycles skip the call
            frames.extend(self._heartbeat(now))
        self.writer.send_all(frames, now)
        snapshot = None if inputs is None else inputs.devices
        tension_n, pulley_angle_rad = self._report_readings(snapshot)
        machine = self.supervisor.machine  # `self.machine` without the property call
        report = CycleReport(now, machine.state, machine.fault_reason, output,
                             tension_n, pulley_angle_rad)
        self._record(report, lateness_s, compute_s, missed_deadlines)
        self.last_report = report
        self.cycle_count += 1
        return report

    # -- read ----------------------------------------------------------------------------------
    def read(self, now: float, lateness_s: float = 0.0, compute_s: float = 0.0,
             overrun_streak: int = 0, missed_deadlines: int = 0) -> CycleInputs:
        """The read phase: drain the bus into the devices, then gather this cycle's inputs
        once (everything later in the cycle uses these)."""
        self.reader.drain(now)
        devices = self._snapshot(now)
        operator = self.operator
        # Swapped: a request from another thread lands in this cycle or the next, never lost
        # (and with none pending, as in almost every cycle, no new list).
        requests = NO_EVENTS
        if self._pending:
            pending, self._pending = self._pending, []
            requests = tuple(pending)
        operator.supervise_estop(now)
        command = operator.take_command()
        if command is not None:
            requests = (*requests, _COMMAND_EVENTS[command])
        presses = operator.estop_presses
        pressed_now = presses != self._estop_presses_seen
        self._estop_presses_seen = presses
        inputs = CycleInputs(devices, requests, pressed_now, operator.estop_requested,
                             operator.estop_asserted, operator.take_target(),
                             overrun_streak, missed_deadlines, lateness_s, compute_s)
        self.last_inputs = inputs
        return inputs

    def _snapshot(self, now: float) -> DeviceSnapshot:
        # Once per cycle, so spelled out for the two drives and cells (no lists, no Health
        # objects: the cycle only decides on the health states).
        jog = self._jog(now)
        drive1, drive2 = self.drives
        cell1, cell2 = self.load_cells
        status1, status2 = drive1.status(), drive2.status()
        return DeviceSnapshot(
            load_cell_health=(cell1.health_state(now), cell2.health_state(now)),
            drive_health=(drive1.health_state(now), drive2.health_state(now)),
            tension_n=(cell1.tension_n(), cell2.tension_n()),
            bus_off=self.reader.bus_off,
            jog_fresh=jog.fresh,
            jog_deadman=jog.deadman,
            drive_states=(None if status1 is None else status1.state,
                          None if status2 is None else status2.state),
            pulley_angle_rad=(None if status1 is None else status1.position_rad,
                              None if status2 is None else status2.position_rad),
            jog_rate_rad_s=jog.tip_angle_rate_rad_s,
            # asked only where a drive reports a torque (the torque cross-check reads it)
            pulley_torque_nm=((drive1.pulley_torque_nm(now), drive2.pulley_torque_nm(now))
                              if self.supervisor.torque_check is not None else (None, None)),
        )

    def _jog(self, now: float) -> JogReading:
        """The pendant's jog, or a remote session's while the pendant's deadman is not held
        (an e-stop request refuses remote jogging: `JogSource`)."""
        jog = self.operator.jog(now)
        if self.remote_jog is None:
            return jog
        remote = self.remote_jog.jog(now, refuse=self.operator.estop_requested)
        return jog if remote is None or jog.deadman else remote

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

    # -- the supervisor's hooks ----------------------------------------------------------------
    def _reset_devices(self) -> None:
        """An accepted RESET: what belongs to the devices starts afresh."""
        self.operator.clear_estop()
        self.guard.restart()
        for drive in self.drives:
            drive.request_fault_reset()

    def _log_reset_refused(self) -> None:
        log.warning("RESET refused: the e-stop of node %s is still pressed; release it there "
                    "first", self.operator.estop_pressed_by)

    # -- update ----------------------------------------------------------------------------------
    def _update(self, inputs: CycleInputs, mode: Mode | None, dt: float) -> ControlOutput | None:
        """The control law in the supervisor's mode, on this cycle's readings."""
        if mode is None:
            return None
        devices = inputs.devices
        if STATE_POLICY[self.supervisor.machine.state].follows_targets:
            if inputs.goal_rad is not None:
                self.targets.set_goal(inputs.goal_rad)
            self.targets.update(devices.jog_rate_rad_s, dt)
        position1, position2 = devices.pulley_angle_rad
        if (position1 is None or position2 is None) and not self.controller.has_command:
            return None
        tension1, tension2 = devices.tension_n
        cell1, cell2 = devices.load_cell_health
        control_input = input_of(
            mode=mode,
            target_tip_angle_rad=self.targets.target_rad,
            tension_n=(tension1 or 0.0, tension2 or 0.0),
            tension_valid=(cell1 is HealthState.FRESH and cell2 is HealthState.FRESH
                           and tension1 is not None and tension2 is not None),
            pulley_angle_rad=(0.0 if position1 is None else position1,
                              0.0 if position2 is None else position2),
        )
        return self.controller.update(control_input, dt)

    # -- write -----------------------------------------------------------------------------------
    def _command_frames(self, output: ControlOutput | None, devices: DeviceSnapshot,
                        now: float) -> list[can.Message]:
        if output is None:
            return self._safe_frames(now, devices)
        enables = self.enables.decide(STATE_POLICY[self.supervisor.machine.state],
                                      self.controller.zeroed, devices, now)
        frames: list[can.Message] = []
        guard, dt = self.guard, self._dt
        for index, drive in enumerate(self.drives):
            setpoint, enable = guard.bound(index, output.pulley_command_rad[index],
                                           enables[index], dt, now, devices)
            frames.extend(drive.command_frames(setpoint, output.pulley_velocity_rad_s[index],
                                               enable, now))
        return frames

    def _safe_frames(self, now: float, devices: DeviceSnapshot | None,
                     enable: bool | None = None) -> list[can.Message]:
        """Hold each drive where it is (or was last commanded); enabled only where the state
        says so. Never raises: a drive whose frame cannot be built gets none this cycle (its
        own watchdog then stops it), counted in `safe_frame_errors`. `devices`: this cycle's
        snapshot, or None where the cycle failed before it (the drives are asked then)."""
        # Never raises: a drive whose state cannot be read is decided disabled.
        enables = (self.enables.decide(STATE_POLICY[self.machine.state],
                                       self.controller.zeroed, devices, now)
                   if enable is None else self.enables.uniform(enable, now))
        frames: list[can.Message] = []
        held = self.controller.last_command_rad
        for index, drive in enumerate(self.drives):
            try:
                if held is not None:
                    position = held[index]
                else:
                    measured = (devices.pulley_angle_rad[index] if devices is not None
                                else _position(drive))
                    position = measured or 0.0
                position, enable = self.guard.bound(index, position, enables[index],
                                                    self._dt, now, devices)
                frames.extend(drive.command_frames(position, 0.0, enable, now))
            except Exception:  # the fallback of the cycle boundary must not raise itself
                self.safe_frame_errors += 1
                log.exception("no safe frame for %s", drive.name)
        return frames

    def _record(self, report: CycleReport, lateness_s: float, compute_s: float,
                missed_deadlines: int) -> None:
        # No truth here: a run with a simulated plant joins it
        # (`firmware_host.apps.truth_telemetry`).
        if self.telemetry is not None:
            self.telemetry.record(telemetry_record(report, lateness_s, compute_s, math.nan,
                                                   missed_deadlines))

    def _heartbeat(self, now: float) -> list[can.Message]:
        if now < self._next_heartbeat_s:
            return []
        period = 1.0 / self.control.heartbeat_rate_hz
        # On a fixed grid (no drift from the loop's phase); after a long gap, restart it.
        self._next_heartbeat_s = max(self._next_heartbeat_s + period, now)
        beat = Heartbeat(int(self.machine.state), int(self.machine.fault_reason),
                         self.cycle_count & 0xFFFFFFFF)
        return [encode_heartbeat(self.ids.heartbeat, beat)]


def _position(drive: MotorDrive) -> float | None:
    status = drive.status()
    return None if status is None else status.position_rad
