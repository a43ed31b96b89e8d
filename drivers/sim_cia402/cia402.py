"""The drive side of the CiA 402 power state machine (CiA 402-2 / IEC 61800-7-201, the
"state machine" figure and the "device control commands" table), as the simulated drive
runs it: which command a controlword carries, which transition (by the standard's number) it
triggers from each state, and the statusword each state shows.

Written from the standard, not from the master's code: the master decodes statuswords with
canopen's ``State402`` tables, this module is the other side of the wire.
"""

from __future__ import annotations

from enum import Enum


class PowerState(Enum):
    START = "START"
    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


class Event(Enum):
    """A device control command (controlword) or an event inside the drive."""

    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"  # also "disable operation" (same bits: 0x07)
    ENABLE_OPERATION = "enable operation"
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    FAULT_RESET = "fault reset"
    POWERED_UP = "self-test done"  # 0: power applied
    INITIALISED = "initialisation done"  # 1
    QUICK_STOP_FINISHED = "quick stop ramp finished"  # 12 for option codes 1..4
    FAULT = "fault"  # 13
    FAULT_REACTION_FINISHED = "fault reaction finished"  # 14


S, E = PowerState, Event

#: (state, event) -> (transition number, next state). Transition 13 (a fault) is taken from
#: every state in which the drive has initialised; 16 only for quick stop option codes 5..8
#: (the drive checks the code).
TRANSITIONS: dict[tuple[PowerState, Event], tuple[int, PowerState]] = {
    (S.START, E.POWERED_UP): (0, S.NOT_READY_TO_SWITCH_ON),
    (S.NOT_READY_TO_SWITCH_ON, E.INITIALISED): (1, S.SWITCH_ON_DISABLED),
    (S.SWITCH_ON_DISABLED, E.SHUTDOWN): (2, S.READY_TO_SWITCH_ON),
    (S.READY_TO_SWITCH_ON, E.SWITCH_ON): (3, S.SWITCHED_ON),
    (S.READY_TO_SWITCH_ON, E.ENABLE_OPERATION): (3, S.SWITCHED_ON),  # "switch on + enable"
    (S.SWITCHED_ON, E.ENABLE_OPERATION): (4, S.OPERATION_ENABLED),
    (S.OPERATION_ENABLED, E.SWITCH_ON): (5, S.SWITCHED_ON),
    (S.SWITCHED_ON, E.SHUTDOWN): (6, S.READY_TO_SWITCH_ON),
    (S.READY_TO_SWITCH_ON, E.DISABLE_VOLTAGE): (7, S.SWITCH_ON_DISABLED),
    (S.READY_TO_SWITCH_ON, E.QUICK_STOP): (7, S.SWITCH_ON_DISABLED),
    (S.OPERATION_ENABLED, E.SHUTDOWN): (8, S.READY_TO_SWITCH_ON),
    (S.OPERATION_ENABLED, E.DISABLE_VOLTAGE): (9, S.SWITCH_ON_DISABLED),
    (S.SWITCHED_ON, E.DISABLE_VOLTAGE): (10, S.SWITCH_ON_DISABLED),
    (S.SWITCHED_ON, E.QUICK_STOP): (10, S.SWITCH_ON_DISABLED),
    (S.OPERATION_ENABLED, E.QUICK_STOP): (11, S.QUICK_STOP_ACTIVE),
    (S.QUICK_STOP_ACTIVE, E.QUICK_STOP_FINISHED): (12, S.SWITCH_ON_DISABLED),
    (S.QUICK_STOP_ACTIVE, E.DISABLE_VOLTAGE): (12, S.SWITCH_ON_DISABLED),
    (S.QUICK_STOP_ACTIVE, E.ENABLE_OPERATION): (16, S.OPERATION_ENABLED),
    (S.FAULT_REACTION_ACTIVE, E.FAULT_REACTION_FINISHED): (14, S.FAULT),
    (S.FAULT, E.FAULT_RESET): (15, S.SWITCH_ON_DISABLED),
    **{
        (state, E.FAULT): (13, S.FAULT_REACTION_ACTIVE)
        for state in (
            S.NOT_READY_TO_SWITCH_ON,
            S.SWITCH_ON_DISABLED,
            S.READY_TO_SWITCH_ON,
            S.SWITCHED_ON,
            S.OPERATION_ENABLED,
            S.QUICK_STOP_ACTIVE,
        )
    },
}

#: device control commands: (mask, value) over controlword bits 7, 3, 2, 1, 0, in the order
#: the standard's table resolves overlaps (disable voltage wins over quick stop, both over
#: the rest). Bit 7 set without its rising edge is no command.
COMMANDS: tuple[tuple[int, int, Event], ...] = (
    (0x0082, 0x0000, E.DISABLE_VOLTAGE),  # 0 x x 0 x
    (0x0086, 0x0002, E.QUICK_STOP),  # 0 x 0 1 x
    (0x0087, 0x0006, E.SHUTDOWN),  # 0 x 1 1 0
    (0x008F, 0x0007, E.SWITCH_ON),  # 0 0 1 1 1
    (0x008F, 0x000F, E.ENABLE_OPERATION),  # 0 1 1 1 1
)

FAULT_RESET_BIT = 0x0080

# statusword bits
SW_READY_TO_SWITCH_ON = 0x0001
SW_SWITCHED_ON = 0x0002
SW_OPERATION_ENABLED = 0x0004
SW_FAULT = 0x0008
SW_VOLTAGE_ENABLED = 0x0010
SW_QUICK_STOP = 0x0020  # 1: no quick stop in progress
SW_SWITCH_ON_DISABLED = 0x0040
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_INTERNAL_LIMIT = 0x0800
SW_CSP_FOLLOWS = 0x1000  # cyclic synchronous position: the drive follows the target
SW_CSP_FOLLOWING_ERROR = 0x2000

#: the state bits (6, 5, 3, 2, 1, 0) each state shows; bits the standard leaves open ("x")
#: are shown as 0
STATE_BITS: dict[PowerState, int] = {
    S.NOT_READY_TO_SWITCH_ON: 0x0000,
    S.SWITCH_ON_DISABLED: SW_SWITCH_ON_DISABLED,
    S.READY_TO_SWITCH_ON: SW_QUICK_STOP | SW_READY_TO_SWITCH_ON,
    S.SWITCHED_ON: SW_QUICK_STOP | SW_SWITCHED_ON | SW_READY_TO_SWITCH_ON,
    S.OPERATION_ENABLED: (
        SW_QUICK_STOP | SW_OPERATION_ENABLED | SW_SWITCHED_ON | SW_READY_TO_SWITCH_ON
    ),
    S.QUICK_STOP_ACTIVE: SW_OPERATION_ENABLED | SW_SWITCHED_ON | SW_READY_TO_SWITCH_ON,
    S.FAULT_REACTION_ACTIVE: (
        SW_FAULT | SW_OPERATION_ENABLED | SW_SWITCHED_ON | SW_READY_TO_SWITCH_ON
    ),
    S.FAULT: SW_FAULT,
}

#: states with torque on the motor (the brake released)
TORQUE_ON = frozenset({S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE, S.FAULT_REACTION_ACTIVE})

del S, E


def command_in(controlword: int) -> Event | None:
    """The device control command a controlword carries (None: none, e.g. bit 7 held)."""
    for mask, value, event in COMMANDS:
        if controlword & mask == value:
            return event
    return None


def transition(state: PowerState, event: Event) -> tuple[int, PowerState] | None:
    """(number, next state) of the transition ``event`` triggers in ``state``, or None."""
    return TRANSITIONS.get((state, event))
