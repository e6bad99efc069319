"""Expedited SDO client (CiA 301) for one node: read and write objects of up to 4 bytes.

Request on 0x600+n, answer on 0x580+n, always 8 data bytes. Only used during bring-up: the cyclic phase has
no SDO traffic. Frames that arrive while an answer is awaited (heartbeat, EMCY, …) go to ``dispatch``.
"""

from __future__ import annotations

from collections.abc import Callable

import can

from drivers.codec import (
    FunctionCode,
    Sdo,
    SdoAbort,
    SdoKind,
    cob_id,
    make_sdo_download,
    make_sdo_upload_request,
    parse_sdo,
)
from drivers.errors import DriveError, DriveTimeoutError
from drivers.monitor import Port
from drivers.od import DataType
from drivers.units import seconds_to_ns

Dispatch = Callable[[can.Message, int], None]


def abort_text(code: int) -> str:
    """'0x06020000 (NO_OBJECT)' for a known abort code, else the bare hex."""
    try:
        return f"0x{code:08X} ({SdoAbort(code).name})"
    except ValueError:
        return f"0x{code:08X}"


class SdoClient:
    """Blocking expedited SDO transfers with one node, each bounded by ``timeout`` [s]."""

    def __init__(self, port: Port, node: int, timeout: float, dispatch: Dispatch) -> None:
        self.port = port
        self.node = node
        self.timeout_ns = seconds_to_ns(timeout)
        self.dispatch = dispatch
        self._rx_id = cob_id(FunctionCode.SDO_TX, node)

    def read(self, index: int, subindex: int, dtype: DataType) -> int:
        """Upload (read) ``index:subindex`` as ``dtype``."""
        req = make_sdo_upload_request(self.node, index, subindex)
        ans = self._transfer(req.arbitration_id, req.data, index, subindex, "read")
        if ans.kind is not SdoKind.UPLOAD_RESPONSE:
            raise DriveError(f"node {self.node}: SDO read of {index:04X}:{subindex:02X} answered with {ans.kind.name}")
        if len(ans.data) < dtype.size:
            raise DriveError(f"node {self.node}: SDO read of {index:04X}:{subindex:02X}: expected {dtype.size} "
                             f"bytes ({dtype.name}), got {len(ans.data)}")
        return dtype.decode(ans.data[: dtype.size])

    def write(self, index: int, subindex: int, dtype: DataType, value: int) -> None:
        """Download (write) ``value`` as ``dtype`` to ``index:subindex``."""
        lo, hi = dtype.limits()
        if not lo <= value <= hi:
            raise DriveError(f"node {self.node}: SDO write of {index:04X}:{subindex:02X}: {value} outside "
                             f"{dtype.name} [{lo}, {hi}]")
        req = make_sdo_download(self.node, index, subindex, dtype.encode(value))
        ans = self._transfer(req.arbitration_id, req.data, index, subindex, f"write of {value}")
        if ans.kind is not SdoKind.DOWNLOAD_RESPONSE:
            raise DriveError(f"node {self.node}: SDO write of {index:04X}:{subindex:02X} answered with {ans.kind.name}")

    def _transfer(self, arbitration_id: int, data: bytes, index: int, subindex: int, what: str) -> Sdo:
        port = self.port
        deadline = port.send(arbitration_id, data) + self.timeout_ns
        while True:
            remaining = deadline - port.clock()
            got = port.recv(max(0.0, remaining * 1e-9)) if remaining > 0 else None
            if got is None:
                raise DriveTimeoutError(f"node {self.node}: no SDO answer to {what} {index:04X}:{subindex:02X} "
                                        f"within {self.timeout_ns * 1e-6:.0f} ms")
            msg, t = got
            if msg.arbitration_id != self._rx_id:
                self.dispatch(msg, t)
                continue
            try:
                ans = parse_sdo(bytes(msg.data), server=False)
            except ValueError as exc:
                raise DriveError(f"node {self.node}: bad SDO answer to {what} {index:04X}:{subindex:02X} "
                                 f"[{bytes(msg.data).hex(' ')}]: {exc}") from exc
            if (ans.index, ans.subindex) != (index, subindex):
                raise DriveError(f"node {self.node}: SDO answer for {ans.index:04X}:{ans.subindex:02X}, "
                                 f"expected {index:04X}:{subindex:02X} ({what})")
            if ans.kind is SdoKind.ABORT:
                raise DriveError(f"node {self.node}: SDO {what} {index:04X}:{subindex:02X} aborted "
                                 f"with {abort_text(ans.abort_code)}")
            return ans
