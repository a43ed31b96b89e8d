"""The CiA 402 power state machine as one table, shared by the simulated drive (which runs
it) and the master (which decodes statuswords and picks the next controlword).

Transition numbers are those of CiA 402-2 (IEC 61800-7-201) figure "state machine".
Controlword commands (bits 7, 3, 2, 1, 0): shutdown 0xxx110 · switch on 0x0111 · disable
voltage 0xxxx0x · quick stop 0xx01x · disable operation 0x0111 · enable operation 0x1111 ·
fault reset: rising edge of bit 7.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class State(Enum):
    START = "START"
    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


class Command(Enum):
    """What a controlword asks for (or an event inside the drive)."""

    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"  # = disable operation (same bits)
    ENABLE_OPERATION = "enable operation"
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    FAULT_RESET = "fault reset"
    # drive-internal events
    POWER_ON = "power on"
    INIT_DONE = "initialisation done"
    QUICK_STOP_DONE = "quick stop ramp finished"
    FAULT_EVENT = "fault"
    FAULT_REACTION_DONE = "fault reaction finished"


# statusword bits
SW_READY_TO_SWITCH_ON = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OPERATION_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5  # 0 = quick stop active
SW_SWITCH_ON_DISABLED = 1 << 6
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_DRIVE_FOLLOWS = 1 << 12  # CSP: drive follows the command value
SW_FOLLOWING_ERROR = 1 << 13  # CSP

# controlword words the master sends
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_DISABLE_OPERATION = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080

#: state -> (statusword bits 0-3, 5, 6 as the state shows them, mask that identifies it)
STATUS_PATTERN: dict[State, tuple[int, int]] = {
    State.NOT_READY_TO_SWITCH_ON: (0x0000, 0x004F),
    State.SWITCH_ON_DISABLED: (0x0040, 0x004F),
    State.READY_TO_SWITCH_ON: (0x0021, 0x006F),
    State.SWITCHED_ON: (0x0023, 0x006F),
    State.OPERATION_ENABLED: (0x0027, 0x006F),
    State.QUICK_STOP_ACTIVE: (0x0007, 0x006F),
    State.FAULT_REACTION_ACTIVE: (0x000F, 0x004F),
    State.FAULT: (0x0008, 0x004F),
}

#: states in which the drive holds torque on the motor
POWERED = frozenset({State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE})


@dataclass(frozen=True)
class Transition:
    number: int
    source: State
    target: State
    command: Command


S, C = State, Command
#: CiA 402 transitions. QUICK_STOP_ACTIVE -> OPERATION_ENABLED (16) only for quick stop
#: option codes 5..8 (the drive stays in quick stop); 13 applies from every state but FAULT.
TRANSITIONS: tuple[Transition, ...] = (
    Transition(0, S.START, S.NOT_READY_TO_SWITCH_ON, C.POWER_ON),
    Transition(1, S.NOT_READY_TO_SWITCH_ON, S.SWITCH_ON_DISABLED, C.INIT_DONE),
    Transition(2, S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, C.SHUTDOWN),
    Transition(3, S.READY_TO_SWITCH_ON, S.SWITCHED_ON, C.SWITCH_ON),
    Transition(3, S.READY_TO_SWITCH_ON, S.SWITCHED_ON, C.ENABLE_OPERATION),  # then 4
    Transition(4, S.SWITCHED_ON, S.OPERATION_ENABLED, C.ENABLE_OPERATION),
    Transition(5, S.OPERATION_ENABLED, S.SWITCHED_ON, C.SWITCH_ON),
    Transition(6, S.SWITCHED_ON, S.READY_TO_SWITCH_ON, C.SHUTDOWN),
    Transition(7, S.READY_TO_SWITCH_ON, S.SWITCH_ON_DISABLED, C.DISABLE_VOLTAGE),
    Transition(7, S.READY_TO_SWITCH_ON, S.SWITCH_ON_DISABLED, C.QUICK_STOP),
    Transition(8, S.OPERATION_ENABLED, S.READY_TO_SWITCH_ON, C.SHUTDOWN),
    Transition(9, S.OPERATION_ENABLED, S.SWITCH_ON_DISABLED, C.DISABLE_VOLTAGE),
    Transition(10, S.SWITCHED_ON, S.SWITCH_ON_DISABLED, C.DISABLE_VOLTAGE),
    Transition(10, S.SWITCHED_ON, S.SWITCH_ON_DISABLED, C.QUICK_STOP),
    Transition(11, S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE, C.QUICK_STOP),
    Transition(12, S.QUICK_STOP_ACTIVE, S.SWITCH_ON_DISABLED, C.QUICK_STOP_DONE),
    Transition(12, S.QUICK_STOP_ACTIVE, S.SWITCH_ON_DISABLED, C.DISABLE_VOLTAGE),
    Transition(16, S.QUICK_STOP_ACTIVE, S.OPERATION_ENABLED, C.ENABLE_OPERATION),
    *(
        Transition(13, s, S.FAULT_REACTION_ACTIVE, C.FAULT_EVENT)
        for s in S
        if s not in (S.START, S.FAULT_REACTION_ACTIVE, S.FAULT)
    ),
    Transition(14, S.FAULT_REACTION_ACTIVE, S.FAULT, C.FAULT_REACTION_DONE),
    Transition(15, S.FAULT, S.SWITCH_ON_DISABLED, C.FAULT_RESET),
)
del S, C

_TABLE: dict[tuple[State, Command], Transition] = {}
for _t in TRANSITIONS:
    _TABLE.setdefault((_t.source, _t.command), _t)


def find_transition(state: State, command: Command) -> Transition | None:
    return _TABLE.get((state, command))


def command_of(controlword: int) -> Command:
    """The command in a controlword (bits 0-3); the fault-reset edge is found by the caller."""
    if not controlword & 0x02:
        return Command.DISABLE_VOLTAGE
    if not controlword & 0x04:
        return Command.QUICK_STOP
    if not controlword & 0x01:
        return Command.SHUTDOWN
    if not controlword & 0x08:
        return Command.SWITCH_ON
    return Command.ENABLE_OPERATION


def state_of(statusword: int) -> State | None:
    """The state a statusword shows (None for a pattern the standard does not define)."""
    for state, (pattern, mask) in STATUS_PATTERN.items():
        if statusword & mask == pattern:
            return state
    return None


def next_controlword(state: State | None, goal: State, previous_cw: int) -> int:
    """The controlword that moves a drive in ``state`` one step towards ``goal``:

    * OPERATION_ENABLED: 2, 3, 4 (and a fault reset, 15: bit 7 alternates 0 -> 1, since only
      its rising edge resets);
    * SWITCHED_ON (prepared, no torque): 2, 3, or 5 from OPERATION ENABLED; a fault is held;
    * SWITCH_ON_DISABLED: quick stop (11, then 12 when the ramp ends) while moving, else
      disable voltage (7, 9, 10, 12); a fault is held.
    """
    moving = state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE)
    if state is State.FAULT:
        if goal is State.OPERATION_ENABLED and not previous_cw & CW_FAULT_RESET:
            return CW_FAULT_RESET
        return CW_DISABLE_VOLTAGE
    if goal is State.SWITCH_ON_DISABLED or state is State.QUICK_STOP_ACTIVE:
        if goal is State.OPERATION_ENABLED:  # a finished quick stop: leave it, walk again
            return CW_DISABLE_VOLTAGE
        return CW_QUICK_STOP if moving else CW_DISABLE_VOLTAGE
    if state is State.SWITCH_ON_DISABLED:
        return CW_SHUTDOWN
    if state is State.READY_TO_SWITCH_ON:
        return CW_SWITCH_ON
    if goal is State.OPERATION_ENABLED and state in (State.SWITCHED_ON, State.OPERATION_ENABLED):
        return CW_ENABLE_OPERATION
    if goal is State.SWITCHED_ON and state in (State.SWITCHED_ON, State.OPERATION_ENABLED):
        return CW_DISABLE_OPERATION
    return CW_DISABLE_VOLTAGE  # NOT READY / FAULT REACTION / unknown: ask for nothing
