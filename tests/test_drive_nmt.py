"""NMT slave and heartbeat producer of the emulated drives."""

from __future__ import annotations

import pytest

from drivers import codec
from drivers.codec import Frame, NmtCommand
from tests.drive_master import Rig

MS = 1_000_000


def test_boot_up_then_pre_operational() -> None:
    with Rig() as rig:
        assert rig.start() == [Frame(0x701, b"\x00"), Frame(0x702, b"\x00")]
        assert rig.sync() == []  # pre-operational: no TPDO
        assert rig.advance(10_000 * MS) == []  # heartbeat off (0x1017 = 0)


# (command, addressed node, state byte of node 1 and of node 2 afterwards)
NMT_TABLE = [
    (NmtCommand.START, 0, 0x05, 0x05),
    (NmtCommand.START, 1, 0x05, 0x7F),
    (NmtCommand.STOP, 2, 0x7F, 0x04),
    (NmtCommand.STOP, 0, 0x04, 0x04),
    (NmtCommand.ENTER_PRE_OPERATIONAL, 0, 0x7F, 0x7F),
    (NmtCommand.START, 3, 0x7F, 0x7F),  # another node
]


@pytest.mark.parametrize(("command", "node", "s1", "s2"), NMT_TABLE)
def test_nmt_states_in_heartbeat(command: NmtCommand, node: int, s1: int, s2: int) -> None:
    with Rig() as rig:
        rig.start()
        for n in (1, 2):
            rig.write(n, 0x1017, 0, (20).to_bytes(2, "little"))
        assert rig.nmt(command, node) == []
        assert rig.advance(20 * MS) == [Frame(0x701, bytes([s1])), Frame(0x702, bytes([s2]))]
        tpdo = {f.arbitration_id for f in rig.sync()}
        assert tpdo == {0x180 + n for n, s in ((1, s1), (2, s2)) if s == 0x05}


def test_heartbeat_period_and_restart_on_write() -> None:
    with Rig() as rig:
        rig.start()
        rig.write(1, 0x1017, 0, (100).to_bytes(2, "little"))
        assert rig.advance(99 * MS) == []
        assert rig.advance(1 * MS) == [Frame(0x701, b"\x7f")]
        assert rig.advance(99 * MS) == []
        assert rig.advance(1 * MS) == [Frame(0x701, b"\x7f")]
        assert rig.emu.next_deadline_ns() == rig.now + 100 * MS
        rig.write(1, 0x1017, 0, b"\x00\x00")  # off
        assert rig.emu.next_deadline_ns() is None
        assert rig.advance(1000 * MS) == []


def test_heartbeat_does_not_burst_after_a_stall() -> None:
    with Rig() as rig:
        rig.start()
        rig.write(2, 0x1017, 0, (10).to_bytes(2, "little"))
        assert rig.advance(1000 * MS) == [Frame(0x702, b"\x7f")]
        assert rig.emu.next_deadline_ns() == rig.now + 10 * MS


@pytest.mark.parametrize("command", [NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION])
def test_resets(command: NmtCommand) -> None:
    with Rig() as rig:
        rig.start()
        rig.write(1, 0x1017, 0, (50).to_bytes(2, "little"))
        rig.write(1, 0x6060, 0, b"\x0a")
        rig.write(1, 0x6040, 0, b"\x06\x00")
        rig.nmt(NmtCommand.START)
        assert rig.nmt(command, 1) == [Frame(0x701, b"\x00")]  # boot-up
        assert rig.read(1, 0x1017).data.hex() == "4b17100000000000"  # communication objects: defaults
        application_kept = command is NmtCommand.RESET_COMMUNICATION
        assert rig.read(1, 0x6060).data[4] == (10 if application_kept else 0)
        assert rig.statusword(1) == (0x0231 if application_kept else 0x0240)
        assert {f.arbitration_id for f in rig.sync()} == {0x182}  # node 1 back in pre-operational


def test_leaving_operational_while_enabled_faults() -> None:
    with Rig() as rig:
        rig.start()
        rig.enable_cst()
        frames = rig.nmt(NmtCommand.ENTER_PRE_OPERATIONAL, 1)
        assert frames == [Frame(0x081, bytes.fromhex("0081110000000000"))]  # communication error
        assert rig.statusword(1) == 0x021F
        rig.sync()
        assert rig.statusword(1) == 0x0208
        assert rig.statusword(2) == 0x0237


def test_no_emcy_in_stopped() -> None:
    with Rig() as rig:
        rig.start()
        rig.enable_cst()
        assert rig.nmt(NmtCommand.STOP, 2) == []  # the fault happens, but stopped nodes send no EMCY
        rig.nmt(NmtCommand.ENTER_PRE_OPERATIONAL, 2)
        assert rig.statusword(2) == 0x021F


def test_malformed_nmt_ignored() -> None:
    with Rig() as rig:
        rig.start()
        assert rig.send(Frame(0x000, b"\x01")) == []
        assert rig.send(Frame(0x000, b"\x55\x00")) == []
        assert rig.sync() == []
        assert codec.parse_heartbeat(rig.send(codec.make_nmt(NmtCommand.RESET_NODE, 2))[0].data) == 0
