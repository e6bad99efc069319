"""Exact bytes of SDO exchanges with the emulated drive: uploads, downloads and every abort code."""

from __future__ import annotations

import pytest

from drivers import codec
from drivers.codec import NmtCommand
from drivers.od import TPDO1_MAPPING
from tests.drive_master import Rig


def exchange(rig: Rig, node: int, request: str) -> str:
    """Send an SDO request (8 hex bytes) to ``node``; the hex of the single reply on 0x580+node."""
    frames = rig.send(codec.Frame(0x600 + node, bytes.fromhex(request)))
    (reply,) = [f for f in frames if f.arbitration_id == 0x580 + node]
    return reply.data.hex()


@pytest.mark.parametrize(("node", "req", "reply"), [
    (1, "4000100000000000", "4300100092010200"),  # device type 0x00020192, 4 bytes
    (2, "4018100100000000", "431810011e0f0000"),  # vendor ID
    (1, "4018100000000000", "4f18100004000000"),  # identity: number of entries, 1 byte
    (1, "4041600000000000", "4b41600040020000"),  # statusword: switch on disabled
    (1, "4076600000000000", "43766000d0070000"),  # rated torque 2000 mN m from the config
    (1, "4072600000000000", "4b72600088130000"),  # max torque 5000 permille = 10 N m / 2 N m
    (1, "408f600100000000", "438f600100008000"),  # 2^23 counts per revolution
    (2, "4000140100000000", "4300140102020000"),  # RPDO1 COB-ID 0x200 + node 2
    (1, "4000180100000000", "4300180181010000"),  # TPDO1 COB-ID 0x181
    (1, "40001a0200000000", "43001a0220006460"),  # TPDO1 mapping entry 2: 0x6064 sub 0, 32 bit
    (1, "4060600000000000", "4f60600000000000"),  # modes of operation 0
])
def test_upload(node: int, req: str, reply: str) -> None:
    with Rig() as rig:
        rig.start()
        assert exchange(rig, node, req) == reply


def test_download_then_upload() -> None:
    with Rig() as rig:
        rig.start()
        assert exchange(rig, 1, "2f6060000a000000") == "6060600000000000"
        assert exchange(rig, 1, "4061600000000000") == "4f6160000a000000"  # display follows
        assert exchange(rig, 1, "2b72600010270000") == "6072600000000000"  # max torque 10000 permille
        assert exchange(rig, 1, "4072600000000000") == "4b72600010270000"
        assert exchange(rig, 2, "2b17100064000000") == "6017100000000000"  # heartbeat 100 ms
        assert exchange(rig, 2, "4017100000000000") == "4b17100064000000"
        assert exchange(rig, 1, "4017100000000000") == "4b17100000000000"  # node 1 unchanged


@pytest.mark.parametrize(("req", "reply", "why"), [
    ("4000200000000000", "8000200000000206", "no such object"),
    ("2f00200000000000", "8000200000000206", "no such object (write)"),
    ("4018100500000000", "8018100511000906", "no such subindex"),
    ("2b41600037020000", "8041600002000106", "write to read-only"),
    ("2300100001000000", "8000100002000106", "write to a constant"),
    ("2b60600000000000", "8060600010000706", "2 bytes for an i8"),
    ("2f40600000000000", "8040600010000706", "1 byte for a u16"),
    ("2b72600040900000", "8072600030000906", "max torque above 32767"),
    ("2376600000000000", "8076600030000906", "rated torque 0"),
    ("2f60600003000000", "8060600030000906", "mode 3 not supported"),
    ("2f001802fc000000", "8000180230000906", "TPDO transmission type 0xFC (RTR only): not supported"),
    ("2f001802f1000000", "8000180230000906", "TPDO transmission type 0xF1: reserved"),
    ("2100100004000000", "8000100002000106", "segmented download to a constant"),
    ("6000100000000000", "8000100001000405", "upload segment without a transfer in progress"),
    ("0000100000000000", "8000100001000405", "download segment without a transfer in progress"),
    ("e000100000000000", "8000100001000405", "block transfer: not supported"),
])
def test_abort(req: str, reply: str, why: str) -> None:
    with Rig() as rig:
        rig.start()
        assert exchange(rig, 1, req) == reply, why


def test_wrong_dlc_is_bad_command() -> None:
    with Rig() as rig:
        rig.start()
        frames = rig.send(codec.Frame(0x601, bytes.fromhex("40416000")))
        assert frames == [codec.Frame(0x581, bytes.fromhex("8041600001000405"))]


def test_mode_change_refused_while_enabled() -> None:
    with Rig() as rig:
        rig.start()
        rig.enable_cst()
        assert exchange(rig, 1, "2f60600000000000") == "8060600022000008"
        assert exchange(rig, 1, "2376600010270000") == "8076600022000008"  # rated torque locked too
        assert exchange(rig, 1, "4060600000000000") == "4f6060000a000000"
        rig.write(1, 0x6040, 0, b"\x07\x00")  # disable operation: the mode may change again
        assert exchange(rig, 1, "2f60600000000000") == "6060600000000000"


def test_pdo_configuration_only_in_pre_operational() -> None:
    with Rig() as rig:
        rig.start()
        # the CiA 301 sequence: PDO invalid, mapping disabled, entries, count, transmission type, PDO valid
        assert exchange(rig, 1, "2300180181010080") == "6000180100000000"
        assert exchange(rig, 1, "2f001a0000000000") == "60001a0000000000"
        for i, entry in enumerate(TPDO1_MAPPING, start=1):
            req = codec.make_sdo_download(1, 0x1A00, i, entry.to_bytes(4, "little"))
            assert exchange(rig, 1, req.data.hex()) == f"60001a0{i}00000000"
        assert exchange(rig, 1, "2f001a0003000000") == "60001a0000000000"
        assert exchange(rig, 1, "23001a0110004160") == "80001a0143000406"  # mapping enabled: edit refused
        assert exchange(rig, 1, "2f00180201000000") == "6000180200000000"
        assert exchange(rig, 1, "2300180181010000") == "6000180100000000"
        assert exchange(rig, 1, "2f001a0000000000") == "80001a0043000406"  # PDO valid: mapping locked
        rig.nmt(NmtCommand.START)
        assert exchange(rig, 1, "2300180181010080") == "8000180122000008"  # operational: refused


def test_client_abort_gets_no_answer_and_stopped_node_is_silent() -> None:
    with Rig() as rig:
        rig.start()
        assert rig.send(codec.make_sdo_abort(1, 0x6040, 0, 0x08000000, server=False)) == []
        rig.nmt(NmtCommand.STOP, 1)
        assert rig.send(codec.make_sdo_upload_request(1, 0x6041, 0)) == []
        assert exchange(rig, 2, "4041600000000000") == "4b41600040020000"
