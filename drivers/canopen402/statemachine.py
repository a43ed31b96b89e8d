"""The CiA 402 power state machine as the master drives it, on canopen's own tables
(``canopen.profiles.p402.State402``): the state a statusword shows (``SW_MASK``) and the
controlword that moves a drive one transition towards the state the master wants
(``TRANSITIONTABLE``, ``next_state_indirect``). State changes are requests the statuswords
confirm, never assumed.
"""

from __future__ import annotations

from enum import StrEnum

from canopen.profiles.p402 import State402


class State(StrEnum):
    """The CiA 402 states, named as canopen's ``State402`` names them."""

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


assert set(State) == set(State402.SW_MASK), "canopen's State402 names other states"

CW_DISABLE_VOLTAGE = State402.CW_DISABLE_VOLTAGE
CW_QUICK_STOP = State402.CW_QUICK_STOP
CW_SHUTDOWN = State402.CW_SHUTDOWN
CW_SWITCH_ON = State402.CW_SWITCH_ON
CW_ENABLE_OPERATION = State402.CW_OPERATION_ENABLED
CW_FAULT_RESET = State402.TRANSITIONTABLE[("FAULT", "SWITCH ON DISABLED")]  # 15: bit 7 edge

#: states in which the drive holds torque on the motor
POWERED = frozenset({State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE})

#: the controlword that keeps a drive where it is
_HOLD = {
    State.SWITCH_ON_DISABLED: CW_DISABLE_VOLTAGE,
    State.READY_TO_SWITCH_ON: CW_SHUTDOWN,
    State.SWITCHED_ON: CW_SWITCH_ON,
    State.OPERATION_ENABLED: CW_ENABLE_OPERATION,
}


def state_of(statusword: int) -> State | None:
    """The state a statusword shows (None for a pattern the standard does not define)."""
    for name, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return State(name)
    return None


def next_controlword(state: State | None, goal: State, previous_cw: int) -> int:
    """The controlword that moves a drive in ``state`` one step towards ``goal``
    (OPERATION ENABLED, SWITCHED ON or SWITCH ON DISABLED).

    Two choices are the master's own, beside canopen's table: a drive in QUICK STOP ACTIVE
    is held there with the quick stop command until its ramp ends (12 by itself; the table's
    disable voltage would drop the brake in at speed), and left by disable voltage only to
    walk up again; a FAULT is reset (15, a rising edge of bit 7, so bit 7 alternates) only on
    the way up to OPERATION ENABLED, never while the master wants the drive off."""
    if state is None:
        return CW_DISABLE_VOLTAGE
    if state is State.FAULT:
        if goal is State.OPERATION_ENABLED and not previous_cw & CW_FAULT_RESET:
            return CW_FAULT_RESET
        return CW_DISABLE_VOLTAGE
    if state is State.QUICK_STOP_ACTIVE:
        return CW_DISABLE_VOLTAGE if goal is State.OPERATION_ENABLED else CW_QUICK_STOP
    if state is goal:
        return _HOLD[state]
    table = State402.TRANSITIONTABLE
    if goal is State.SWITCH_ON_DISABLED:
        if state is State.OPERATION_ENABLED:  # 11: quick stop, the drive ramps down
            return table[(state.value, State.QUICK_STOP_ACTIVE.value)]
        return table.get((state.value, goal.value), CW_DISABLE_VOLTAGE)  # 7, 10
    if goal is State.SWITCHED_ON and state is State.OPERATION_ENABLED:  # 5
        return table[(state.value, goal.value)]
    step = State402.next_state_indirect(state.value)  # 2, 3, 4 towards OPERATION ENABLED
    return table.get((state.value, step), CW_DISABLE_VOLTAGE)
