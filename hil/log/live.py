"""The live view of a run: its topics over a Foxglove WebSocket (``foxglove-sdk``), from the run log's writer process.

``hil run --live [PORT]`` asks the writer process (``hil.log.writer``) to serve, on 127.0.0.1 only, what it writes
to the log: ``/hil/cycle`` (every ``every``-th cycle: a screen needs ~100 messages a second, not 1,000),
``/hil/events`` (all of them) and ``/can/decoded/<frame>`` (each frame every ``every``-th time). The messages are
the very JSON bytes of the log, with the same ``log_time``. Open Foxglove → "Open connection" →
``ws://127.0.0.1:8765``. The server runs in that process (its Rust threads inherit its SCHED_IDLE), so the loop's
process does no WebSocket work at all; a slow viewer loses messages (the SDK's per-client backlog), never the log.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from drivers.dbc import FrameSpec
from hil.log.errors import LogError
from hil.log.schemas import (
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    TOPIC_CYCLE,
    TOPIC_DECODED,
    TOPIC_EVENTS,
    cycle_schema,
    decoded_schema,
)

HOST = "127.0.0.1"  # never another interface: the live view must not leave the machine
DEFAULT_PORT = 8765  # Foxglove's default
DEFAULT_RATE = 100.0  # Hz of /hil/cycle messages sent live


@dataclass(frozen=True, slots=True)
class LiveOptions:
    """Where to serve (``port`` on 127.0.0.1) and the decimation: one message in ``every`` per topic."""

    port: int = DEFAULT_PORT
    every: int = 1

    @classmethod
    def at_rate(cls, port: int, loop_rate: float, live_rate: float) -> LiveOptions:
        """Options sending /hil/cycle at about ``live_rate`` [Hz] of a loop at ``loop_rate`` [Hz]."""
        return cls(port, max(1, round(loop_rate / live_rate)))

    def to_dict(self) -> dict[str, int]:
        return {"port": self.port, "every": self.every}


class LiveView:
    """The WebSocket server and its channels, in the writer process; :meth:`close` stops it (idempotent)."""

    def __init__(self, options: Mapping[str, Any], fields: Sequence[str], observers: Sequence[str],
                 frames: Sequence[FrameSpec]) -> None:
        import foxglove  # only with --live: the SDK's Rust runtime stays out of every other writer process

        self.port = int(options["port"])
        self.every = max(1, int(options["every"]))
        self._ctx = ctx = foxglove.Context()  # its own, no global state of the SDK; kept: dropped, it closes the channels
        try:
            self._server: Any = foxglove.start_server(name="hil run", host=HOST, port=self.port, context=ctx)
        except RuntimeError as exc:
            raise LogError(f"--live: cannot serve on {HOST}:{self.port}: {exc}") from None

        def channel(topic: str, name: str, schema: bytes) -> Any:
            return foxglove.Channel(topic, schema=foxglove.Schema(name=name, encoding="jsonschema", data=schema),
                                    message_encoding="json", context=ctx)

        self._cycle = channel(TOPIC_CYCLE, "hil.Cycle", cycle_schema(fields, observers))
        self._events = channel(TOPIC_EVENTS, EVENT_SCHEMA_NAME, EVENT_SCHEMA)
        self._decoded = {f.name: channel(TOPIC_DECODED + f.name, f"hil.decoded.{f.name}", decoded_schema(f))
                         for f in frames if f.signals}
        self._seen = dict.fromkeys(self._decoded, 0)
        self._closed = False

    def cycle(self, log_time: int, k: int, data: bytes) -> None:
        """A /hil/cycle message of cycle ``k``: sent when ``k`` is a multiple of ``every``."""
        if k % self.every == 0:
            self._cycle.log(data, log_time=log_time)

    def event(self, log_time: int, data: bytes) -> None:
        self._events.log(data, log_time=log_time)

    def decoded(self, name: str, log_time: int, data: bytes) -> None:
        n = self._seen[name]
        self._seen[name] = n + 1
        if n % self.every == 0:
            self._decoded[name].log(data, log_time=log_time)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._server.stop()
