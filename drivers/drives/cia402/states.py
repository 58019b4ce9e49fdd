"""The CiA 402 power state machine as tables: statusword -> state, and controlword per edge.

Two sides share the tables: the drive back-end (`controlword_toward`: which controlword moves
the drive one edge toward a goal, given the state its last statusword showed) and the simulated
drive (`drive_transition`: the device's reaction to a controlword). The layout follows
canopen's `profiles/p402.py` (TRANSITIONTABLE, NEXTSTATE2ENABLE) with Enum states.

    NOT_READY_TO_SWITCH_ON --(auto)--> SWITCH_ON_DISABLED --shutdown--> READY_TO_SWITCH_ON
    --switch on--> SWITCHED_ON --enable operation--> OPERATION_ENABLED
    OPERATION_ENABLED --quick stop--> QUICK_STOP_ACTIVE --disable voltage--> SWITCH_ON_DISABLED
    any --fault--> FAULT_REACTION_ACTIVE --(auto)--> FAULT --fault reset (bit 7 edge)-->
    SWITCH_ON_DISABLED
"""

from __future__ import annotations

import enum


class State402(enum.Enum):
    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


class Goal(enum.Enum):
    """Where the back-end wants the drive: tracking, powered but idle, or quick-stopped."""

    ENABLED = "enabled"
    DISABLED = "disabled"
    QUICK_STOP = "quick stop"


class Command402(enum.Enum):
    """The device commands a controlword encodes (CiA 402 Table 'device control commands')."""

    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"  # also "disable operation" (same bits)
    ENABLE_OPERATION = "enable operation"
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    FAULT_RESET = "fault reset"


# Controlword values (bits 0-3: switch on, enable voltage, quick stop (active low), enable
# operation; bit 7: fault reset on its rising edge).
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_DISABLE_OPERATION = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080
CW_PP_NEW_SETPOINT = 0x0010  # profile position: bit 4, new set-point (rising edge)
CW_PP_CHANGE_IMMEDIATELY = 0x0020  # profile position: bit 5, do not finish the previous one

SW_STATE_MASK = 0x006F
SW_VOLTAGE_ENABLED = 0x0010
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_PP_SETPOINT_ACK = 0x1000

# (mask, value, state), checked in order: CiA 402 statusword state coding.
STATUSWORD_STATES: tuple[tuple[int, int, State402], ...] = (
    (0x4F, 0x00, State402.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State402.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State402.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State402.SWITCHED_ON),
    (0x6F, 0x27, State402.OPERATION_ENABLED),
    (0x6F, 0x07, State402.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State402.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State402.FAULT),
)
STATE_STATUSWORD: dict[State402, int] = {state: value for _, value, state in STATUSWORD_STATES}

# The controlword that takes each edge (drive side: CiA 402 transitions 2-12, 15, 16).
TRANSITIONS: dict[tuple[State402, State402], int] = {
    (State402.SWITCH_ON_DISABLED, State402.READY_TO_SWITCH_ON): CW_SHUTDOWN,  # 2
    (State402.READY_TO_SWITCH_ON, State402.SWITCHED_ON): CW_SWITCH_ON,  # 3
    (State402.SWITCHED_ON, State402.OPERATION_ENABLED): CW_ENABLE_OPERATION,  # 4
    (State402.OPERATION_ENABLED, State402.SWITCHED_ON): CW_DISABLE_OPERATION,  # 5
    (State402.SWITCHED_ON, State402.READY_TO_SWITCH_ON): CW_SHUTDOWN,  # 6
    (State402.READY_TO_SWITCH_ON, State402.SWITCH_ON_DISABLED): CW_DISABLE_VOLTAGE,  # 7
    (State402.OPERATION_ENABLED, State402.READY_TO_SWITCH_ON): CW_SHUTDOWN,  # 8
    (State402.OPERATION_ENABLED, State402.SWITCH_ON_DISABLED): CW_DISABLE_VOLTAGE,  # 9
    (State402.SWITCHED_ON, State402.SWITCH_ON_DISABLED): CW_DISABLE_VOLTAGE,  # 10
    (State402.OPERATION_ENABLED, State402.QUICK_STOP_ACTIVE): CW_QUICK_STOP,  # 11
    (State402.QUICK_STOP_ACTIVE, State402.SWITCH_ON_DISABLED): CW_DISABLE_VOLTAGE,  # 12
    (State402.FAULT, State402.SWITCH_ON_DISABLED): CW_FAULT_RESET,  # 15
    (State402.QUICK_STOP_ACTIVE, State402.OPERATION_ENABLED): CW_ENABLE_OPERATION,  # 16
}

