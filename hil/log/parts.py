"""Split logs, the reader's side: the parts of one run (``NAME-0001.mcap``, …) read back as one log.

:func:`open_run` takes what a user names — one file (a whole log, or any part of a split one), a directory, or a
glob — and returns a :class:`hil.log.read.RunLogReader` for a single file or a :class:`PartsReader` over all the
parts of the run, in order. The parts must be the run's complete sequence (1, 2, … with one ``run_id``); only
the last may be cut short (a crash). A :class:`PartsReader` reads like one ``RunLogReader``: topics and metadata
from the first part, the ``summary`` record from the last, messages part after part — so replay and the summary
read a split run exactly as the unsplit one, bit for bit.
"""

from __future__ import annotations

import glob
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Metadata
from mcap.stream_reader import StreamReader

from hil.log.errors import BadLogError, LogError
from hil.log.read import EventRow, FrameRow, LogStats, ReadMode, RunLogReader
from hil.log.schemas import META_SUMMARY
from hil.log.split import META_SPLIT, SUFFIXES, existing_parts, part_path

__all__ = ["PartsReader", "Reader", "open_run", "resolve"]


class PartsReader:
    """The parts of one split run as one log (the reading interface of :class:`RunLogReader`).

    Attributes
    ----------
    paths : tuple of Path
        The parts, in order.
    path : Path
        The first part (named in messages).
    run : Path
        The run's name: ``runs/x.mcap`` for parts ``runs/x-0001.mcap`` …
    complete, truncated, mode
        As :class:`RunLogReader`: complete when every part is; INDEXED when every part is complete.
    """

    def __init__(self, paths: list[Path], run: Path) -> None:
        self.paths = tuple(paths)
        self.path = self.paths[0]
        self.run = run
        readers = [RunLogReader(p) for p in self.paths]
        self.complete = all(r.complete for r in readers)
        self.truncated = not self.complete
        self.mode = ReadMode.INDEXED if self.complete else ReadMode.STREAMING
        self._first_meta: dict[str, dict[str, str]] | None = None

    def _parts(self) -> Iterator[RunLogReader]:
        for p in self.paths:  # a fresh reader each: no part's index stays in memory after its turn
            yield RunLogReader(p)

    def topics(self) -> dict[str, Channel]:
        return RunLogReader(self.paths[0]).topics()

    def metadata(self) -> dict[str, dict[str, str]]:
        """The first part's records; ``summary`` from the last part (only a closed run has one)."""
        if self._first_meta is None:  # (its index: also the records the run added on the way)
            self._first_meta = {k: v for k, v in RunLogReader(self.paths[0]).metadata().items() if k != META_SUMMARY}
        out = dict(self._first_meta)
        last = RunLogReader(self.paths[-1]).metadata().get(META_SUMMARY)
        if last is not None:
            out[META_SUMMARY] = last
        return out

    def clock_offset_ns(self) -> int | None:
        """The run's clock offset (one clock for all the parts)."""
        return RunLogReader(self.paths[0]).clock_offset_ns()

    def fields(self) -> tuple[str, ...]:
        return RunLogReader(self.paths[0]).fields()

    def summary(self) -> dict[str, int] | None:
        return RunLogReader(self.paths[-1]).summary()

    def statistics(self) -> LogStats:
        stats = [r.statistics() for r in self._parts()]
        counts: dict[str, int] = {}
        for s in stats:
            for topic, n in s.message_counts.items():
                counts[topic] = counts.get(topic, 0) + n
        return LogStats(counts, stats[0].message_start_time, stats[-1].message_end_time,
                        sum(s.chunk_count for s in stats), sum(s.metadata_count for s in stats))

    def messages(self, topic: str) -> Iterator[tuple[int, dict[str, Any]]]:
        for r in self._parts():
            yield from r.messages(topic)

    def message_data(self, topic: str) -> Iterator[bytes]:
        for r in self._parts():
            yield from r.message_data(topic)

    def tagged_data(self, topics: tuple[str, ...]) -> Iterator[tuple[int, bytes]]:
        for r in self._parts():
            yield from r.tagged_data(topics)

    def cycles(self) -> Iterator[dict[str, float | int]]:
        for r in self._parts():
            yield from r.cycles()

    def frames(self) -> Iterator[FrameRow]:
        for r in self._parts():
            yield from r.frames()

    def events(self) -> Iterator[EventRow]:
        for r in self._parts():
            yield from r.events()


def head_metadata(path: Path) -> dict[str, dict[str, str]]:
    """The metadata records a writer put before the first chunk (all but ``summary``): read from the file's head,
    without its index (fast for a part of any length, and for a part cut short). A file that is not MCAP, or is cut
    inside its head, gives what could be read (the reader of the log then says what is wrong with it)."""
    out: dict[str, dict[str, str]] = {}
    try:
        with open(path, "rb") as fh:
            for rec in StreamReader(fh, emit_chunks=True).records:
                if isinstance(rec, Chunk):
                    break
                if isinstance(rec, Metadata):
                    out[rec.name] = dict(rec.metadata)
    except OSError as exc:
        raise BadLogError(f"{path}: cannot open: {exc.strerror or exc}") from None
    except (McapError, struct.error, ValueError, EOFError):
        pass
    return out


