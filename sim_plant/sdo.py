"""Expedited SDO server over the object dictionary of :mod:`drivers.od` (CiA 301 §7.2.4).

Generic checks live here (object and subindex exist, access, length, value range); the drive adds its
state-dependent checks through a callback that may veto a write with an abort code before it is committed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from drivers import codec
from drivers.codec import Frame, SdoAbort, SdoKind
from drivers.od import Access, ObjectEntry

WriteHook = Callable[[ObjectEntry, int], SdoAbort | None]


class SdoServer:
    """Answers one node's SDO requests (0x600+n) on 0x580+n.

    Parameters
    ----------
    node : int
        Node ID.
    entries : mapping
        (index, subindex) → entry, from :func:`drivers.od.build_dictionary`.
    values : dict
        (index, subindex) → current value, shared with the drive (which keeps the read-only objects current).
    on_write : callable
        ``on_write(entry, value)`` is called after the generic checks; it returns an abort code to refuse, or
        ``None`` to commit (the hook may itself apply side effects, e.g. a controlword transition).
    """

    def __init__(self, node: int, entries: Mapping[tuple[int, int], ObjectEntry], values: dict[tuple[int, int], int],
                 on_write: WriteHook) -> None:
        self.node = node
        self.entries = entries
        self.values = values
        self._on_write = on_write
        self._indices = frozenset(i for i, _ in entries)

    def _lookup(self, index: int, subindex: int) -> ObjectEntry | SdoAbort:
        if index not in self._indices:
            return SdoAbort.NO_OBJECT
        entry = self.entries.get((index, subindex))
        return SdoAbort.NO_SUBINDEX if entry is None else entry

    def _abort(self, index: int, subindex: int, code: SdoAbort) -> Frame:
        return codec.make_sdo_abort(self.node, index, subindex, int(code))

    def handle(self, data: bytes) -> Frame | None:
        """The response to one request frame's data, or ``None`` (a client's abort needs no answer)."""
        raw = bytes(data).ljust(4, b"\x00")
        index, subindex = int.from_bytes(raw[1:3], "little"), raw[3]
        try:
            req = codec.parse_sdo(data, server=True)
        except ValueError:
            return self._abort(index, subindex, SdoAbort.BAD_COMMAND)
        if req.kind is SdoKind.ABORT:
            return None
        found = self._lookup(req.index, req.subindex)
        if isinstance(found, SdoAbort):
            return self._abort(req.index, req.subindex, found)
        if req.kind is SdoKind.UPLOAD_REQUEST:
            if found.access is Access.WO:
                return self._abort(req.index, req.subindex, SdoAbort.WRITE_ONLY)
            payload = found.dtype.encode(self.values[(req.index, req.subindex)])
            return codec.make_sdo_upload_response(self.node, req.index, req.subindex, payload)
        if found.access in (Access.RO, Access.CONST):
            return self._abort(req.index, req.subindex, SdoAbort.READ_ONLY)
        if len(req.data) != found.dtype.size:
            return self._abort(req.index, req.subindex, SdoAbort.LENGTH_MISMATCH)
        value = found.dtype.decode(req.data)
        if (found.low is not None and value < found.low) or (found.high is not None and value > found.high):
            return self._abort(req.index, req.subindex, SdoAbort.OUT_OF_RANGE)
        veto = self._on_write(found, value)
        if veto is not None:
            return self._abort(req.index, req.subindex, veto)
        self.values[(req.index, req.subindex)] = value
        return codec.make_sdo_download_response(self.node, req.index, req.subindex)
