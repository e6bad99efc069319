"""Exact bytes of the segmented SDO frames and of the expedited frames without the size indicated (CiA 301)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import codec
from drivers.codec import Frame, Sdo, SdoKind


def test_initiate_frames() -> None:
    assert codec.make_sdo_download_initiate(1, 0x1008, 0, 20) == Frame(0x601, bytes.fromhex("2108100014000000"))
    assert codec.make_sdo_upload_initiate_response(2, 0x100A, 0, 300) == Frame(0x582, bytes.fromhex("410a10002c010000"))
    assert codec.parse_sdo(bytes.fromhex("2108100014000000"), server=True) == Sdo(
        SdoKind.DOWNLOAD_INITIATE, 0x1008, 0, size=20)
    assert codec.parse_sdo(bytes.fromhex("2008100000000000"), server=True) == Sdo(
        SdoKind.DOWNLOAD_INITIATE, 0x1008, 0, size=None)  # size not indicated
    assert codec.parse_sdo(bytes.fromhex("410a10002c010000"), server=False) == Sdo(
        SdoKind.UPLOAD_INITIATE_RESPONSE, 0x100A, 0, size=300)
    assert codec.parse_sdo(bytes.fromhex("4008100000000000"), server=False) == Sdo(
        SdoKind.UPLOAD_INITIATE_RESPONSE, 0x1008, 0, size=None)


@pytest.mark.parametrize(("toggle", "data", "last", "command"), [
    (0, b"ABCDEFG", False, 0x00),  # 7 bytes, none unused
    (1, b"ABCDEFG", False, 0x10),
    (0, b"ABC", True, 0x09),  # 4 unused (bits 1-3 = 4), c = 1
    (1, b"A", True, 0x1D),  # 6 unused, toggle, c
    (0, b"", True, 0x0F),  # an empty value: one segment, 7 unused
])
def test_segments(toggle: int, data: bytes, last: bool, command: int) -> None:
    wire = bytes((command,)) + data.ljust(7, b"\x00")
    assert codec.make_sdo_download_segment(3, toggle, data, last) == Frame(0x603, wire)
    assert codec.make_sdo_upload_segment_response(3, toggle, data, last) == Frame(0x583, wire)
    assert codec.parse_sdo(wire, server=True) == Sdo(SdoKind.DOWNLOAD_SEGMENT, 0, 0, data, toggle=toggle, last=last)
    assert codec.parse_sdo(wire, server=False) == Sdo(SdoKind.UPLOAD_SEGMENT_RESPONSE, 0, 0, data, toggle=toggle,
                                                      last=last)


def test_segment_requests_and_acknowledgements() -> None:
    assert codec.make_sdo_upload_segment_request(1, 0) == Frame(0x601, bytes.fromhex("6000000000000000"))
    assert codec.make_sdo_upload_segment_request(1, 1) == Frame(0x601, bytes.fromhex("7000000000000000"))
    assert codec.make_sdo_download_segment_response(1, 0) == Frame(0x581, bytes.fromhex("2000000000000000"))
    assert codec.make_sdo_download_segment_response(1, 1) == Frame(0x581, bytes.fromhex("3000000000000000"))
    assert codec.parse_sdo(bytes.fromhex("7000000000000000"), server=True) == Sdo(
        SdoKind.UPLOAD_SEGMENT_REQUEST, 0, 0, toggle=1)
    assert codec.parse_sdo(bytes.fromhex("3000000000000000"), server=False) == Sdo(
        SdoKind.DOWNLOAD_SEGMENT_RESPONSE, 0, 0, toggle=1)
    with pytest.raises(ValueError, match="an SDO segment carries 0-7 bytes"):
        codec.make_sdo_download_segment(1, 0, bytes(8), True)


def test_expedited_without_size() -> None:
    """e = 1, s = 0: all four bytes come along, the length is the object's type's (0x42 / 0x22)."""
    f = codec.make_sdo_upload_response(1, 0x6041, 0, b"\x40\x02", size_indicated=False)
    assert f == Frame(0x581, bytes.fromhex("4241600040020000"))
    assert codec.parse_sdo(f.data, server=False) == Sdo(SdoKind.UPLOAD_RESPONSE, 0x6041, 0, b"\x40\x02\x00\x00")
    assert codec.parse_sdo(bytes.fromhex("2240600006000000"), server=True) == Sdo(
        SdoKind.DOWNLOAD_REQUEST, 0x6040, 0, b"\x06\x00\x00\x00")


@given(st.binary(max_size=300), st.integers(1, 127))
def test_segmented_frames_carry_any_value(data: bytes, node: int) -> None:
    """Cut into segments, framed, parsed again: the bytes come back, the toggle alternates, c only at the end."""
    pieces = codec.segments(data)
    frames = [codec.make_sdo_download_segment(node, i & 1, p, i == len(pieces) - 1) for i, p in enumerate(pieces)]
    parsed = [codec.parse_sdo(f.data, server=True) for f in frames]
    assert b"".join(p.data for p in parsed) == data
    assert [p.toggle for p in parsed] == [i & 1 for i in range(len(parsed))]
    assert [p.last for p in parsed] == [False] * (len(parsed) - 1) + [True]
    assert all(f.arbitration_id == 0x600 + node and len(f.data) == 8 for f in frames)
    assert len(pieces) == max(1, -(-len(data) // 7))
