"""SIGINT / SIGTERM → a safe stop, never an abrupt exit.

A signal always sets :attr:`SignalGuard.received` (the first one wins; later ones are only counted). Only while
``raising`` is set — during bring-up, whose waits on the bus are long — does the handler also raise
:class:`StopRequested`, and only once: a second Ctrl-C can never interrupt the shutdown that the first one started.
Everywhere else (set-up, the loop, the shutdown) the flag is polled, so the stop always goes through zero torque
and a clean shutdown.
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
    """Context manager installing the handlers of SIGINT and SIGTERM (restored on exit)."""

    def __init__(self) -> None:
        self.received: int | None = None
        self.count = 0
        self.raising = False
        self._raised = False
        self._old: dict[int, object] = {}

    def _handler(self, signum: int, _frame: FrameType | None) -> None:
        self.count += 1
        if self.received is None:
            self.received = signum
        if self.raising and not self._raised:
            self._raised = True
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
