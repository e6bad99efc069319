"""SIGINT / SIGTERM → a safe stop, never an abrupt exit.

During the loop a signal only sets a flag that the next cycle sees (so the stop goes through zero torque and a
clean shutdown); outside the loop (bring-up) it raises :class:`StopRequested` at once.
"""

from __future__ import annotations

import signal
from types import FrameType, TracebackType

from observer.errors import HilError


class StopRequested(HilError):
    def __init__(self, signum: int) -> None:
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum


class SignalGuard:
    """Context manager installing the handlers; ``in_loop`` switches from raising to flagging."""

    def __init__(self) -> None:
        self.received: int | None = None
        self.in_loop = False
        self._old: dict[int, object] = {}

    def _handler(self, signum: int, _frame: FrameType | None) -> None:
        if self.received is None:
            self.received = signum
        if not self.in_loop:
            raise StopRequested(signum)

    def __enter__(self) -> SignalGuard:
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)  # type: ignore[arg-type]
        self._old.clear()
