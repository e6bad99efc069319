"""Errors of the drives and the CAN bus, raised by the master, its bring-up and the SDO client."""

from __future__ import annotations

from drivers.codec import SdoAbort
from observer.errors import HilError

ABSENT = frozenset({SdoAbort.NO_OBJECT, SdoAbort.NO_SUBINDEX})  # the object or sub-index does not exist


class DriveError(HilError, RuntimeError):
    """A drive or the CAN bus misbehaved at run time."""


class DriveTimeoutError(DriveError, TimeoutError):
    """A drive did not answer in time (boot-up, SDO, state transition, heartbeat)."""


class DriveFault(DriveError):
    """A drive reported a fault (EMCY, statusword) or left *operation enabled*."""

    def __init__(self, message: str, node: int, error_code: int = 0, error_register: int = 0) -> None:
        super().__init__(message)
        self.node = node
        self.error_code = error_code
        self.error_register = error_register


class DriveResetError(DriveError, ConnectionResetError):
    """A drive left NMT *operational* during the run: it rebooted (boot-up message) or its heartbeat shows another
    state. It restarts pre-operational with its factory PDOs and ignores the RPDOs."""

    def __init__(self, message: str, node: int) -> None:
        super().__init__(message)
        self.node = node


class BusError(DriveError, OSError):
    """The CAN interface itself failed (python-can raised, or the interface does not exist)."""


class BusOffError(BusError):
    """The CAN controller reported bus-off (an error frame): nothing it sends reaches the drives."""


class TxQueueFullError(BusError):
    """The transmit queue stayed full (ENOBUFS) past a frame's deadline; raised by the master after
    ``safety.tx_full_cycles`` cycles in a row with such a frame."""


class SdoAbortError(DriveError):
    """The SDO server aborted a transfer with ``code`` (see :data:`ABSENT` for objects a drive lacks)."""

    def __init__(self, message: str, node: int, index: int, subindex: int, code: int) -> None:
        super().__init__(message)
        self.node = node
        self.index = index
        self.subindex = subindex
        self.code = code

    @property
    def absent(self) -> bool:
        return self.code in ABSENT
