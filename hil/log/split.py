"""Split logs, the writer's side: one run as ``NAME-0001.mcap``, ``NAME-0002.mcap``, … cut at fixed cycles.

Part ``p`` (1-based) holds cycles ``[(p−1)·N, p·N)`` for ``N`` cycles per part (``log.split``). The run log is
cut by its writer process at the cycle records, the truth log by its writer at the SYNC records (truth record i is
SYNC i, and cycle k is SYNC k), so both split at the same cycles without talking to each other — and never in the
control loop. The frames and events that follow the last cycle of a part belong to the next cycle: they are held
until it comes (then written into the new part) or until the run ends (then into the last part). Likewise the
truth writer holds the first records of a part (``lazy``) so that the SYNCs after the loop's last cycle — the
shutdown's, a watchdog expiry's — stay in the last part: both logs have the same number of parts.

Every part is a complete, indexed MCAP file with all the run's metadata records (those the run adds on the way
too, from the part they come in on), plus a ``split`` record
(``sequence``, ``run_id``, ``cycles_per_part``, ``first_cycle``, ``run``); only the last part of a closed run has
the ``summary`` record. The counts and message sequence numbers run on across the parts.
``hil.log.parts`` reads the parts back as one log.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

from hil.log.wire import Kind, read_metadata

META_SPLIT = "split"
SUFFIXES = (".truth.mcap", ".mcap")  # the truth log's double suffix first
_HOLD_MAX = 4096  # records held for the next part at most (then the next part starts without its cycle)


def part_path(base: Path, sequence: int) -> Path:
    """``runs/x.mcap`` → ``runs/x-0001.mcap``; ``runs/x.truth.mcap`` → ``runs/x-0001.truth.mcap``."""
    base = Path(base)
    name = base.name
    for sfx in SUFFIXES:
        if name.endswith(sfx) and len(name) > len(sfx):
            return base.with_name(f"{name[:-len(sfx)]}-{sequence:04d}{sfx}")
    return base.with_name(f"{base.stem}-{sequence:04d}{base.suffix}")


def existing_parts(base: Path) -> list[Path]:
    """Files on disk named as parts of ``base`` (any sequence number), in order."""
    first = part_path(base, 1)
    stem, sfx = first.name.split("-0001", 1)
    out = [p for p in first.parent.glob(f"{stem}-*{sfx}")
           if p.name[len(stem) + 1:-len(sfx)].isdigit() and p.name.endswith(sfx)]
    return sorted(out, key=lambda p: int(p.name[len(stem) + 1:-len(sfx)]))


class RecordFile(Protocol):
    """What a writer process (:func:`hil.log.writer.serve`) writes to: ``hil.log.writer.LogFile``,
    ``hil.log.truthproc.TruthFile`` for the emulator, or a :class:`SplitFile` over parts of either. Here, not in
    the writer, so that readers of split logs need none of the writer's MCAP and Foxglove modules."""

    @property
    def path(self) -> Path: ...
    @property
    def written(self) -> dict[str, int]: ...

    @property
    def chunk_closes(self) -> list[int]: ...

    def add(self, kind: Kind, payload: bytes) -> None: ...
    def tick(self) -> None: ...
    def seconds_to_flush(self) -> float | None: ...
    def finish(self, producer: dict[str, int] | None) -> None: ...


class PartFile(RecordFile, Protocol):
    """One part's file (``hil.log.writer.LogFile``, ``hil.log.truthproc.TruthFile``): a :class:`RecordFile` that
    can close its part and go on in the next."""

    def end_part(self, next_path: Path) -> None: ...


OpenPart = Callable[[dict[str, Any], Any], PartFile]  # (header of this part, previous part or None)
Index = Callable[[Kind, bytes], int | None]  # the cycle a record starts, None if it follows the last one


def cycle_index(fields: Sequence[str]) -> Index:
    """Run log: the ``cycle`` field of a CYCLE record (every field is 8 bytes after ``t_ns``); others follow."""
    at = 8 * (1 + list(fields).index("cycle"))
    unpack = struct.Struct("<q").unpack_from

    def index(kind: Kind, payload: bytes) -> int | None:
        return unpack(payload, at)[0] if kind is Kind.CYCLE else None

    return index