def _split_record(path: Path) -> dict[str, str] | None:
    """The ``split`` record: at the head where the writers put it, else (a file rewritten by another tool) from the
    index of a complete file."""
    return _split_and_reader(path)[0]


def _split_and_reader(path: Path) -> tuple[dict[str, str] | None, RunLogReader | None]:
    """:func:`_split_record`, and the reader that read the index for it (None: the head had it, or no reader): the
    summary of a long log takes seconds to parse, so :func:`open_run` reads with that reader, not a new one."""
    split = head_metadata(path).get(META_SPLIT)
    if split is not None:
        return split, None
    try:
        reader = RunLogReader(path)
        return (reader.metadata().get(META_SPLIT) if reader.complete else None), reader
    except LogError:
        return None, None


def _run_of(path: Path, split: dict[str, str]) -> Path:
    return path.with_name(split.get("run", "")) if split.get("run") else path


def resolve(spec: Path | str) -> tuple[list[Path], Path]:
    """(the files of one run in order, the run's name) for a file, a directory or a glob.

    Raises :class:`BadLogError` (one line) when nothing matches, when the files are of more than one run, or when
    a part is missing.
    """
    text = str(spec)
    path = Path(spec)
    if path.is_dir():
        files = sorted(p for p in path.glob("*.mcap") if not p.name.endswith(SUFFIXES[0]))
        if not files:
            raise BadLogError(f"{path}: no run log (*.mcap) in the directory")
        return _one_run(files, f"{path}: ")
    if not path.exists() and any(c in text for c in "*?["):
        files = sorted(Path(p) for p in glob.glob(text))
        wanted = [p for p in files if p.is_file() and (text.endswith(SUFFIXES[0]) or not p.name.endswith(SUFFIXES[0]))]
        if not wanted:
            raise BadLogError(f"{text}: no file matches")
        return _one_run(wanted, f"{text}: ")
    return _resolve_file(path)[:2]


def _resolve_file(path: Path) -> tuple[list[Path], Path, RunLogReader | None]:
    """:func:`resolve` of one file, with the reader that read its index (see :func:`_split_and_reader`)."""
    if not path.is_file() or path.stat().st_size == 0:
        return [path], path, None  # RunLogReader / replay say what is wrong with it
    split, reader = _split_and_reader(path)
    if split is None:
        return [path], path, reader
    run = _run_of(path, split)
    return _check(existing_parts(run), run, split.get("run_id", ""), f"{path}: "), run, None


def _one_run(files: list[Path], where: str) -> tuple[list[Path], Path]:
    """The run the files belong to: one unsplit log, or parts of one split run."""
    runs: dict[Path, str] = {}
    plain = []
    for f in files:
        split = _split_record(f)
        if split is None:
            plain.append(f)
        else:
            runs.setdefault(_run_of(f, split), split.get("run_id", ""))
    if len(runs) + len(plain) != 1:
        names = sorted({p.name for p in plain} | {r.name for r in runs})
        raise BadLogError(f"{where}holds {len(names)} runs ({', '.join(names[:4])}{', …' if len(names) > 4 else ''}); "
                          "name one")
    if plain:
        return plain, plain[0]
    ((run, run_id),) = runs.items()
    return _check(existing_parts(run), run, run_id, where), run


def _check(parts: list[Path], run: Path, run_id: str, where: str) -> list[Path]:
    """The parts 1…n of ``run``, each with this run's id and its own sequence number."""
    for i, p in enumerate(parts, start=1):
        if p != part_path(run, i):
            raise BadLogError(f"{where}part {part_path(run, i).name} of {run.name} is missing")
        split = _split_record(p) or {}
        if split.get("run_id", "") != run_id or split.get("sequence") != str(i):
            raise BadLogError(f"{p}: not part {i} of the run {run.name} (run_id {split.get('run_id')!r}, "
                              f"sequence {split.get('sequence')!r})")
    if not parts:
        raise BadLogError(f"{where}no part of {run.name} found")
    return parts


Reader = RunLogReader | PartsReader  # what reads one run: a file, or the parts of a split one


def open_run(spec: Path | str) -> Reader:
    """A reader over the whole run ``spec`` names (see :func:`resolve`)."""
    path = Path(spec)
    reader = None
    if path.is_file():
        paths, run, reader = _resolve_file(path)
    else:
        paths, run = resolve(spec)
    if len(paths) == 1 and paths[0] == run:
        return reader if reader is not None else RunLogReader(paths[0])
    return PartsReader(paths, run)
