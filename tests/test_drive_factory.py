"""The emulated drive with ``drive_profile: cia402_default``: every factory default and quirk, in exact bytes, and the
CiA 301 PDO configuration rules (both profiles)."""

from __future__ import annotations

import pytest

from drivers import codec
from drivers.codec import Frame, NmtCommand
from drivers.od import DriveProfile
from tests.drive_master import Rig

FACTORY = DriveProfile.CIA402_DEFAULT
MS = 1_000_000


def sdo(rig: Rig, node: int, request: str) -> str:
    """Send one SDO request (hex) to ``node``; the hex of its answer (other frames land in ``rig.other``)."""
    frames = rig.send(Frame(0x600 + node, bytes.fromhex(request)))
    (reply,) = [f for f in frames if f.arbitration_id == 0x580 + node]
    rig.other = [f for f in frames if f is not reply]
    return reply.data.hex(" ")


def test_no_boot_up_at_start_until_reset() -> None:
    """Powered long before the master: silent (no heartbeat either), until an NMT reset communication."""
    with Rig(profile=FACTORY) as rig:
        assert rig.start() == []
        assert rig.advance(1000 * MS) == []
        assert rig.nmt(NmtCommand.RESET_COMMUNICATION) == [Frame(0x701, b"\x00"), Frame(0x702, b"\x00")]


@pytest.mark.parametrize(("request_", "answer"), [
    ("40 41 60 00 00 00 00 00", "42 41 60 00 40 02 00 00"),  # statusword, size not indicated
    ("40 00 10 00 00 00 00 00", "42 00 10 00 92 01 02 00"),  # device type
    ("40 17 10 00 00 00 00 00", "42 17 10 00 00 00 00 00"),  # no heartbeat
    ("40 8f 60 01 00 00 00 00", "80 8f 60 01 00 00 02 06"),  # no 0x608F
    ("40 c2 60 02 00 00 00 00", "42 c2 60 02 fd 00 00 00"),  # interpolation period index -3
    ("40 00 18 01 00 00 00 00", "42 00 18 01 81 01 00 00"),  # TPDO1 valid on 0x181
    ("40 00 18 02 00 00 00 00", "42 00 18 02 ff 00 00 00"),  # ... sent on change
    ("40 00 1a 00 00 00 00 00", "42 00 1a 00 01 00 00 00"),  # ... statusword only
    ("40 01 18 01 00 00 00 00", "42 01 18 01 81 02 00 00"),  # TPDO2 valid on 0x281
    ("40 01 18 02 00 00 00 00", "42 01 18 02 01 00 00 00"),  # ... every SYNC
    ("40 01 1a 01 00 00 00 00", "42 01 1a 01 20 00 64 60"),  # ... position actual
    ("40 00 16 00 00 00 00 00", "42 00 16 00 01 00 00 00"),  # RPDO1: controlword only
    ("40 08 10 00 00 00 00 00", "41 08 10 00 2a 00 00 00"),  # device name: 42 bytes, segmented
])
def test_factory_dictionary(request_: str, answer: str) -> None:
    with Rig(profile=FACTORY) as rig:
        rig.start()
        assert sdo(rig, 1, request_) == answer


def test_device_name_is_uploaded_in_segments() -> None:
    with Rig(profile=FACTORY) as rig:
        rig.start()
        assert sdo(rig, 2, "40 08 10 00 00 00 00 00") == "41 08 10 00 2a 00 00 00"
        text = b""
        for i in range(6):
            seg = bytes.fromhex(sdo(rig, 2, f"{0x60 | (i & 1) << 4:02x} 00 00 00 00 00 00 00"))
            assert seg[0] >> 4 & 1 == i & 1 and bool(seg[0] & 1) == (i == 5)
            text += seg[1:8 - (seg[0] >> 1 & 7)]
        assert text == b"sim_plant CiA 402 drive (factory defaults)"
        assert sdo(rig, 2, "70 00 00 00 00 00 00 00") == "80 00 00 00 01 00 04 05"  # transfer over: bad command


def test_mode_display_lags_the_mode() -> None:
    with Rig(profile=FACTORY) as rig:
        rig.start()
        assert sdo(rig, 1, "2f 60 60 00 0a 00 00 00") == "60 60 60 00 00 00 00 00"
        assert sdo(rig, 1, "40 61 60 00 00 00 00 00") == "42 61 60 00 00 00 00 00"
        rig.advance(7 * MS)
        assert sdo(rig, 1, "40 61 60 00 00 00 00 00") == "42 61 60 00 00 00 00 00"
        rig.advance(1 * MS)
        assert sdo(rig, 1, "40 61 60 00 00 00 00 00") == "42 61 60 00 0a 00 00 00"


def test_enabling_transitions_take_milliseconds_disabling_ones_do_not() -> None:
    with Rig(profile=FACTORY) as rig:
        rig.start()
        assert sdo(rig, 1, "2b 40 60 00 06 00 00 00") == "60 40 60 00 00 00 00 00"
        assert rig.statusword(1) == 0x0240
        rig.advance(4 * MS)
        assert rig.statusword(1) == 0x0231
        sdo(rig, 1, "2b 40 60 00 0f 00 00 00")  # 3 + 4 at once, 4 ms later
        rig.advance(4 * MS)
        assert rig.statusword(1) == 0x0237  # mode 0: enabling is allowed
        sdo(rig, 1, "2b 40 60 00 00 00 00 00")  # disable voltage: at once
        assert rig.statusword(1) == 0x0240


