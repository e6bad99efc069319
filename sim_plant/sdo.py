"""SDO server over the object dictionary of :mod:`drivers.od` (CiA 301 §7.2.4): expedited and segmented.

Generic checks live here (object and subindex exist, access, length, value range); the drive adds its
state-dependent checks through a callback that may veto a write with an abort code before it is committed.
Values longer than 4 bytes (the identity strings 0x1008–0x100A) are uploaded segmented; any object may be
downloaded segmented. One transfer at a time: a new initiate request drops the one in progress, as CiA 301
allows; a segment out of turn (toggle bit not alternated) is aborted with 0x05030000.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from drivers import codec
from drivers.codec import Frame, Sdo, SdoAbort, SdoKind
from drivers.od import Access, ObjectEntry

WriteHook = Callable[[ObjectEntry, int], SdoAbort | None]
MAX_DOWNLOAD = 255  # bytes a segmented download may bring (more is aborted: length too high)


@dataclass(slots=True)
class _Transfer:
    """A segmented transfer in progress: upload (``data`` to send from ``offset``) or download (received)."""

    entry: ObjectEntry
    upload: bool
    data: bytearray
    size: int | None  # download: as the client indicated it
    toggle: int = 0
    offset: int = 0


class SdoServer:
    """Answers one node's SDO requests (0x600+n) on 0x580+n.

    Parameters
    ----------
    node : int
        Node ID.
    entries : mapping
        (index, subindex) → entry, from :func:`drivers.od.build_dictionary`.
    values : dict
        (index, subindex) → current value of the numeric entries, shared with the drive (which keeps the
        read-only objects current). String entries keep their value here, in :attr:`strings`.
    on_write : callable
        ``on_write(entry, value)`` is called for a numeric entry after the generic checks; it returns an abort
        code to refuse, or ``None`` to commit (the hook may itself apply side effects, e.g. a controlword
        transition). Writable strings are committed without it.
    indicate_size : bool
        ``False``: expedited upload answers do not indicate their size (command 0x42, 4 bytes), as some drives
        do; the client must take the length from the object's type.
    """

    def __init__(self, node: int, entries: Mapping[tuple[int, int], ObjectEntry], values: dict[tuple[int, int], int],
                 on_write: WriteHook, indicate_size: bool = True) -> None:
        self.node = node
        self.entries = entries
        self.values = values
        self.strings = {k: e.text for k, e in entries.items() if e.dtype.is_string}
        self._on_write = on_write
        self._indices = frozenset(i for i, _ in entries)
        self.indicate_size = indicate_size
        self._transfer: _Transfer | None = None

    def _lookup(self, index: int, subindex: int) -> ObjectEntry | SdoAbort:
        if index not in self._indices:
            return SdoAbort.NO_OBJECT
        entry = self.entries.get((index, subindex))
        return SdoAbort.NO_SUBINDEX if entry is None else entry

    def _abort(self, index: int, subindex: int, code: SdoAbort) -> Frame:
        self._transfer = None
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
            self._transfer = None
            return None
        if req.kind in (SdoKind.DOWNLOAD_SEGMENT, SdoKind.UPLOAD_SEGMENT_REQUEST):
            return self._segment(req, index, subindex)
        self._transfer = None  # a new initiate request ends any transfer in progress
        found = self._lookup(req.index, req.subindex)
        if isinstance(found, SdoAbort):
            return self._abort(req.index, req.subindex, found)
        if req.kind is SdoKind.UPLOAD_REQUEST:
            return self._upload(found)
        if found.access in (Access.RO, Access.CONST):
            return self._abort(req.index, req.subindex, SdoAbort.READ_ONLY)
        if req.kind is SdoKind.DOWNLOAD_INITIATE:
            if req.size is not None and req.size > MAX_DOWNLOAD:
                return self._abort(req.index, req.subindex, SdoAbort.TOO_LONG)
            self._transfer = _Transfer(found, False, bytearray(), req.size)
            return codec.make_sdo_download_response(self.node, req.index, req.subindex)
        payload = req.data
        if req.size is None and not found.dtype.is_string:  # expedited, size not indicated: the type says it
            payload = payload[:found.dtype.size]
        return self._commit(found, payload)

    def _upload(self, entry: ObjectEntry) -> Frame:
        if entry.access is Access.WO:
            return self._abort(entry.index, entry.subindex, SdoAbort.WRITE_ONLY)
        key = (entry.index, entry.subindex)
        payload = self.strings[key] if entry.dtype.is_string else entry.dtype.encode(self.values[key])
        if 1 <= len(payload) <= 4:
            return codec.make_sdo_upload_response(self.node, entry.index, entry.subindex, payload,
                                                  size_indicated=self.indicate_size)
        self._transfer = _Transfer(entry, True, bytearray(payload), len(payload))
        return codec.make_sdo_upload_initiate_response(self.node, entry.index, entry.subindex, len(payload))

    def _segment(self, req: Sdo, index: int, subindex: int) -> Frame:
        t = self._transfer
        upload = req.kind is SdoKind.UPLOAD_SEGMENT_REQUEST
        if t is None or t.upload != upload:
            return self._abort(index, subindex, SdoAbort.BAD_COMMAND)
        e = t.entry
        if req.toggle != t.toggle:
            return self._abort(e.index, e.subindex, SdoAbort.TOGGLE)
        toggle, t.toggle = t.toggle, t.toggle ^ 1
        if upload:
            piece = bytes(t.data[t.offset:t.offset + codec.SEGMENT_BYTES])
            t.offset += len(piece)
            last = t.offset >= len(t.data)
            if last:
                self._transfer = None
            return codec.make_sdo_upload_segment_response(self.node, toggle, piece, last)
        t.data += req.data
        if len(t.data) > (t.size if t.size is not None else MAX_DOWNLOAD):
            return self._abort(e.index, e.subindex, SdoAbort.TOO_LONG)
        if not req.last:
            return codec.make_sdo_download_segment_response(self.node, toggle)
        self._transfer = None
        if t.size is not None and len(t.data) != t.size:
            return self._abort(e.index, e.subindex, SdoAbort.TOO_SHORT)
        answer = self._commit(e, bytes(t.data))
        if answer.data[0] == codec.SDO_ABORT:
            return answer
        return codec.make_sdo_download_segment_response(self.node, toggle)

    def _commit(self, entry: ObjectEntry, payload: bytes) -> Frame:
        """Check and store a downloaded value; the expedited answer (a segmented one is made by the caller)."""
        key = (entry.index, entry.subindex)
        if entry.dtype.is_string:
            self.strings[key] = payload
            return codec.make_sdo_download_response(self.node, entry.index, entry.subindex)
        if len(payload) != entry.dtype.size:
            return self._abort(entry.index, entry.subindex, SdoAbort.LENGTH_MISMATCH)
        value = entry.dtype.decode(payload)
        if (entry.low is not None and value < entry.low) or (entry.high is not None and value > entry.high):
            return self._abort(entry.index, entry.subindex, SdoAbort.OUT_OF_RANGE)
        veto = self._on_write(entry, value)
        if veto is not None:
            return self._abort(entry.index, entry.subindex, veto)
        self.values[key] = value
        return codec.make_sdo_download_response(self.node, entry.index, entry.subindex)
