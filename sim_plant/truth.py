"""The emulator's truth log: the true plant state at every SYNC, as MCAP (zstd chunks, JSON with a JSON Schema).

Topic ``/plant/truth``; one message per SYNC with ``t``, ``theta_l``, ``omega_l``, ``theta_m``, ``omega_m`` (state
at that SYNC) and ``tau_m``, ``tau_l`` (torques applied from that SYNC to the next), SI units. ``log_time`` is the
plant time in integer ns, ``publish_time`` the monotonic clock at the SYNC. Encoding and writing run on a writer
thread fed through a queue: the MCAP writer blocks while it compresses a chunk, which must not stall the bus loop.
"""

from __future__ import annotations

import json
import queue
import threading
from pathlib import Path
from typing import Any, BinaryIO

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from observer.errors import LogError

TOPIC = "/plant/truth"
FIELDS = ("t", "theta_l", "omega_l", "theta_m", "omega_m", "tau_m", "tau_l")
UNITS = {"t": "s", "theta_l": "rad", "omega_l": "rad/s", "theta_m": "rad", "omega_m": "rad/s", "tau_m": "N*m",
         "tau_l": "N*m"}
SCHEMA = {
    "title": "plant_truth",
    "type": "object",
    "properties": {k: {"type": "number", "description": UNITS[k]} for k in FIELDS},
    "required": list(FIELDS),
}
_Record = tuple[int, int, tuple[float, ...]]


class TruthLog:
    """Writes truth records on its own thread; :meth:`close` (idempotent) drains the queue and finishes the file."""

    def __init__(self, path: Path, chunk_size: int = 64 * 1024) -> None:
        try:
            self._file: BinaryIO = open(path, "wb")  # noqa: SIM115 (owned until close)
        except OSError as exc:
            raise LogError(f"{path}: cannot write truth log: {exc.strerror or exc}") from None
        self.path = path
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="elastic-joint-hil sim_plant")
        schema = self._writer.register_schema("plant_truth", "jsonschema", json.dumps(SCHEMA).encode())
        self._channel = self._writer.register_channel(TOPIC, "json", schema)
        self._queue: queue.SimpleQueue[_Record | None] = queue.SimpleQueue()
        self._error: BaseException | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="truth-log", daemon=True)
        self._thread.start()

    def write(self, t_ns: int, publish_ns: int, values: tuple[float, ...]) -> None:
        """Queue one record: ``values`` = (t, θl, ωl, θm, ωm, τm, τl)."""
        self._queue.put((t_ns, publish_ns, values))

    def _run(self) -> None:
        seq = 0
        while (item := self._queue.get()) is not None:
            if self._error is not None:
                continue
            t_ns, publish_ns, values = item
            data = json.dumps(dict(zip(FIELDS, values, strict=True))).encode()
            try:
                self._writer.add_message(self._channel, t_ns, data, publish_ns, seq)
            except (OSError, ValueError) as exc:
                self._error = exc
            seq += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        try:
            self._writer.finish()
            self._file.close()
        except OSError as exc:
            raise LogError(f"{self.path}: cannot finish truth log: {exc}") from None
        if self._error is not None:
            raise LogError(f"{self.path}: truth log write failed: {self._error}")


def read_truth(path: Path) -> list[dict[str, Any]]:
    """All ``/plant/truth`` records of an MCAP file, in order, each with its ``log_time`` [ns] added."""
    out = []
    try:
        with open(path, "rb") as f:
            for _schema, _channel, message in make_reader(f).iter_messages(topics=[TOPIC]):
                record = json.loads(message.data)
                record["log_time"] = message.log_time
                out.append(record)
    except (OSError, ValueError) as exc:
        raise LogError(f"{path}: cannot read truth log: {exc}") from None
    return out