def test_cst_without_cycle_period_faults_on_enable() -> None:
    with Rig(profile=FACTORY) as rig:
        rig.start()
        sdo(rig, 1, "2f 60 60 00 0a 00 00 00")
        rig.advance(8 * MS)
        for cw in ("06", "07", "0f"):
            sdo(rig, 1, f"2b 40 60 00 {cw} 00 00 00")
            frames = rig.advance(4 * MS)
        assert frames == [Frame(0x081, bytes.fromhex("2063010000000000"))]  # parameter error, generic
        assert rig.statusword(1) == 0x021F  # fault reaction active
        sdo(rig, 2, "23 06 10 00 e8 03 00 00")  # node 2: 0x1006 = 1000 us first
        sdo(rig, 2, "2f 60 60 00 0a 00 00 00")
        rig.advance(8 * MS)
        for cw in ("06", "07", "0f"):
            sdo(rig, 2, f"2b 40 60 00 {cw} 00 00 00")
            assert [f for f in rig.advance(4 * MS) if f.arbitration_id == 0x082] == []
        assert rig.statusword(2) == 0x0237


def configure_cst(rig: Rig, node: int) -> None:
    """The CiA 301 procedure for RPDO1 / TPDO1 = the CST mapping, TPDO2 disabled; answers all 0x60."""
    n, t = f"{node:02x}", f"{0x80 + node:02x}"
    for req in (f"23 00 14 01 {n} 02 00 80", "2f 00 16 00 00 00 00 00", "23 00 16 01 10 00 40 60",
                "23 00 16 02 10 00 71 60", "2f 00 16 00 02 00 00 00", "2f 00 14 02 01 00 00 00",
                f"23 00 14 01 {n} 02 00 00",
                f"23 00 18 01 {t} 01 00 80", "2f 00 1a 00 00 00 00 00", "23 00 1a 01 10 00 41 60",
                "23 00 1a 02 20 00 64 60", "23 00 1a 03 10 00 77 60", "2f 00 1a 00 03 00 00 00",
                "2f 00 18 02 01 00 00 00", f"23 00 18 01 {t} 01 00 00",
                f"23 01 18 01 {t} 02 00 80"):
        assert sdo(rig, node, req)[:2] == "60", req


def test_factory_tpdos_before_and_after_configuration() -> None:
    with Rig(profile=FACTORY) as rig:
        rig.start()
        assert rig.nmt(NmtCommand.START, 1) == [Frame(0x181, bytes.fromhex("4002"))]  # sent on entering
        frames = rig.sync()
        assert [f.arbitration_id for f in frames] == [0x281]  # position every SYNC; the statusword did not change
        assert len(frames[0].data) == 4
        rig.nmt(NmtCommand.ENTER_PRE_OPERATIONAL, 1)
        configure_cst(rig, 1)
        sdo(rig, 1, "23 06 10 00 e8 03 00 00")
        sdo(rig, 1, "2f 60 60 00 0a 00 00 00")
        rig.nmt(NmtCommand.START, 1)
        for cw in (0x06, 0x07, 0x0F):  # by the configured RPDO1, applied at the SYNC, taking effect 4 ms later
            rig.send(codec.make_rpdo1(1, cw, 0))
            rig.sync()
            rig.advance(4 * MS)
        sync = rig.sync()
        assert [f.arbitration_id for f in sync] == [0x181]
        assert codec.parse_tpdo1(sync[0].data).statusword == 0x0237


def test_manufacturer_bits_change_while_running() -> None:
    with Rig(profile=FACTORY) as rig:
        rig.start()
        rig.nmt(NmtCommand.START, 2)
        words = set()
        for _ in range(130):
            rig.sync()
            words.add(rig.statusword(2))
        assert words == {0x0240, 0x4240, 0x8240, 0xC240}  # bits 14, 15 count SYNCs; the state decodes the same


@pytest.mark.parametrize("profile", list(DriveProfile))
@pytest.mark.parametrize(("steps", "answer", "why"), [
    (["2f 00 1a 00 00 00 00 00"], "80 00 1a 00 43 00 04 06", "mapping count while the PDO is valid"),
    (["23 00 18 01 81 01 00 80", "23 00 1a 01 10 00 41 60"], "80 00 1a 01 43 00 04 06",
     "entry while the count is not 0"),
    (["23 00 14 01 {n} 02 00 80", "2f 00 16 00 00 00 00 00", "23 00 16 01 10 00 41 60"], "80 00 16 01 41 00 04 06",
     "a read-only object in an RPDO"),
    (["23 00 18 01 81 01 00 80", "2f 00 1a 00 00 00 00 00", "23 00 1a 01 10 00 ff 60"], "80 00 1a 01 00 00 02 06",
     "an object the drive does not have"),
    (["23 00 18 01 81 01 00 80", "2f 00 1a 00 00 00 00 00", "23 00 1a 01 08 00 41 60"], "80 00 1a 01 41 00 04 06",
     "a wrong bit length"),
    (["23 00 18 01 81 01 00 80", "2f 00 1a 00 00 00 00 00", "23 00 1a 01 20 00 64 60", "23 00 1a 02 20 00 6c 60",
      "23 00 1a 03 10 00 41 60", "2f 00 1a 00 03 00 00 00"], "80 00 1a 00 42 00 04 06", "80 bits"),
    (["23 00 18 01 82 01 00 00"], "80 00 18 01 30 00 09 06", "a new COB-ID for a valid PDO"),
    (["23 00 18 01 81 01 00 a0"], "80 00 18 01 30 00 09 06", "an extended (29-bit) COB-ID"),
])
def test_pdo_configuration_order_is_enforced(profile: DriveProfile, steps: list[str], answer: str, why: str) -> None:
    with Rig(profile=profile) as rig:
        rig.start()
        *before, last = [s.replace("{n}", "01") for s in steps]
        for req in before:
            assert sdo(rig, 1, req)[:2] == "60", (why, req)
        assert sdo(rig, 1, last) == answer, why
