"""The supervisor: turns one cycle's inputs into the state and the control law's mode.

In order: the operator's requests (RUN, STOP, RESET), the e-stop, then either the safe action
(FAULT, ESTOP) or the watchdogs and the tension cross-check (the supervised states), then the
state's own progress condition (devices present, pretension settled). What each state does is
its `STATE_POLICY` row; the supervisor only decides which row applies and FAULT's safe action.
The executive reads the devices, asks the supervisor, runs the control law in the mode it
returns and writes the frames (ros2_control's read -> update -> write).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from controller.control_config import ControlConfig
from controller.control_law import ControlOutput, Mode, TensionController
from controller.teleop import TargetGenerator
from drivers.drives.base import DriveState
from firmware_host.core.cycle_inputs import CycleInputs, DeviceSnapshot
from firmware_host.core.drive_enable import DriveEnables
from firmware_host.core.state_machine import (
    STATE_POLICY,
    Event,
    FaultReason,
    SafeAction,
    State,
    StateMachine,
)
from firmware_host.core.tension_check import TensionCrossCheck
from firmware_host.core.torque_check import TorqueCrossCheck
from firmware_host.core.watchdog import Watchdog

log = logging.getLogger("firmware_host.executive")

__all__ = ["RETURNABLE_FAULTS", "Supervisor"]

# Faults after which the drives and load cells are known good, so moving back to the pretension
# zero is safe; every other fault holds.
RETURNABLE_FAULTS = frozenset({FaultReason.JOG_LOST, FaultReason.OVERRUN_STREAK})


class Supervisor:
    """The state machine, the watchdogs and the safe action, fed one cycle's inputs.

    `on_reset` runs on an accepted RESET, after the supervisor's own reset: the executive
    clears what belongs to its devices (the latched e-stop, the command guard, the drives'
    fault reset requests). `on_reset_refused` runs on a RESET refused because an e-stop is
    still pressed (the executive names the node in its log).
    """

    def __init__(self, control: ControlConfig, controller: TensionController,
                 targets: TargetGenerator, enables: DriveEnables,
                 tension_check: TensionCrossCheck, torque_check: TorqueCrossCheck | None,
                 on_reset: Callable[[], None],
                 on_reset_refused: Callable[[], None]) -> None:
        self.control = control
        self.controller = controller
        self.targets = targets
        self.enables = enables
        self.tension_check = tension_check
        self.torque_check = torque_check  # None: no drive reports a torque
        self.watchdog = Watchdog(control)
        self.machine = StateMachine()
        self.safe_action = SafeAction(control.safe_action)
        self.resets_refused = 0  # RESETs while an e-stop was still pressed
        self._on_reset = on_reset
        self._on_reset_refused = on_reset_refused
        self._pretension_ok_since: float | None = None
        self._safe_mode: Mode | None = None  # chosen when a fault or e-stop begins

    def supervise(self, inputs: CycleInputs, last_output: ControlOutput | None,
                  now: float) -> Mode | None:
        """Apply the cycle's requests, e-stop, watchdogs and progress; return the mode the
        control law runs in this cycle (None: no control law, hold frames go out)."""
        devices = inputs.devices
        estop_requested = inputs.estop_requested
        for event in inputs.requests:
            # An e-stop pressed in this cycle's drain outranks a RESET in the same drain.
            if not (event is Event.RESET and inputs.estop_pressed_now) \
                    and self._apply_request(event, inputs, now):
                estop_requested = False  # an accepted RESET cleared the latch
        machine = self.machine
        if estop_requested and machine.state is not State.ESTOP:
            machine.fire(Event.ESTOP, now)
        policy = STATE_POLICY[machine.state]
        if policy.safe:
            self._supervise_safe_action(devices)
        elif policy.supervised:
            self._watch(inputs, last_output, policy.tracking, now)
        state = machine.state
        if state is State.WAIT_DEVICES:
            self._wait_devices(devices, now)
        elif state is State.PRETENSION:
            self._check_pretension(devices, now)
        return self._mode()

    def _watch(self, inputs: CycleInputs, last_output: ControlOutput | None, tracking: bool,
               now: float) -> None:
        """The watchdogs, then the load cells against the model (tracking only)."""
        devices, controller = inputs.devices, self.controller
        enabled_by_now = self.enables.enabled_longer_than(self.control.drive_enable_grace_s, now)
        desired = None if last_output is None else last_output.desired_tension_n
        reason = self.watchdog.check(devices, tracking, enabled_by_now,
                                     overrun_streak=inputs.overrun_streak,
                                     commanded_rad=controller.last_command_rad,
                                     desired_tension_n=desired)
        if (reason is FaultReason.NONE and tracking and last_output is not None
                and self.tension_check.check(last_output, controller, devices.pulley_angle_rad,
                                             devices.tension_n, now)):
            reason = FaultReason.TENSION_MISMATCH
        torque_check = self.torque_check
        if (reason is FaultReason.NONE and torque_check is not None
                and torque_check.check(devices.pulley_torque_nm, devices.drive_states,
                                       devices.tension_n, now)):
            reason = FaultReason.TORQUE_MISMATCH
        if reason is not FaultReason.NONE:
            self.machine.fire(Event.FAULT, now, reason)
            log.error("FAULT: %s", reason.name)

    def _mode(self) -> Mode | None:
        state = self.machine.state
        policy = STATE_POLICY[state]
        if policy.may_return and self._safe_mode is not None:
            return self._safe_mode
        if policy.runs_experiment and self.controller.experiment is not None:
            return Mode.EXPERIMENT
        return policy.mode

    def _apply_request(self, event: Event, inputs: CycleInputs, now: float) -> bool:
        """Take one request; True if it was an accepted RESET out of FAULT or ESTOP."""
        state = self.machine.state
        reset = False
        if event is Event.RESET and state in (State.FAULT, State.ESTOP):
            if inputs.estop_asserted:
                # Releasing the e-stop is its own deliberate act (ISO 13850): a RESET cannot
                # stand in for it, and pretension would move the arm.
                self.resets_refused += 1
                self._on_reset_refused()
                return False
            self.watchdog.reset()
            self.controller.reset()
            self._safe_mode = None
            self.enables.end_fault()
            self.tension_check.reset()
            if self.torque_check is not None:
                self.torque_check.reset()
            self._on_reset()
            reset = True
        elif event is Event.STOP and state is State.RUN:
            # Stand still where the target is: a goal or a jog rate must not resume on RUN.
            self.targets.reset(self.targets.target_rad)
        self.machine.fire(event, now)
        return reset

    def _wait_devices(self, devices: DeviceSnapshot, now: float) -> None:
        if self.watchdog.devices_present(devices):
            self._pretension_ok_since = None
            self.enables.new_period()  # a new enable period starts with pretension
            self.machine.fire(Event.DEVICES_READY, now)
        elif self.machine.time_in_state(now) > self.control.device_wait_timeout_s:
            self.machine.fire(Event.FAULT, now, FaultReason.DEVICE_TIMEOUT)

    def _check_pretension(self, devices: DeviceSnapshot, now: float) -> None:
        tensions = devices.tension_n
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

    def _supervise_safe_action(self, devices: DeviceSnapshot) -> None:
        """Pick the safe action once per fault and keep it safe while it runs.

        Moving back to the pretension zero is only for faults that leave the drives and load
        cells healthy (a lost pendant, overruns): with a faulted or stuck drive, a broken wire
        or blind load cells, moving the other pulley would pull against what cannot move. The
        motion is interlocked: any device unhealthy or a tension above max_tension_n, and it
        becomes a hold for the rest of the fault.
        """
        machine = self.machine
        # Both pulleys must be able to follow: a drive that dropped out (or is not held) turns
        # the move into a hold, or the other pulley alone would pull the arm off the zero.
        healthy = (devices.all_fresh
                   and all(t is not None and t <= self.control.max_tension_n
                           for t in devices.tension_n)
                   and all(s is DriveState.ENABLED for s in devices.drive_states))
        if self._safe_mode is None:
            returnable = (self.safe_action is SafeAction.PRETENSION
                          and STATE_POLICY[machine.state].may_return
                          and machine.fault_reason in RETURNABLE_FAULTS
                          and self.controller.zeroed)
            self._safe_mode = Mode.RETURN_TO_ZERO if returnable and healthy else Mode.HOLD
        elif self._safe_mode is Mode.RETURN_TO_ZERO and not healthy:
            self._safe_mode = Mode.HOLD
            log.error("safe action interrupted: holding (devices or tensions out of bounds)")
