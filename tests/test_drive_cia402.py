"""Every CiA 402 transition of the emulated drive, table-driven, with exact statusword values."""

from __future__ import annotations

import pytest

from drivers import codec
from drivers.codec import Cia402State as S
from drivers.codec import NmtCommand
from sim_plant import cia402
from tests.drive_master import Rig

# Controlwords that bring a fresh drive (switch on disabled) into each state, via SDO writes of 0x6040.
PATH = {
    S.SWITCH_ON_DISABLED: (),
    S.READY_TO_SWITCH_ON: (0x06,),
    S.SWITCHED_ON: (0x06, 0x07),
    S.OPERATION_ENABLED: (0x06, 0x07, 0x0F),
    S.QUICK_STOP_ACTIVE: (0x06, 0x07, 0x0F, 0x02),
}
STATUSWORD = {
    S.SWITCH_ON_DISABLED: 0x0240, S.READY_TO_SWITCH_ON: 0x0231, S.SWITCHED_ON: 0x0233,
    S.OPERATION_ENABLED: 0x0237, S.QUICK_STOP_ACTIVE: 0x0217, S.FAULT_REACTION_ACTIVE: 0x021F, S.FAULT: 0x0208,
}

# (transition, from, controlword, to)
TABLE = [
    ("2 shutdown", S.SWITCH_ON_DISABLED, 0x06, S.READY_TO_SWITCH_ON),
    ("3 switch on", S.READY_TO_SWITCH_ON, 0x07, S.SWITCHED_ON),
    ("3+4 switch on + enable", S.READY_TO_SWITCH_ON, 0x0F, S.OPERATION_ENABLED),
    ("4 enable operation", S.SWITCHED_ON, 0x0F, S.OPERATION_ENABLED),
    ("5 disable operation", S.OPERATION_ENABLED, 0x07, S.SWITCHED_ON),
    ("6 shutdown", S.SWITCHED_ON, 0x06, S.READY_TO_SWITCH_ON),
    ("7 disable voltage", S.READY_TO_SWITCH_ON, 0x00, S.SWITCH_ON_DISABLED),
    ("7 quick stop", S.READY_TO_SWITCH_ON, 0x02, S.SWITCH_ON_DISABLED),
    ("8 shutdown", S.OPERATION_ENABLED, 0x06, S.READY_TO_SWITCH_ON),
    ("9 disable voltage", S.OPERATION_ENABLED, 0x00, S.SWITCH_ON_DISABLED),
    ("10 disable voltage", S.SWITCHED_ON, 0x00, S.SWITCH_ON_DISABLED),
    ("10 quick stop", S.SWITCHED_ON, 0x02, S.SWITCH_ON_DISABLED),
    ("11 quick stop", S.OPERATION_ENABLED, 0x02, S.QUICK_STOP_ACTIVE),
    ("12 disable voltage", S.QUICK_STOP_ACTIVE, 0x00, S.SWITCH_ON_DISABLED),
    ("16 enable operation", S.QUICK_STOP_ACTIVE, 0x0F, S.OPERATION_ENABLED),
    ("no-op: switch on from disabled", S.SWITCH_ON_DISABLED, 0x07, S.SWITCH_ON_DISABLED),
    ("no-op: enable from disabled", S.SWITCH_ON_DISABLED, 0x0F, S.SWITCH_ON_DISABLED),
    ("no-op: shutdown in quick stop", S.QUICK_STOP_ACTIVE, 0x06, S.QUICK_STOP_ACTIVE),
    ("no-op: fault reset bit outside fault", S.OPERATION_ENABLED, 0x8F, S.OPERATION_ENABLED),
    ("no-op: bits 4-6, 8-15 ignored", S.SWITCHED_ON, 0xFF7F, S.OPERATION_ENABLED),
]


@pytest.mark.parametrize(("name", "start", "cw", "end"), TABLE, ids=[row[0] for row in TABLE])
def test_transition_by_sdo(name: str, start: S, cw: int, end: S) -> None:
    with Rig() as rig:
        rig.start()
        for step in PATH[start]:
            rig.write(1, 0x6040, 0, step.to_bytes(2, "little"))
        assert rig.statusword(1) == STATUSWORD[start]
        reply = rig.write(1, 0x6040, 0, cw.to_bytes(2, "little"))
        assert reply.data == bytes.fromhex("6040600000000000")
        assert rig.read(1, 0x6041) == codec.Frame(0x581, bytes([0x4B, 0x41, 0x60, 0]) + STATUSWORD[end].to_bytes(
            2, "little") + b"\x00\x00")
        assert rig.statusword(2) == STATUSWORD[S.SWITCH_ON_DISABLED]  # the other node is untouched