def record_index() -> Index:
    """Truth log: record i is SYNC i."""
    n = [0]

    def index(kind: Kind, payload: bytes) -> int | None:
        if kind is not Kind.TRUTH:
            return None
        n[0] += 1
        return n[0] - 1

    return index


class SplitFile:
    """A :class:`RecordFile` that writes consecutive parts of ``header["split"]["cycles"]`` cycles.

    Parameters
    ----------
    header : dict
        The writer's header; ``path`` names the run (the parts are :func:`part_path` of it), ``split`` holds
        ``cycles`` and ``run_id``, ``metadata`` the records every part gets.
    open_part : callable(header, previous part or None)
    index : callable(kind, payload) → cycle or None
    lazy : int
        Records of the next part held before it is started: those that come after the last cycle of a run stay in
        its last part (the truth log: the SYNCs of the shutdown and of a watchdog expiry).
    """

    def __init__(self, header: dict[str, Any], open_part: OpenPart, index: Index, lazy: int = 0) -> None:
        self._header = header
        self._base = Path(header["path"])
        self.cycles = int(header["split"]["cycles"])
        self._lazy = min(lazy, self.cycles - 1)  # the held records then never span two parts
        self._open_part = open_part
        self._index = index
        self.sequence = 1
        self._part = 1  # nominal part of the file being written: cycles [(part−1)·N, part·N)
        self._pending = False  # the last cycle of the part has been written
        self._held: list[tuple[Kind, bytes]] = []
        self._waiting = 0  # records of the next part among the held ones
        self._next_part = 0  # the part of the first of them
        self._file = open_part(self._part_header(), None)

    @property
    def path(self) -> Path:
        return self._file.path

    @property
    def written(self) -> dict[str, int]:
        return self._file.written

    @property
    def chunk_closes(self) -> list[int]:
        return self._file.chunk_closes

    def _part_header(self) -> dict[str, Any]:
        meta = dict(self._header.get("metadata", {}))
        meta[META_SPLIT] = {"sequence": str(self.sequence), "run_id": str(self._header["split"].get("run_id", "")),
                            "cycles_per_part": str(self.cycles), "first_cycle": str((self._part - 1) * self.cycles),
                            "run": self._base.name}
        return {**self._header, "path": str(part_path(self._base, self.sequence)), "metadata": meta}

    def add(self, kind: Kind, payload: bytes) -> None:
        if kind is Kind.METADATA:  # a record the run adds on the way (e.g. the drives' identities): every later part too
            name, record = read_metadata(payload)
            self._header = {**self._header, "metadata": {**self._header.get("metadata", {}), name: record}}
        i = self._index(kind, payload)
        if i is None:
            if not self._pending:
                self._file.add(kind, payload)
                return
            self._held.append((kind, payload))
            if len(self._held) >= _HOLD_MAX:
                self._roll(self._part + 1)
                self._release()
            return
        part = i // self.cycles + 1
        if part > self._part:
            self._held.append((kind, payload))
            self._waiting += 1
            if self._waiting == 1:
                self._next_part = part
            if self._waiting > self._lazy:
                self._roll(self._next_part)
                self._release()
            return
        self._release()
        self._file.add(kind, payload)
        self._pending = (i + 1) // self.cycles + 1 > self._part

    def _roll(self, part: int) -> None:
        self.sequence += 1
        self._part = part
        self._pending = False
        header = self._part_header()
        self._file.end_part(Path(header["path"]))
        self._file = self._open_part(header, self._file)

    def _release(self) -> None:
        held, self._held = self._held, []
        self._waiting = 0
        for kind, payload in held:
            self._file.add(kind, payload)

    def tick(self) -> None:
        self._file.tick()

    def seconds_to_flush(self) -> float | None:
        return self._file.seconds_to_flush()

    def finish(self, producer: dict[str, int] | None) -> None:
        self._release()
        self._pending = False
        self._file.finish(producer)


def splitting(header: dict[str, Any], open_part: OpenPart, index: Index, lazy: int = 0) -> PartFile | SplitFile:
    """The writer's file for ``header``: one file, or consecutive parts when ``header["split"]["cycles"]`` > 0."""
    split = header.get("split") or {}
    if int(split.get("cycles", 0)) <= 0:
        return open_part(header, None)
    return SplitFile(header, open_part, index, lazy)
