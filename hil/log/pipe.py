"""The producer's end of a log-writer process: spawn it, hand it records without ever blocking, close it.

Shared by the run log (:class:`hil.log.runlog.RunLog`, child ``hil.log.writer``) and the emulator's truth log
(:class:`hil.log.truth.TruthLog`, child ``hil.log.truthproc``): a real-time loop must not do JSON or MCAP work
on its own GIL. Records (``hil.log.wire``) gather in a buffer; :meth:`RecordPipe.handover` gives the buffer to a
non-blocking pipe of up to 1 MiB in one ``write``, once every ``HANDOVER_EVERY`` calls (or sooner, see
:meth:`RecordPipe.handover`). What the pipe cannot take waits in the buffer (up to the pipe's
size again, a record possibly split: the child reassembles the byte stream); beyond that a new record is refused
and counted. The child answers on its stdout with one line: ``ok`` once its file is open, ``error <message>``
(then it exits, and the next hand-over fails with that message), ``done <JSON>`` after CLOSE; in between it may
say ``low <message>`` (its disk is nearly full: :attr:`RecordPipe.notice`, read without blocking every
``_NOTICE_EVERY`` hand-overs).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import select
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

from hil.log.errors import LogError

PIPE_MAX = 1 << 20  # F_SETPIPE_SZ beyond /proc/sys/fs/pipe-max-size (1 MiB by default) needs privileges
_F_SETPIPE_SZ = 1031
_START_TIMEOUT = 30.0  # s for the writer process to open its file (a loaded CI machine starts Python slowly)
PROJECT_ROOT = Path(__file__).resolve().parents[2]  # the directory that holds hil/
# Calls of handover() per write to the pipe. Each write wakes the writer process on the other CPU; once a cycle,
# that CPU never rested for more than a millisecond, and this VM's host takes a vCPU away far more often while both
# of its vCPUs run (bench/stalls.py --alone: a CPU spinning alone had 0–2 gaps > 1 ms in 20 s, beside a second
# busy one 7–10). 64 cycles at 1 kHz is what a crash of the loop's process may lose beyond the writer's own flush.
HANDOVER_EVERY = 64
HANDOVER_BYTES = 32 * 1024  # a buffer this full is written at once (a log of wide records, frames before a cycle)
# A lossless pipe's buffer and kernel pipe, each: a lockstep loop outruns its writer, so the backlog is always
# full, and what it holds is written after the writer said its disk is low (log.min_free). 128 KiB each: ~700
# cycles of a 1 kHz run log (~0.4 MB of MCAP), where 1 MiB each had a lockstep run cross 4 MB of min_free by 2.7 MB.
LOSSLESS_MAX = 128 * 1024
_NOTICE_EVERY = 128  # hand-overs between two looks at the writer's status pipe (≈ 0.1 s at 1 kHz, ≈ 1 µs a look)


class RecordPipe:
    """A writer process (``python -m <module>``) and the non-blocking pipe to it.

    Parameters
    ----------
    module : str
        The child's module; it reads a u32-length-prefixed JSON ``header`` and then records on stdin.
    header : dict
        What the child needs to open its file (``path`` among it, named in errors).
    limit : int
        Bytes of the pipe, and again of the buffer; ``reserve`` more bytes are kept for records that must not be
        lost (events).
    cpus : set of int, optional
        CPUs for the child (:func:`hil.timing.place`).
    lossless : bool
        A full buffer waits for the writer instead of refusing the record: for a loop that waits on nothing else
        (lockstep), where a dropped record is lost for nothing.

    Raises :class:`LogError` (the child's message) when the child cannot open its file.
    """

    def __init__(self, module: str, header: dict[str, Any], limit: int, reserve: int = 0,
                 cpus: frozenset[int] | None = None, lossless: bool = False) -> None:
        self.path = Path(header["path"])
        self.lossless = lossless
        self.limit = min(LOSSLESS_MAX if lossless else PIPE_MAX, max(4096, int(limit)))
        self.reserve = int(reserve)
        self.buf = bytearray()
        self.error: LogError | None = None
        self.closed = False
        self.done: dict[str, Any] = {}  # the child's "done" report, after close()
        self.notice = ""  # the child's "low …" message, once it has said one
        self._out = bytearray()  # what the child wrote on its stdout that is not a whole line yet
        self._handovers = 0
        self._proc = self._start(module, header, cpus)

    def add(self, rec: bytes, reserved: bool = False) -> bool:
        """Append a record to the buffer; False (refused) when the buffer is full or the writer has failed."""
        limit = self.limit + (self.reserve if reserved else 0)
        if self.error is not None or self.closed:
            return False
        if len(self.buf) + len(rec) > limit:
            if not self.lossless:
                return False
            self._drain()
            if self.error is not None:
                return False
        self.buf += rec
        return True

    def _drain(self) -> None:
        """Write the whole buffer, waiting for the writer (``lossless``)."""
        stdin = self._proc.stdin
        assert stdin is not None
        fd = stdin.fileno()
        try:
            os.set_blocking(fd, True)
            view = memoryview(self.buf)
            done = 0
            while done < len(view):
                done += os.write(fd, view[done:])
            view.release()
            self.buf.clear()
        except OSError:
            self.buf.clear()
            self.error = self._failure(self._status_line())
        finally:
            with contextlib.suppress(OSError):
                os.set_blocking(fd, False)

    def handover(self, now: bool = False) -> None:
        """One non-blocking write of the buffer, every ``HANDOVER_EVERY`` calls, at ``HANDOVER_BYTES`` or when
        ``now`` (an event); on a broken pipe :attr:`error` gets the writer's message."""
        self._handovers += 1
        if self._handovers % _NOTICE_EVERY == 0 and not self.notice:
            self._poll_notice()
        if self.error is not None or not self.buf:
            return
        if not now and self._handovers % HANDOVER_EVERY and len(self.buf) < HANDOVER_BYTES:
            return
        stdin = self._proc.stdin
        assert stdin is not None
        try:
            n = os.write(stdin.fileno(), self.buf)
        except BlockingIOError:
            return
        except OSError:  # EPIPE: the writer ended (a write error): say what it said
            self.buf.clear()
            self.error = self._failure(self._status_line())
            return
        del self.buf[:n]

    def close(self, last: bytes) -> None:
        """Hand over the buffer and ``last`` (the CLOSE record), blocking; wait for the writer; raise its error.

        Idempotent (raises at most once).
        """
        if self.closed:
            return
        self.closed = True
        proc = self._proc
        stdin = proc.stdin
        assert stdin is not None
        if self.error is None:
            try:
                os.set_blocking(stdin.fileno(), True)  # at close, waiting for the writer is the point
                stdin.write(bytes(self.buf) + last)
                self.buf.clear()
            except OSError:
                pass  # the writer is gone: its status line says why
        with contextlib.suppress(OSError):
            stdin.close()
        status = self._status_line()
        proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
        if self.error is None:
            if status.startswith("done "):
                with contextlib.suppress(ValueError):
                    self.done = json.loads(status[5:])
            else:
                self.error = self._failure(status, proc.returncode)
        if self.error is not None:
            raise self.error

    def _failure(self, status: str, code: int | None = None) -> LogError:
        if status.startswith("error "):
            return LogError(status[6:])
        return LogError(f"{self.path}: the log writer ended unexpectedly" + ("" if code is None else f" (code {code})"))

    def _poll_notice(self) -> None:
        """Read what the child has said so far without blocking; keep a ``low`` line in :attr:`notice`."""
        out = self._proc.stdout
        if out is None or out.closed:
            return
        try:
            data = os.read(out.fileno(), 4096)
        except (BlockingIOError, OSError, ValueError):
            return
        self._out += data
        while b"\n" in self._out:
            line, _, rest = bytes(self._out).partition(b"\n")
            if not line.startswith(b"low "):
                return  # an "error"/"done" line: left for _status_line
            self._out[:] = rest
            self.notice = self.notice or line[4:].decode("utf-8", "replace").strip()

    def _status_line(self) -> str:
        """The child's next status line other than ``low`` (blocking; "" once its stdout has closed)."""
        out = self._proc.stdout
        if out is None or out.closed:
            return ""
        try:
            os.set_blocking(out.fileno(), True)
            while True:
                while b"\n" not in self._out:
                    data = os.read(out.fileno(), 4096)
                    if not data:
                        rest_of, self._out[:] = bytes(self._out), b""
                        return rest_of.decode("utf-8", "replace").strip()
                    self._out += data
                raw, _, rest = bytes(self._out).partition(b"\n")
                self._out[:] = rest
                line = raw.decode("utf-8", "replace").strip()
                if not line.startswith("low "):
                    return line
                self.notice = self.notice or line[4:]
        except (OSError, ValueError):
            return ""

    def _start(self, module: str, header: dict[str, Any], cpus: frozenset[int] | None) -> subprocess.Popen[bytes]:
        # here, not at the top: the writer processes import this module (through hil.log.truth) and need none of
        # hil.timing's imports (hil.config, numba through its sensors: 0.25 s of each writer's start)
        from hil.timing import place

        # from the project's root, so that ``-m`` finds this checkout's module (not an installed copy's, nor the
        # top-level names that hil's subpackages would shadow from hil/)
        proc = subprocess.Popen([sys.executable, "-m", module], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                cwd=PROJECT_ROOT, close_fds=True,
                                start_new_session=True)  # a Ctrl-C to the terminal's group is the loop's to handle
        place(proc.pid, cpus)
        assert proc.stdin is not None and proc.stdout is not None
        data = json.dumps(header).encode()
        with contextlib.suppress(OSError):  # if it died at start, its status line (or its absence) says so
            proc.stdin.write(struct.pack("<I", len(data)) + data)
            proc.stdin.flush()
        ready, _w, _x = select.select([proc.stdout], [], [], _START_TIMEOUT)
        raw = b""
        while ready and not raw.endswith(b"\n"):  # byte by byte: what follows the line stays for os.read later
            byte = os.read(proc.stdout.fileno(), 1)
            if not byte:
                break
            raw += byte
        line = raw.decode("utf-8", "replace").strip()
        if line != "ok":
            with contextlib.suppress(OSError):
                proc.stdin.close()
            if not ready:
                proc.kill()
            proc.wait()
            proc.stdout.close()
            raise LogError(line[6:] if line.startswith("error ") else
                           f"{self.path}: the log writer did not start (exit code {proc.returncode})")
        fd = proc.stdin.fileno()
        with contextlib.suppress(OSError):
            fcntl.fcntl(fd, _F_SETPIPE_SZ, self.limit)
        os.set_blocking(fd, False)
        os.set_blocking(proc.stdout.fileno(), False)  # status lines are read with os.read from here on
        return proc

