"""Column blocks read by a forked child process while this one computes: the run log and the truth log of a replay.

A replay of a 10-minute log spent a fifth of its time reading the truth log's θl (6,000 blocks, each a chunk of
its own to decompress and decode) before it could score a block. :func:`read_ahead` iterates such a reader in a
child forked from this process and streams each block's columns back over a pipe, raw (the same bytes, hence the
same floats). The pipe bounds how far the child runs ahead, so the memory does not grow with the log; a log that
cannot be read raises here, in this process, the error the child met (:class:`~hil.log.errors.BadLogError` with its
message). Where the platform does not fork, or this process may not have children (a daemonic worker),
the blocks are read in this process, as before.

Frames on the pipe: ``kind`` (u8), ``rows`` (u32), payload length (u64), then the payload — a block's columns in
the order asked for, each its dtype (3 ASCII bytes, e.g. ``<f8``) and its ``rows`` values; the raw messages the
reader collected of one ``side`` topic (``rows`` of them: the topic's length u16 and name, then each message's
length u32 and bytes), sent after the last block; an error's message (UTF-8); nothing for the end.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import struct
from collections.abc import Callable, Iterator, MutableMapping, Sequence
from enum import IntEnum

import numpy as np

from hil.log.errors import BadLogError, LogError

Columns = dict[str, np.ndarray]
_FRAME = struct.Struct("<BIQ")
_U16, _U32 = struct.Struct("<H"), struct.Struct("<I")
_DTYPE = 3  # bytes of a column's dtype string
_PIPE_SIZE = 1 << 20  # bytes the child may run ahead (Linux F_SETPIPE_SZ; else the system's default)
_EXIT_WAIT = 5.0  # s for a child whose pipe closed early to be reaped (its exit code goes into the error)


class Frame(IntEnum):
    BLOCK = 1
    ERROR = 2  # a LogError: its message
    FAILED = 3  # any other exception: its type and message
    END = 4
    SIDE = 5  # the messages of one side topic


def encode_block(block: Columns, fields: Sequence[str]) -> bytes:
    """A BLOCK frame of ``fields`` of ``block`` (all of one length, fixed-size dtypes)."""
    rows = next(iter(block.values())).shape[0] if block else 0
    parts = []
    for f in fields:
        a = np.ascontiguousarray(block[f])
        if a.shape != (rows,) or len(a.dtype.str) != _DTYPE:
            raise ValueError(f"column {f!r}: {a.dtype.str} of shape {a.shape}, not {rows} fixed-size values")
        parts += [a.dtype.str.encode("ascii"), a.tobytes()]
    payload = b"".join(parts)
    return _FRAME.pack(Frame.BLOCK, rows, len(payload)) + payload


def decode_block(rows: int, payload: bytes, fields: Sequence[str]) -> Columns:
    """The columns of a BLOCK frame's payload (views of it, read-only)."""
    out: Columns = {}
    at = 0
    for f in fields:
        dtype = np.dtype(payload[at:at + _DTYPE].decode("ascii"))
        at += _DTYPE
        out[f] = np.frombuffer(payload, dtype=dtype, count=rows, offset=at)
        at += rows * dtype.itemsize
    return out


def encode_side(topic: str, messages: Sequence[bytes]) -> bytes:
    """A SIDE frame: the raw ``messages`` of ``topic``."""
    name = topic.encode()
    payload = b"".join([_U16.pack(len(name)), name, *[_U32.pack(len(m)) + m for m in messages]])
    return _FRAME.pack(Frame.SIDE, len(messages), len(payload)) + payload


def decode_side(count: int, payload: bytes) -> tuple[str, list[bytes]]:
    """(topic, messages) of a SIDE frame's payload."""
    (n,) = _U16.unpack_from(payload)
    at = _U16.size + n
    messages = []
    for _ in range(count):
        (size,) = _U32.unpack_from(payload, at)
        at += _U32.size
        messages.append(payload[at:at + size])
        at += size
    return payload[_U16.size:_U16.size + n].decode(), messages


def _child(write_fd: int, blocks: Callable[[], Iterator[Columns]], fields: tuple[str, ...],
           side: MutableMapping[str, list[bytes]] | None) -> None:
    out = os.fdopen(write_fd, "wb", buffering=_PIPE_SIZE)
    try:
        try:
            before = {topic: len(messages) for topic, messages in (side or {}).items()}
            for block in blocks():
                out.write(encode_block(block, fields))
            for topic, messages in (side or {}).items():  # this process's copy: what blocks() added to it
                out.write(encode_side(topic, messages[before.get(topic, 0):]))
            out.write(_FRAME.pack(Frame.END, 0, 0))
        except LogError as exc:
            message = str(exc).encode()
            out.write(_FRAME.pack(Frame.ERROR, 0, len(message)) + message)
        except BrokenPipeError:
            raise
        except Exception as exc:  # never die silently: the reader raises it as a LogError
            message = f"{type(exc).__name__}: {exc}".encode()
            out.write(_FRAME.pack(Frame.FAILED, 0, len(message)) + message)
        out.close()
    except BrokenPipeError:
        pass  # the reader has gone (it stopped early)


def read_ahead(blocks: Callable[[], Iterator[Columns]], fields: Sequence[str], what: str,
               side: MutableMapping[str, list[bytes]] | None = None) -> Iterator[Columns]:
    """The blocks of ``blocks()`` (``fields`` of each), read by a forked child (see the module docstring).

    ``side``: the mapping that ``blocks()`` fills with the raw messages of other topics as it reads
    (:func:`hil.log.columns_read.column_blocks`); the child's messages are added to it once the last block is
    through. ``what`` names the log in an error. Closing the iterator early stops the child.
    """
    fields = tuple(fields)
    # (a daemonic process, e.g. a pool's worker, may not start children)
    if "fork" not in multiprocessing.get_all_start_methods() or multiprocessing.current_process().daemon:
        for block in blocks():
            yield {f: block[f] for f in fields}
        return
    read_fd, write_fd = os.pipe()
    with contextlib.suppress(OSError, AttributeError):
        import fcntl

        fcntl.fcntl(write_fd, fcntl.F_SETPIPE_SZ, _PIPE_SIZE)
    child = multiprocessing.get_context("fork").Process(target=_child, args=(write_fd, blocks, fields, side),
                                                        name="hil-read-ahead", daemon=True)
    child.start()
    os.close(write_fd)
    try:
        with os.fdopen(read_fd, "rb", buffering=_PIPE_SIZE) as src:
            while True:
                head = src.read(_FRAME.size)
                kind, rows, n = _FRAME.unpack(head) if len(head) == _FRAME.size else (0, 0, 0)
                payload = src.read(n)
                if kind == 0 or len(payload) < n:  # the pipe closed mid-way: the child is gone
                    child.join(_EXIT_WAIT)
                    raise LogError(f"{what}: the process reading it ended early (exit code {child.exitcode})")
                if kind == Frame.BLOCK:
                    yield decode_block(rows, payload, fields)
                elif kind == Frame.SIDE and side is not None:
                    topic, messages = decode_side(rows, payload)
                    side.setdefault(topic, []).extend(messages)
                elif kind == Frame.END:
                    return
                elif kind == Frame.ERROR:
                    raise BadLogError(payload.decode())
                else:
                    raise LogError(f"{what}: reading it failed: {payload.decode()}")
    finally:
        if child.is_alive():
            child.kill()  # stopped early: the child may be blocked on the full pipe
        child.join()
