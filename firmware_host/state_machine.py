"""The executive's state machine: states, events, fault reasons and one transition table.

`State` is `drivers.wirearm_codec.HeartbeatState` (the heartbeat's state byte), re-exported here.

Only the table decides what follows what (canopen's p402 TRANSITIONTABLE style). FAULT and
ESTOP are left only by an explicit RESET; every other state goes to FAULT on any fault and to
ESTOP on an e-stop.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

# The executive's states are the heartbeat's state byte: one enum, defined with the frame.
from drivers.wirearm_codec import HeartbeatState as State

__all__ = ["TRANSITIONS", "Event", "FaultReason", "State", "StateMachine", "Transition"]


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
