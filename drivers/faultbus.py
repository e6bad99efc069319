"""A full transmit queue, injected in the master's bus seam (the ``tx_full`` fault of :mod:`hil.config.faults`).

On SocketCAN a node that does not acknowledge, or a bus at its limit, fills the socket's queue and ``send`` fails
with ``ENOBUFS`` (python-can: ``CanOperationError`` with that error code). :class:`FullQueueBus` wraps the master's
bus and makes every send fail so in each of its windows ``(at, duration)``: a window opens once the SYNCs sent reach
``at`` × rate (the run's time, as the plant counts it in lockstep and on the clock alike: ``at=2`` opens after the
2000th SYNC of a 1 kHz run) and stays open for ``duration`` of wall time from the first send it refuses — the queue
of a real interface drains in real time, whether the loop waits for the clock or not.
"""

from __future__ import annotations

import errno
import time
from collections.abc import Sequence

import can

from drivers.codec import FunctionCode


class FullQueueBus(can.BusABC):
    """``inner`` with sends refused (``ENOBUFS``) in ``windows`` [(start, duration) s of run time]; receives and
    everything else pass through. ``refused`` counts the refusals. ``shutdown`` is safe to call twice and leaves
    ``inner`` open (its owner closes it)."""

    def __init__(self, inner: can.BusABC, windows: Sequence[tuple[float, float]], rate: float) -> None:
        self.inner = inner
        self._windows = sorted((round(at * rate), duration) for at, duration in windows)  # (SYNCs, s)
        self.syncs = 0
        self.refused = 0
        self._opened: float | None = None  # time.monotonic() of the open window's first refusal
        super().__init__(channel=getattr(inner, "channel_info", "full-queue"))

    def _full(self) -> bool:
        if not self._windows or self.syncs < self._windows[0][0]:
            return False
        now = time.monotonic()
        if self._opened is None:
            self._opened = now
        if now - self._opened < self._windows[0][1]:
            return True
        self._windows.pop(0)
        self._opened = None
        return self._full()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._full():
            self.refused += 1
            raise can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
        self.inner.send(msg, timeout)
        if msg.arbitration_id == FunctionCode.SYNC and not msg.is_extended_id:
            self.syncs += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), True

    def fileno(self) -> int:
        return self.inner.fileno()

    def shutdown(self) -> None:
        super().shutdown()


def with_full_queue(bus: can.BusABC, windows: Sequence[tuple[float, float]], rate: float) -> can.BusABC:
    """``bus`` behind a :class:`FullQueueBus` with these windows; ``bus`` itself when there are none."""
    return FullQueueBus(bus, windows, rate) if windows else bus
