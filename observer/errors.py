"""The project's exception tree.

It lives here because ``observer`` is the bottom of the import graph: every other package may import it.
Each error also inherits the matching built-in, as python-can does (``CanTimeoutError(CanError, TimeoutError)``),
so callers that only know the built-ins still catch them.
"""

from __future__ import annotations


class HilError(Exception):
    """Root of every error this project raises on purpose."""


class ConfigError(HilError, ValueError):
    """A configuration file or command-line value is invalid (exit code 2)."""


class ObserverDesignError(HilError, ArithmeticError):
    """An LMI design is infeasible, or its answer failed the float64 certificate (exit code 1)."""


class DriveError(HilError, RuntimeError):
    """A drive or the CAN bus misbehaved at run time (exit code 1)."""


class DriveTimeoutError(DriveError, TimeoutError):
    """A drive did not answer in time (boot-up, SDO, state transition, heartbeat)."""


class DriveFault(DriveError):
    """A drive reported a fault (EMCY, statusword) or left *operation enabled*."""

    def __init__(self, message: str, node: int, error_code: int = 0, error_register: int = 0) -> None:
        super().__init__(message)
        self.node = node
        self.error_code = error_code
        self.error_register = error_register


class BusError(DriveError, OSError):
    """The CAN interface itself failed (python-can raised, or the interface does not exist)."""


class PlantError(HilError, ArithmeticError):
    """The emulated plant could not be integrated (step size underflow, non-finite state) (exit code 1)."""


class LogError(HilError, OSError):
    """An MCAP log could not be written or read."""


class BadLogError(LogError):
    """A log given as input is not a usable run log: not MCAP, empty, missing topics/metadata, other format (exit 2)."""


def exit_code(exc: BaseException) -> int:
    """The CLI's exit code for an error: 2 bad input, 1 run-time fault or infeasible design."""
    return 2 if isinstance(exc, ConfigError | BadLogError) else 1