@pytest.mark.parametrize(("name", "start", "cw", "end"), TABLE, ids=[row[0] for row in TABLE])
def test_transition_by_rpdo_applies_on_next_sync(name: str, start: S, cw: int, end: S) -> None:
    with Rig() as rig:
        rig.start()
        rig.nmt(NmtCommand.START)
        for step in PATH[start]:
            rig.write(1, 0x6040, 0, step.to_bytes(2, "little"))
        rig.send(codec.make_rpdo1(1, cw, 0))
        assert rig.statusword(1) == STATUSWORD[start]  # not yet: synchronous RPDO
        (first,) = [t for t in (codec.parse_tpdo1(f.data) for f in rig.sync() if f.arbitration_id == 0x181)]
        assert first.statusword == STATUSWORD[start]  # TPDO sampled before the command is activated
        assert rig.statusword(1) == STATUSWORD[end]


def test_fault_reaction_fault_and_reset() -> None:
    """13/14 via an injected EMCY, 15 only on the rising edge of bit 7."""
    with Rig(faults=["emcy:node=1,at=0.002,code=0x4210"]) as rig:
        rig.start()
        rig.nmt(NmtCommand.START)
        rig.write(1, 0x6040, 0, b"\x80\x00")  # bit 7 set outside fault: nothing
        frames = rig.sync()  # t = 1 ms
        assert [f.arbitration_id for f in frames] == [0x181, 0x182]
        frames = rig.sync()  # t = 2 ms: fault
        assert frames[0] == codec.Frame(0x081, bytes.fromhex("1042090000000000"))  # temperature + generic
        assert codec.parse_tpdo1(frames[1].data).statusword == STATUSWORD[S.FAULT_REACTION_ACTIVE]
        assert rig.statusword(1) == STATUSWORD[S.FAULT]
        assert rig.read(1, 0x1001).data[4] == 0x09
        rig.write(1, 0x6040, 0, b"\x80\x00")  # bit 7 already high: no edge
        assert rig.statusword(1) == STATUSWORD[S.FAULT]
        rig.write(1, 0x6040, 0, b"\x00\x00")
        assert rig.statusword(1) == STATUSWORD[S.FAULT]  # other commands do nothing in fault
        frames = rig.send(codec.make_sdo_download(1, 0x6040, 0, b"\x80\x00"))
        assert frames[0] == codec.Frame(0x081, bytes(8))  # EMCY "error reset"
        assert frames[1].data[0] == 0x60
        assert rig.statusword(1) == STATUSWORD[S.SWITCH_ON_DISABLED]
        assert rig.read(1, 0x1001).data[4] == 0


def test_boot_in_fault() -> None:
    with Rig(faults=["boot_in_fault:node=2"]) as rig:
        frames = rig.start()
        assert frames == [codec.Frame(0x701, b"\x00"), codec.Frame(0x702, b"\x00"),
                          codec.Frame(0x082, bytes.fromhex("0050010000000000"))]
        assert rig.statusword(2) == STATUSWORD[S.FAULT]
        rig.write(2, 0x6040, 0, b"\x80\x00")
        assert rig.statusword(2) == STATUSWORD[S.SWITCH_ON_DISABLED]


@pytest.mark.parametrize(("cw", "command"), [
    (0x0000, cia402.Command.DISABLE_VOLTAGE), (0x0004, cia402.Command.DISABLE_VOLTAGE),
    (0x0002, cia402.Command.QUICK_STOP), (0x000B, cia402.Command.QUICK_STOP),
    (0x0006, cia402.Command.SHUTDOWN), (0x000E, cia402.Command.SHUTDOWN),
    (0x0007, cia402.Command.SWITCH_ON), (0x000F, cia402.Command.ENABLE_OPERATION),
    (0x0087, cia402.Command.NONE), (0x0080, cia402.Command.NONE),
])
def test_decode_command(cw: int, command: cia402.Command) -> None:
    assert cia402.decode_command(cw) is command


def test_statusword_matches_reference_masks() -> None:
    for state, sw in STATUSWORD.items():
        assert cia402.statusword(state) == sw
        assert codec.decode_statusword(sw) is state
