"""The exit-code policy of every command: the only place that maps errors and stop reasons to exit codes.

0 ok; 1 run-time fault (a safe stop) or infeasible design; 2 bad input; 130 / 143 SIGINT / SIGTERM.
"""

from __future__ import annotations

from hil.log.errors import BadLogError
from hil.run.reasons import StopReason
from observer.errors import ConfigError

OK = 0
FAULT = 1
BAD_INPUT = 2

# Exit codes of `hil run` per stop reason (the docs quote this table: docs/reference/exit-codes.md).
EXIT_CODES = {
    StopReason.COMPLETED: OK,
    StopReason.SIGINT: 130,
    StopReason.SIGTERM: 143,
    StopReason.DRIVE_FAULT: FAULT,
    StopReason.TPDO_LOST: FAULT,
    StopReason.FOLLOWING_ERROR: FAULT,
    StopReason.BUS_ERROR: FAULT,
    StopReason.LOG_ERROR: FAULT,
    StopReason.DRIVE_LOST: FAULT,
    StopReason.DISK_FULL: FAULT,
    StopReason.ENVELOPE: FAULT,
    StopReason.DRIVE_RESET: FAULT,
    StopReason.BUS_OFF: FAULT,
    StopReason.TX_QUEUE_FULL: FAULT,
}


def exit_code(exc: BaseException) -> int:
    """The exit code for an error: 2 bad input, 1 run-time fault or infeasible design."""
    return BAD_INPUT if isinstance(exc, ConfigError | BadLogError) else FAULT
