"""The executive's state machine: states, events, fault reasons, and two tables.

`State` is `drivers.wirearm_codec.HeartbeatState` (the heartbeat's state byte), re-exported here.

Only `TRANSITIONS` decides what follows what (canopen's p402 TRANSITIONTABLE style). FAULT and
ESTOP are left only by an explicit RESET; every other state goes to FAULT on any fault and to
ESTOP on an e-stop. `STATE_POLICY` says what each state does (the control law's mode, which
watchdogs run, whether the drives are enabled): a new state or a changed behaviour is one row
there, not a tuple of states in each module that asks.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from controller.control_types import Mode

# The executive's states are the heartbeat's state byte: one enum, defined with the frame.
from drivers.wirearm_codec import HeartbeatState as State

__all__ = ["STATE_POLICY", "TRANSITIONS", "Event", "FaultReason", "SafeAction", "State",
           "StateMachine", "StatePolicy", "Transition"]


class Event(enum.Enum):
    START = "start"
    DEVICES_READY = "devices_ready"
    PRETENSIONED = "pretensioned"
    RUN = "run"
    STOP = "stop"
    FAULT = "fault"
    ESTOP = "estop"
    RESET = "reset"


class FaultReason(enum.IntEnum):
    """Why the executive is in FAULT; the value is the heartbeat's fault code."""

    NONE = 0
    LOADCELL_STALE = 1
    DRIVE_STALE = 2
    DRIVE_FAULT = 3
    OVER_TENSION = 4
    JOG_LOST = 5
    OVERRUN_STREAK = 6
    LOADCELL_FAULT = 7
    SLACK_WIRE = 8
    BUS_OFF = 9
    DEVICE_TIMEOUT = 10
    PRETENSION_TIMEOUT = 11
    CONTROL_ERROR = 12
    ESTOP = 13
    FOLLOWING_ERROR = 14
    TENSION_TRACKING = 15
    TENSION_MISMATCH = 16  # a load cell far from the tension its pulley reel-in predicts
    TORQUE_MISMATCH = 17  # a load cell far from the tension its drive's torque gives


_ACTIVE = (State.WAIT_DEVICES, State.PRETENSION, State.READY, State.RUN)

TRANSITIONS: dict[tuple[State, Event], State] = {
    (State.STARTUP, Event.START): State.WAIT_DEVICES,
    (State.WAIT_DEVICES, Event.DEVICES_READY): State.PRETENSION,
    (State.PRETENSION, Event.PRETENSIONED): State.READY,
    (State.READY, Event.RUN): State.RUN,
    (State.RUN, Event.STOP): State.READY,
    (State.FAULT, Event.RESET): State.WAIT_DEVICES,
    (State.ESTOP, Event.RESET): State.WAIT_DEVICES,
    (State.FAULT, Event.ESTOP): State.ESTOP,
    (State.STARTUP, Event.ESTOP): State.ESTOP,
    (State.STARTUP, Event.FAULT): State.FAULT,
    **{(state, Event.FAULT): State.FAULT for state in _ACTIVE},
    **{(state, Event.ESTOP): State.ESTOP for state in _ACTIVE},
}


class SafeAction(enum.Enum):
    """What FAULT does with a taken zero (control.yaml `safe_action`)."""

    HOLD = "hold"              # stay where the fault found the pulleys
    PRETENSION = "pretension"  # move back to the pretension zero (returnable faults only)


@dataclass(frozen=True, slots=True)
class StatePolicy:
    """What the executive does in one state.

    `mode`: the control law's mode; None runs no control law (the drives get hold frames).
    FAULT's is where its safe action starts (`SafeAction`), RUN's becomes EXPERIMENT when an
    experiment program is loaded. `supervised`: the watchdogs run. `tracking`: the tip is
    tracked, so slack wires, lost tension tracking and load cells that disagree with the model
    are faults. `drives_enabled`: both drives are commanded enabled. `holds_zero`: the drives
    that stayed ENABLED since the state began stay enabled to hold a taken zero (FAULT).
    `safe`: a safe action is supervised (its mode kept, or turned into a hold). `may_return`:
    the safe action may move back to the zero. `follows_targets`: operator goals and jog rates
    move the target. `runs_experiment`: a loaded experiment program runs instead of tracking.
    """

    mode: Mode | None
    supervised: bool = False
    tracking: bool = False
    drives_enabled: bool = False
    holds_zero: bool = False
    safe: bool = False
    may_return: bool = False
    follows_targets: bool = False
    runs_experiment: bool = False


STATE_POLICY: dict[State, StatePolicy] = {
    State.STARTUP: StatePolicy(mode=None),
    State.WAIT_DEVICES: StatePolicy(mode=None),
    State.PRETENSION: StatePolicy(mode=Mode.PRETENSION, supervised=True, drives_enabled=True),
    State.READY: StatePolicy(mode=Mode.TRACK, supervised=True, tracking=True,
                             drives_enabled=True),
    State.RUN: StatePolicy(mode=Mode.TRACK, supervised=True, tracking=True,
                           drives_enabled=True, follows_targets=True, runs_experiment=True),
    State.FAULT: StatePolicy(mode=Mode.HOLD, holds_zero=True, safe=True, may_return=True),
    # The drives are disabled (their brakes hold): nothing may move.
    State.ESTOP: StatePolicy(mode=Mode.HOLD, safe=True),
}


@dataclass
class Transition:
    """One taken transition, for the log."""

    time_s: float
    source: State
    event: Event
    target: State
    reason: FaultReason


@dataclass
class StateMachine:
    """Current state, the latched fault reason, and the history of transitions."""

    state: State = State.STARTUP
    fault_reason: FaultReason = FaultReason.NONE
    entered_s: float = 0.0
    history: list[Transition] = field(default_factory=list)

    def fire(self, event: Event, now: float,
             reason: FaultReason = FaultReason.NONE) -> bool:
        """Take the transition for `event` if the table has one; True if the state changed.

        The first fault's reason is kept until RESET: a second fault in FAULT is no
        transition, and an e-stop pressed in FAULT changes the state but not the reason, so
        the reason an operator sees is the one that stopped the arm.
        """
        target = TRANSITIONS.get((self.state, event))
        if target is None:
            return False
        if event is Event.FAULT:
            self.fault_reason = reason
        elif event is Event.ESTOP and self.state is not State.FAULT:
            self.fault_reason = FaultReason.ESTOP
        elif event is Event.RESET:
            self.fault_reason = FaultReason.NONE
        self.history.append(Transition(now, self.state, event, target, self.fault_reason))
        self.state = target
        self.entered_s = now
        return True

    def time_in_state(self, now: float) -> float:
        return now - self.entered_s
