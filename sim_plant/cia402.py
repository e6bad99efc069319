"""The CiA 402 drive state machine (device control), as pure functions of state and controlword.

Transitions (CiA 402 numbering): 2 shutdown, 3 switch on, 4 enable operation (3+4 in one step from *ready to
switch on* on 0x000F), 5 disable operation, 6 shutdown, 7 disable voltage / quick stop, 8 shutdown,
9 disable voltage, 10 disable voltage / quick stop, 11 quick stop, 12 disable voltage, 16 enable operation
(quick stop option code 6: stop at zero torque and stay in *quick stop active*), 13/14 fault (driven by the
drive, not by the controlword), 15 fault reset on the rising edge of bit 7.
"""

from __future__ import annotations

import enum

from drivers.codec import STATUSWORD_PATTERN, Cia402State

S = Cia402State


class Command(enum.IntEnum):
    """Device-control command decoded from the controlword (bits 7, 3, 2, 1, 0)."""

    NONE = 0
    SHUTDOWN = 1
    SWITCH_ON = 2  # also *disable operation*
    ENABLE_OPERATION = 3
    DISABLE_VOLTAGE = 4
    QUICK_STOP = 5


VOLTAGE_ENABLED = 0x0010  # statusword bit 4
REMOTE = 0x0200  # statusword bit 9: controlled over the network
FAULT_RESET_BIT = 0x0080

_POWERED = frozenset({S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE,
                      S.FAULT_REACTION_ACTIVE})

_TABLE: dict[tuple[Cia402State, Command], Cia402State] = {
    (S.SWITCH_ON_DISABLED, Command.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 2
    (S.READY_TO_SWITCH_ON, Command.SWITCH_ON): S.SWITCHED_ON,  # 3
    (S.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 3 + 4
    (S.SWITCHED_ON, Command.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 4
    (S.OPERATION_ENABLED, Command.SWITCH_ON): S.SWITCHED_ON,  # 5
    (S.SWITCHED_ON, Command.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 6
    (S.READY_TO_SWITCH_ON, Command.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 7
    (S.READY_TO_SWITCH_ON, Command.QUICK_STOP): S.SWITCH_ON_DISABLED,  # 7
    (S.OPERATION_ENABLED, Command.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 8
    (S.OPERATION_ENABLED, Command.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 9
    (S.SWITCHED_ON, Command.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 10
    (S.SWITCHED_ON, Command.QUICK_STOP): S.SWITCH_ON_DISABLED,  # 10
    (S.OPERATION_ENABLED, Command.QUICK_STOP): S.QUICK_STOP_ACTIVE,  # 11
    (S.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 12
    (S.QUICK_STOP_ACTIVE, Command.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 16
}


def decode_command(controlword: int) -> Command:
    """The command of a controlword; with bit 7 set only the fault-reset edge counts (see :func:`next_state`)."""
    if controlword & 0x82 == 0x00:
        return Command.DISABLE_VOLTAGE
    if controlword & 0x86 == 0x02:
        return Command.QUICK_STOP
    if controlword & 0x87 == 0x06:
        return Command.SHUTDOWN
    if controlword & 0x8F == 0x07:
        return Command.SWITCH_ON
    if controlword & 0x8F == 0x0F:
        return Command.ENABLE_OPERATION
    return Command.NONE


# decode_command looks at bits 7, 3, 2, 1, 0 only: its value for every controlword & 0x8F (a controlword arrives
# with every RPDO)
_COMMANDS = tuple(decode_command(bits) for bits in range(0x90))


def next_state(state: Cia402State, controlword: int, previous: int) -> Cia402State:
    """State after writing ``controlword`` (``previous`` is the last one, for the bit-7 edge)."""
    if state is S.FAULT:
        rising = controlword & FAULT_RESET_BIT and not previous & FAULT_RESET_BIT
        return S.SWITCH_ON_DISABLED if rising else state
    return _TABLE.get((state, _COMMANDS[controlword & 0x8F]), state)


def statusword(state: Cia402State) -> int:
    """Exact statusword: the CiA 402 pattern value, bit 4 (voltage enabled) when powered, bit 9 (remote)."""
    return STATUSWORD_PATTERN[state][1] | (VOLTAGE_ENABLED if state in _POWERED else 0) | REMOTE
