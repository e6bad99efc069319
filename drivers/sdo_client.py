"""SDO client (CiA 301) for one node: expedited and segmented upload and download.

Request on 0x600+n, answer on 0x580+n, always 8 data bytes. Only used during bring-up and by ``hil doctor``: the
cyclic phase has no SDO traffic. Frames that arrive while an answer is awaited (heartbeat, EMCY, …) go to
``dispatch``.

What real servers do and this client accepts: an expedited answer without the size indicated (e = 1, s = 0)
takes its length from the object's type; any object may come segmented, with or without its size indicated.
A protocol error on the client's side of a transfer (toggle bit not alternated, an unexpected command, a value
longer than indicated, no answer in time) sends an SDO abort to the server, so that it closes the transfer too,
and raises.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NoReturn

import can

from drivers import codec
from drivers.codec import FunctionCode, Sdo, SdoAbort, SdoKind, cob_id, parse_sdo
from drivers.errors import DriveError, DriveTimeoutError, SdoAbortError
from drivers.monitor import Port
from drivers.od import DataType
from drivers.units import seconds_to_ns

Dispatch = Callable[[can.Message, int], None]
MAX_UPLOAD = 4096  # bytes: longer segmented uploads are aborted (nothing this project reads comes near it)


def abort_text(code: int) -> str:
    """'0x06020000 (NO_OBJECT)' for a known abort code, else the bare hex."""
    try:
        return f"0x{code:08X} ({SdoAbort(code).name})"
    except ValueError:
        return f"0x{code:08X}"


class SdoClient:
    """Blocking SDO transfers with one node, each answer awaited at most ``timeout`` [s]."""

    def __init__(self, port: Port, node: int, timeout: float, dispatch: Dispatch) -> None:
        self.port = port
        self.node = node
        self.timeout_ns = seconds_to_ns(timeout)
        self.dispatch = dispatch
        self._rx_id = cob_id(FunctionCode.SDO_TX, node)

    # ---- typed access ----------------------------------------------------------------------------------------

    def read(self, index: int, subindex: int, dtype: DataType) -> int:
        """Upload (read) the numeric object ``index:subindex`` as ``dtype``."""
        data = self.upload(index, subindex, dtype.size)
        if len(data) < dtype.size:
            raise DriveError(f"node {self.node}: SDO read of {index:04X}:{subindex:02X}: expected {dtype.size} "
                             f"bytes ({dtype.name}), got {len(data)}")
        return dtype.decode(data[: dtype.size])

    def read_optional(self, index: int, subindex: int, dtype: DataType) -> int | None:
        """:meth:`read`, or ``None`` when the drive has no such object or sub-index (abort 0x0602…/0x0609 0011)."""
        try:
            return self.read(index, subindex, dtype)
        except SdoAbortError as exc:
            if exc.absent:
                return None
            raise

    def read_text(self, index: int, subindex: int) -> str | None:
        """A VISIBLE_STRING (e.g. 0x1008), trailing NULs removed; ``None`` when the drive has no such object."""
        try:
            data = self.upload(index, subindex, None)
        except SdoAbortError as exc:
            if exc.absent:
                return None
            raise
        return data.rstrip(b"\x00").decode("latin-1")

    def write(self, index: int, subindex: int, dtype: DataType, value: int) -> None:
        """Download (write) ``value`` as ``dtype`` to ``index:subindex``."""
        lo, hi = dtype.limits()
        if not lo <= value <= hi:
            raise DriveError(f"node {self.node}: SDO write of {index:04X}:{subindex:02X}: {value} outside "
                             f"{dtype.name} [{lo}, {hi}]")
        self.download(index, subindex, dtype.encode(value), f"write of {value}")

    # ---- transfers -------------------------------------------------------------------------------------------

    def upload(self, index: int, subindex: int, expected: int | None) -> bytes:
        """The value of ``index:subindex`` as the server sends it, expedited or segmented.

        ``expected`` is the size of the object's type: an expedited answer that does not indicate its size
        carries that many bytes (all 4 when ``expected`` is None, e.g. a short string).
        """
        what = f"read {index:04X}:{subindex:02X}"
        req = codec.make_sdo_upload_request(self.node, index, subindex)
        ans = self._exchange(req, what, index, subindex)
        if ans.kind is SdoKind.UPLOAD_RESPONSE:
            if ans.size is not None:
                return ans.data
            return ans.data[:expected] if expected is not None else ans.data
        if ans.kind is not SdoKind.UPLOAD_INITIATE_RESPONSE:
            self._protocol_error(what, index, subindex, f"answered with {ans.kind.name}")
        out = bytearray()
        toggle = 0
        while True:
            seg = self._exchange(codec.make_sdo_upload_segment_request(self.node, toggle), what, index, subindex)
            if seg.kind is not SdoKind.UPLOAD_SEGMENT_RESPONSE:
                self._protocol_error(what, index, subindex, f"segment answered with {seg.kind.name}")
            if seg.toggle != toggle:
                self._protocol_error(what, index, subindex, f"segment {len(out) // 7 + 1} has toggle bit "
                                     f"{seg.toggle}, expected {toggle}", SdoAbort.TOGGLE)
            out += seg.data
            limit = ans.size if ans.size is not None else MAX_UPLOAD
            if len(out) > limit:
                self._protocol_error(what, index, subindex, f"{len(out)} bytes received, "
                                     f"{'indicated' if ans.size is not None else 'at most'} {limit}",
                                     SdoAbort.TOO_LONG)
            if seg.last:
                break
            toggle ^= 1
        if ans.size is not None and len(out) != ans.size:
            raise DriveError(f"node {self.node}: SDO {what}: {len(out)} bytes received, {ans.size} indicated")
        return bytes(out)

    def download(self, index: int, subindex: int, data: bytes, what: str = "") -> None:
        """Write ``data`` to ``index:subindex``: expedited up to 4 bytes, segmented beyond."""
        what = f"{what or f'write of {len(data)} bytes'} {index:04X}:{subindex:02X}"
        if 1 <= len(data) <= 4:
            ans = self._exchange(codec.make_sdo_download(self.node, index, subindex, data), what, index, subindex)
            if ans.kind is not SdoKind.DOWNLOAD_RESPONSE:
                self._protocol_error(what, index, subindex, f"answered with {ans.kind.name}")
            return
        req = codec.make_sdo_download_initiate(self.node, index, subindex, len(data))
        ans = self._exchange(req, what, index, subindex)
        if ans.kind is not SdoKind.DOWNLOAD_RESPONSE:
            self._protocol_error(what, index, subindex, f"answered with {ans.kind.name}")
        pieces = codec.segments(data)
        for i, piece in enumerate(pieces):
            toggle = i & 1
            frame = codec.make_sdo_download_segment(self.node, toggle, piece, i == len(pieces) - 1)
            seg = self._exchange(frame, what, index, subindex)
            if seg.kind is not SdoKind.DOWNLOAD_SEGMENT_RESPONSE:
                self._protocol_error(what, index, subindex, f"segment answered with {seg.kind.name}")
            if seg.toggle != toggle:
                self._protocol_error(what, index, subindex, f"segment {i + 1} acknowledged with toggle bit "
                                     f"{seg.toggle}, expected {toggle}", SdoAbort.TOGGLE)

    # ---- one request, one answer -----------------------------------------------------------------------------

    def _abort(self, index: int, subindex: int, code: SdoAbort) -> None:
        f = codec.make_sdo_abort(self.node, index, subindex, code, server=False)
        self.port.send(f.arbitration_id, f.data)

    def _protocol_error(self, what: str, index: int, subindex: int, why: str,
                        code: SdoAbort = SdoAbort.BAD_COMMAND) -> NoReturn:
        self._abort(index, subindex, code)
        raise DriveError(f"node {self.node}: SDO {what}: {why} (sent abort {abort_text(code)})")

    def _exchange(self, request: codec.Frame, what: str, index: int, subindex: int) -> Sdo:
        """Send ``request``; the server's answer (an abort raises :class:`SdoAbortError`)."""
        port = self.port
        deadline = port.send(request.arbitration_id, request.data) + self.timeout_ns
        while True:
            remaining = deadline - port.clock()
            # Past the deadline still one look without waiting: after a stall of this process (a GC pause, a busy
            # Dask worker) the answer may be in the queue, in time, and must not read as a timeout.
            got = port.recv(max(0.0, remaining * 1e-9))
            if got is None:
                self._abort(index, subindex, SdoAbort.TIMEOUT)
                raise DriveTimeoutError(f"node {self.node}: no SDO answer to {what} within "
                                        f"{self.timeout_ns * 1e-6:.0f} ms")
            msg, t = got
            if msg.arbitration_id != self._rx_id:
                self.dispatch(msg, t)
                continue
            raw = bytes(msg.data)
            try:
                ans = parse_sdo(raw, server=False)
            except ValueError as exc:
                self._protocol_error(what, index, subindex, f"bad answer [{raw.hex(' ')}]: {exc}")
            if ans.kind is SdoKind.ABORT:
                raise SdoAbortError(f"node {self.node}: SDO {what} aborted with {abort_text(ans.abort_code)}",
                                    self.node, index, subindex, ans.abort_code)
            initiate = ans.kind in (SdoKind.DOWNLOAD_RESPONSE, SdoKind.UPLOAD_RESPONSE,
                                    SdoKind.UPLOAD_INITIATE_RESPONSE)
            if initiate and (ans.index, ans.subindex) != (index, subindex):
                self._protocol_error(what, index, subindex,
                                     f"answer for {ans.index:04X}:{ans.subindex:02X}")
            return ans
