"""Exact bytes of every frame kind of drivers.codec (CiA 301 / CiA 402), and its parse errors."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers import codec
from drivers.codec import (
    Cia402State,
    EmcyCode,
    Frame,
    FunctionCode,
    NmtCommand,
    NmtState,
    SdoAbort,
    SdoKind,
)


@pytest.mark.parametrize(("command", "node", "data"), [
    (NmtCommand.START, 0, b"\x01\x00"),
    (NmtCommand.STOP, 1, b"\x02\x01"),
    (NmtCommand.ENTER_PRE_OPERATIONAL, 2, b"\x80\x02"),
    (NmtCommand.RESET_NODE, 127, b"\x81\x7f"),
    (NmtCommand.RESET_COMMUNICATION, 0, b"\x82\x00"),
])
def test_nmt(command: NmtCommand, node: int, data: bytes) -> None:
    assert codec.make_nmt(command, node) == Frame(0x000, data)
    assert codec.parse_nmt(data) == (command, node)


@pytest.mark.parametrize("bad", [b"", b"\x01", b"\x01\x00\x00"])
def test_nmt_wrong_length(bad: bytes) -> None:
    with pytest.raises(ValueError, match="NMT frame must have 2 bytes"):
        codec.parse_nmt(bad)


def test_nmt_unknown_command() -> None:
    with pytest.raises(ValueError):
        codec.parse_nmt(b"\x03\x00")


def test_sync() -> None:
    assert codec.make_sync() == Frame(0x080, b"")


@pytest.mark.parametrize(("state", "byte"), [(NmtState.BOOT_UP, 0x00), (NmtState.STOPPED, 0x04),
                                             (NmtState.OPERATIONAL, 0x05), (NmtState.PRE_OPERATIONAL, 0x7F)])
def test_heartbeat(state: NmtState, byte: int) -> None:
    assert codec.make_heartbeat(5, state) == Frame(0x705, bytes([byte]))
    assert codec.parse_heartbeat(bytes([byte])) is state
    assert codec.parse_heartbeat(bytes([byte | 0x80])) is state  # toggle bit (node guarding) ignored


@pytest.mark.parametrize("bad", [b"", b"\x05\x00"])
def test_heartbeat_wrong_length(bad: bytes) -> None:
    with pytest.raises(ValueError, match="heartbeat must have 1 byte"):
        codec.parse_heartbeat(bad)


def test_emcy() -> None:
    f = codec.make_emcy(1, EmcyCode.RPDO_TIMEOUT, 0x11)
    assert f == Frame(0x081, bytes.fromhex("5082110000000000"))
    f = codec.make_emcy(2, EmcyCode.CURRENT, 0x03, b"\x01\x02\x03\x04\x05")
    assert f == Frame(0x082, bytes.fromhex("0023030102030405"))
    e = codec.parse_emcy(f.data)
    assert (e.error_code, e.error_register, e.manufacturer) == (0x2300, 0x03, b"\x01\x02\x03\x04\x05")


def test_emcy_errors() -> None:
    with pytest.raises(ValueError, match="manufacturer field is 5 bytes"):
        codec.make_emcy(1, 0x1000, 1, b"\x00")
    with pytest.raises(ValueError, match="EMCY must have 8 bytes"):
        codec.parse_emcy(b"\x00" * 7)


def test_rpdo1() -> None:
    assert codec.make_rpdo1(1, 0x000F, 500) == Frame(0x201, bytes.fromhex("0f00f401"))
    assert codec.make_rpdo1(2, 0x0006, -1000) == Frame(0x202, bytes.fromhex("060018fc"))
    assert codec.parse_rpdo1(bytes.fromhex("060018fc")) == codec.Rpdo1(6, -1000)
    with pytest.raises(ValueError, match="RPDO1 must have 4 bytes"):
        codec.parse_rpdo1(b"\x00" * 3)


def test_tpdo1() -> None:
    f = codec.make_tpdo1(1, 0x0237, -2, 250)
    assert f == Frame(0x181, bytes.fromhex("3702feffffffFA00"))
    assert codec.make_tpdo1(2, 0x0240, 0x7FFFFFFF, -1) == Frame(0x182, bytes.fromhex("4002ffffff7fffff"))
    assert codec.parse_tpdo1(f.data) == codec.Tpdo1(0x0237, -2, 250)
    with pytest.raises(ValueError, match="TPDO1 must have 8 bytes"):
        codec.parse_tpdo1(f.data[:7])


@given(st.integers(0, 0xFFFF), st.integers(-(1 << 31), (1 << 31) - 1), st.integers(-32768, 32767))
def test_tpdo1_round_trip(sw: int, pos: int, tq: int) -> None:
    f = codec.make_tpdo1(3, sw, pos, tq)
    assert len(f.data) == 8
    assert codec.parse_tpdo1(f.data) == codec.Tpdo1(sw, pos, tq)


@pytest.mark.parametrize(("data", "frame"), [
    (b"\x0a", "2f6060000a000000"),
    (b"\x34\x12", "2b17100034120000"),
    (b"\x01\x02\x03", "2718100001020300"),
    (b"\x78\x56\x34\x12", "2376600078563412"),
])
def test_sdo_download_request(data: bytes, frame: str) -> None:
    index = int.from_bytes(bytes.fromhex(frame)[1:3], "little")
    f = codec.make_sdo_download(3, index, 0, data)
    assert f == Frame(0x603, bytes.fromhex(frame))
    parsed = codec.parse_sdo(f.data, server=True)
    assert parsed == codec.Sdo(SdoKind.DOWNLOAD_REQUEST, index, 0, data, size=len(data))


def test_sdo_download_response_and_upload_request() -> None:
    assert codec.make_sdo_download_response(1, 0x6040, 0) == Frame(0x581, bytes.fromhex("6040600000000000"))
    assert codec.make_sdo_upload_request(1, 0x1018, 1) == Frame(0x601, bytes.fromhex("4018100100000000"))
    assert codec.parse_sdo(bytes.fromhex("6040600000000000"), server=False) == codec.Sdo(
        SdoKind.DOWNLOAD_RESPONSE, 0x6040, 0)
    assert codec.parse_sdo(bytes.fromhex("4018100100000000"), server=True) == codec.Sdo(
        SdoKind.UPLOAD_REQUEST, 0x1018, 1)


@pytest.mark.parametrize(("data", "frame"), [
    (b"\x0a", "4f6160000a000000"),
    (b"\x37\x02", "4b41600037020000"),
    (b"\xaa\xbb\xcc", "478f6001aabbcc00"),
    (b"\x92\x01\x02\x00", "4300100092010200"),
])
def test_sdo_upload_response(data: bytes, frame: str) -> None:
    raw = bytes.fromhex(frame)
    index, sub = int.from_bytes(raw[1:3], "little"), raw[3]
    assert codec.make_sdo_upload_response(2, index, sub, data) == Frame(0x582, raw)
    assert codec.parse_sdo(raw, server=False) == codec.Sdo(SdoKind.UPLOAD_RESPONSE, index, sub, data, size=len(data))


@pytest.mark.parametrize("n", [0, 5])
def test_sdo_expedited_size_errors(n: int) -> None:
    with pytest.raises(ValueError, match="expedited SDO carries 1-4 bytes"):
        codec.make_sdo_download(1, 0x6040, 0, bytes(n))
    with pytest.raises(ValueError, match="expedited SDO carries 1-4 bytes"):
        codec.make_sdo_upload_response(1, 0x6040, 0, bytes(n))


@pytest.mark.parametrize(("code", "hex_code"), [
    (SdoAbort.BAD_COMMAND, "01000405"), (SdoAbort.WRITE_ONLY, "01000106"), (SdoAbort.READ_ONLY, "02000106"),
    (SdoAbort.NO_OBJECT, "00000206"), (SdoAbort.LENGTH_MISMATCH, "10000706"), (SdoAbort.NO_SUBINDEX, "11000906"),
    (SdoAbort.OUT_OF_RANGE, "30000906"), (SdoAbort.GENERAL, "00000008"), (SdoAbort.DEVICE_STATE, "22000008"),
])
def test_sdo_abort(code: SdoAbort, hex_code: str) -> None:
    server = codec.make_sdo_abort(1, 0x6060, 0, code)
    assert server == Frame(0x581, bytes.fromhex("80606000" + hex_code))
    client = codec.make_sdo_abort(1, 0x6060, 0, code, server=False)
    assert client == Frame(0x601, server.data)
    for side in (True, False):
        parsed = codec.parse_sdo(server.data, server=side)
        assert parsed.kind is SdoKind.ABORT and parsed.abort_code == code and parsed.index == 0x6060


@pytest.mark.parametrize(("data", "server"), [
    (bytes.fromhex("c040600000000000"), True),  # block download initiate
    (bytes.fromhex("a040600000000000"), True),  # block upload initiate
    (bytes.fromhex("e040600000000000"), True),  # reserved command specifier
    (bytes.fromhex("a040600000000000"), False),  # block upload answer
    (bytes.fromhex("c040600000000000"), False),  # block download answer
    (bytes.fromhex("4140600100000000"), True),  # upload request with reserved bits set
    (bytes.fromhex("6840600000000000"), True),  # upload segment request with reserved bits set
    (bytes.fromhex("6140600000000000"), False),  # download response with reserved bits set
])
def test_sdo_unsupported_command(data: bytes, server: bool) -> None:
    with pytest.raises(ValueError, match="unsupported SDO command"):
        codec.parse_sdo(data, server=server)


@pytest.mark.parametrize("n", [0, 4, 7, 9])
def test_sdo_wrong_length(n: int) -> None:
    with pytest.raises(ValueError, match="SDO frame must have 8 bytes"):
        codec.parse_sdo(b"\x40" * n, server=True)


def test_cob_ids() -> None:
    assert codec.cob_id(FunctionCode.TPDO1, 2) == 0x182
    assert codec.cob_id(FunctionCode.HEARTBEAT, 127) == 0x77F
    assert codec.split_cob_id(0x000) == (0x000, 0)
    assert codec.split_cob_id(0x080) == (0x080, 0)
    assert codec.split_cob_id(0x081) == (0x080, 1)
    assert codec.split_cob_id(0x5FF) == (0x580, 0x7F)


@pytest.mark.parametrize(("sw", "state"), [
    (0x0000, Cia402State.NOT_READY_TO_SWITCH_ON), (0x0250, Cia402State.SWITCH_ON_DISABLED),
    (0x0231, Cia402State.READY_TO_SWITCH_ON), (0x0233, Cia402State.SWITCHED_ON),
    (0x0237, Cia402State.OPERATION_ENABLED), (0x0217, Cia402State.QUICK_STOP_ACTIVE),
    (0x021F, Cia402State.FAULT_REACTION_ACTIVE), (0x0208, Cia402State.FAULT), (0x0218, Cia402State.FAULT),
])
def test_decode_statusword(sw: int, state: Cia402State) -> None:
    assert codec.decode_statusword(sw) is state