# The next state on the way to each goal. A quick-stopped drive goes back through SWITCH ON
# DISABLED (not transition 16): re-enabling after a quick stop is an explicit sequence.
NEXT_STATE: dict[Goal, dict[State402, State402]] = {
    Goal.ENABLED: {
        State402.SWITCH_ON_DISABLED: State402.READY_TO_SWITCH_ON,
        State402.READY_TO_SWITCH_ON: State402.SWITCHED_ON,
        State402.SWITCHED_ON: State402.OPERATION_ENABLED,
        State402.QUICK_STOP_ACTIVE: State402.SWITCH_ON_DISABLED,
        State402.FAULT: State402.SWITCH_ON_DISABLED,
    },
    Goal.DISABLED: {
        State402.SWITCH_ON_DISABLED: State402.READY_TO_SWITCH_ON,
        State402.READY_TO_SWITCH_ON: State402.SWITCHED_ON,
        State402.OPERATION_ENABLED: State402.SWITCHED_ON,
        State402.QUICK_STOP_ACTIVE: State402.SWITCH_ON_DISABLED,
        State402.FAULT: State402.SWITCH_ON_DISABLED,
    },
    Goal.QUICK_STOP: {
        State402.OPERATION_ENABLED: State402.QUICK_STOP_ACTIVE,
        State402.SWITCHED_ON: State402.SWITCH_ON_DISABLED,
        State402.READY_TO_SWITCH_ON: State402.SWITCH_ON_DISABLED,
        State402.FAULT: State402.SWITCH_ON_DISABLED,
    },
}
GOAL_STATE = {Goal.ENABLED: State402.OPERATION_ENABLED, Goal.DISABLED: State402.SWITCHED_ON,
              Goal.QUICK_STOP: State402.QUICK_STOP_ACTIVE}
_HOLD_WORD = {Goal.ENABLED: CW_ENABLE_OPERATION, Goal.DISABLED: CW_DISABLE_OPERATION,
              Goal.QUICK_STOP: CW_QUICK_STOP}


def state_from_statusword(statusword: int) -> State402:
    """The power state a statusword reports."""
    for mask, value, state in STATUSWORD_STATES:
        if statusword & mask == value:
            return state
    # Unreachable for 16-bit words: the eight patterns cover every combination of bits 0-3
    # and 5-6 a drive may report; anything else is treated as not ready.
    return State402.NOT_READY_TO_SWITCH_ON


def controlword_toward(state: State402, goal: Goal, *, fault_reset: bool = False) -> int:
    """The controlword that moves a drive in `state` one edge toward `goal`.

    A drive in FAULT only leaves it with `fault_reset`, which the caller sets for one word
    after a word with bit 7 low (every other word here has it low), so bit 7 rises. States
    the drive leaves by itself (not ready, fault reaction) and a goal already reached get the
    word that holds.
    """
    if state is GOAL_STATE[goal]:
        return _HOLD_WORD[goal]
    if state is State402.FAULT and not fault_reset:
        return CW_DISABLE_VOLTAGE  # keeps bit 7 low, so the next reset is a rising edge
    target = NEXT_STATE[goal].get(state)
    if target is None:
        return CW_DISABLE_VOLTAGE if goal is not Goal.QUICK_STOP else CW_QUICK_STOP
    return TRANSITIONS[(state, target)]


def command_of_controlword(controlword: int, previous: int) -> Command402:
    """The device command of a controlword (`previous`: the word before, for bit 7's edge)."""
    if controlword & CW_FAULT_RESET and not previous & CW_FAULT_RESET:
        return Command402.FAULT_RESET
    if not controlword & 0x02:
        return Command402.DISABLE_VOLTAGE
    if not controlword & 0x04:
        return Command402.QUICK_STOP
    if not controlword & 0x01:
        return Command402.SHUTDOWN
    if not controlword & 0x08:
        return Command402.SWITCH_ON
    return Command402.ENABLE_OPERATION


# The device's reaction to each command (CiA 402 Figure "state machine"); absent = no change.
DRIVE_TRANSITIONS: dict[tuple[State402, Command402], State402] = {
    (State402.SWITCH_ON_DISABLED, Command402.SHUTDOWN): State402.READY_TO_SWITCH_ON,
    (State402.READY_TO_SWITCH_ON, Command402.SWITCH_ON): State402.SWITCHED_ON,
    (State402.READY_TO_SWITCH_ON, Command402.ENABLE_OPERATION): State402.OPERATION_ENABLED,
    (State402.READY_TO_SWITCH_ON, Command402.DISABLE_VOLTAGE): State402.SWITCH_ON_DISABLED,
    (State402.READY_TO_SWITCH_ON, Command402.QUICK_STOP): State402.SWITCH_ON_DISABLED,
    (State402.SWITCHED_ON, Command402.ENABLE_OPERATION): State402.OPERATION_ENABLED,
    (State402.SWITCHED_ON, Command402.SHUTDOWN): State402.READY_TO_SWITCH_ON,
    (State402.SWITCHED_ON, Command402.DISABLE_VOLTAGE): State402.SWITCH_ON_DISABLED,
    (State402.SWITCHED_ON, Command402.QUICK_STOP): State402.SWITCH_ON_DISABLED,
    (State402.OPERATION_ENABLED, Command402.SWITCH_ON): State402.SWITCHED_ON,
    (State402.OPERATION_ENABLED, Command402.SHUTDOWN): State402.READY_TO_SWITCH_ON,
    (State402.OPERATION_ENABLED, Command402.DISABLE_VOLTAGE): State402.SWITCH_ON_DISABLED,
    (State402.OPERATION_ENABLED, Command402.QUICK_STOP): State402.QUICK_STOP_ACTIVE,
    (State402.QUICK_STOP_ACTIVE, Command402.DISABLE_VOLTAGE): State402.SWITCH_ON_DISABLED,
    (State402.QUICK_STOP_ACTIVE, Command402.ENABLE_OPERATION): State402.OPERATION_ENABLED,
    (State402.FAULT, Command402.FAULT_RESET): State402.SWITCH_ON_DISABLED,
}


def drive_transition(state: State402, command: Command402) -> State402:
    """A device's next state after `command` (unchanged if the table has no such edge)."""
    return DRIVE_TRANSITIONS.get((state, command), state)
