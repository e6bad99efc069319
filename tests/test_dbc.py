"""The DBC of the cyclic frames (drivers.dbc): cantools reads it, and decodes every frame as our decoder does and as
the master converts (counts → rad, ‰ → N·m), bit for bit; configs/drive.dbc is the one of configs/paper.yaml."""

from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.dbc import FrameDecoder, FrameSpec, drive_frames, render_dbc
from drivers.od import MAPPABLE
from drivers.settings import PdoConfig, PdoMapping
from drivers.units import AxisScale
from hil.cli.export import dbc_text

ROOT = Path(__file__).resolve().parent.parent
MOTOR = AxisScale(1 << 23, 2.0, 10.0)
LOAD = AxisScale(1 << 20, 0.37, 1.0, -1, 0.25)  # another resolution, direction −1, an offset, an odd rated torque
FRAMES = drive_frames([("motor", 3, MOTOR), ("load", 17, LOAD)])
DB = cantools.database.load_string(render_dbc(FRAMES, "test"), database_format="dbc")
DECODER = FrameDecoder(FRAMES)


def test_the_frames_and_their_identifiers() -> None:
    ids = {f.name: f.can_id for f in FRAMES}
    assert ids == {"NMT": 0x000, "SYNC": 0x080, "EMCY_motor": 0x083, "EMCY_load": 0x091, "TPDO1_motor": 0x183,
                   "TPDO1_load": 0x191, "RPDO1_motor": 0x203, "RPDO1_load": 0x211, "HEARTBEAT_motor": 0x703,
                   "HEARTBEAT_load": 0x711}
    assert {m.name: (m.frame_id, m.length) for m in DB.messages} == {f.name: (f.can_id, f.dlc) for f in FRAMES}
    tpdo = DB.get_message_by_name("TPDO1_load")
    assert [(s.name, s.start, s.length, s.is_signed, s.unit) for s in tpdo.signals] == [
        ("statusword", 0, 16, False, None), ("position_actual", 16, 32, True, "rad"),
        ("torque_actual", 48, 16, True, "N*m")]
    assert tpdo.senders == ["load"] and DB.get_message_by_name("RPDO1_load").receivers == {"load"}
    assert all(FrameSpec.from_dict(f.to_dict()) == f for f in FRAMES)  # what the writer process is handed


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([f for f in FRAMES if f.dlc]), st.data())
def test_our_decoder_is_cantools(frame: FrameSpec, data: st.DataObject) -> None:
    payload = data.draw(st.binary(min_size=frame.dlc, max_size=frame.dlc))
    got = DECODER.decode(frame.can_id, payload)
    assert got is not None and got[0] == frame
    want = DB.decode_message(frame.can_id, payload, decode_choices=False)
    assert got[1].keys() == want.keys()
    for name, value in got[1].items():
        assert value == want[name] and type(value) is type(want[name]), (frame.name, name, value, want[name])


@settings(max_examples=200, deadline=None)
@given(st.integers(-(2**31), 2**31 - 1), st.integers(-32768, 32767), st.integers(0, 65535))
def test_tpdo1_decodes_to_the_masters_si_values(counts: int, permille: int, statusword: int) -> None:
    """Position and torque as the master computes them, bit for bit, for a power-of-two resolution."""
    payload = struct.pack("<Hih", statusword, counts, permille)
    for name, scale in (("motor", MOTOR), ("load", LOAD)):
        msg = DB.get_message_by_name(f"TPDO1_{name}")
        d = msg.decode(payload)
        assert d["position_actual"] == scale.counts_to_rad(counts)
        assert d["torque_actual"] == scale.permille_to_torque(permille)
        assert d["statusword"] == statusword
        assert msg.decode(payload, scaling=False)["position_actual"] == counts


def test_another_pdo_mapping_gives_its_frames() -> None:
    """drives.pdo on RPDO2 and TPDO3 (another order, velocity actual): their COB-IDs, layout and SI signals."""
    pdo = PdoConfig(PdoMapping(2, (MAPPABLE["target_torque"], MAPPABLE["controlword"])),
                    PdoMapping(3, (MAPPABLE["velocity_actual"], MAPPABLE["position_actual"])))
    frames = drive_frames([("motor", 3, MOTOR), ("load", 17, LOAD)], pdo)
    db = cantools.database.load_string(render_dbc(frames, "other"), database_format="dbc")
    rpdo, tpdo = db.get_message_by_name("RPDO2_load"), db.get_message_by_name("TPDO3_load")
    assert (rpdo.frame_id, rpdo.length, tpdo.frame_id, tpdo.length) == (0x311, 4, 0x391, 8)
    assert [(s.name, s.start) for s in tpdo.signals] == [("velocity_actual", 0), ("position_actual", 32)]
    payload = struct.pack("<ii", -1000, 12345)
    d = tpdo.decode(payload)
    assert d == {"velocity_actual": -1000 * LOAD.rad_per_count, "position_actual": LOAD.counts_to_rad(12345)}
    assert rpdo.decode(struct.pack("<hH", -250, 0x0F)) == {"target_torque": LOAD.permille_to_torque(-250),
                                                           "controlword": 0x0F}
    assert "TPDO1_load" not in {m.name for m in db.messages}


def test_wrong_dlc_and_unknown_ids_are_not_decoded() -> None:
    assert DECODER.decode(0x183, bytes(7)) is None and DECODER.decode(0x5FF, bytes(8)) is None


def test_shipped_dbc_is_the_one_of_the_default_configuration() -> None:
    text, n = dbc_text(ROOT / "configs" / "paper.yaml")
    assert (ROOT / "configs" / "drive.dbc").read_text() == text and n == 10
    db = cantools.database.load_file(ROOT / "configs" / "drive.dbc")
    heartbeat = db.get_message_by_name("HEARTBEAT_motor")
    assert heartbeat.decode(b"\x05") == {"nmt_state": "operational"}


def test_cli_export(tmp_path: Path) -> None:
    out = tmp_path / "x.dbc"
    cmd = [sys.executable, "-m", "hil.cli", "export", "dbc", "--config", str(ROOT / "configs" / "paper.yaml")]
    proc = subprocess.run([*cmd, "--output", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == f"DBC: {out} (10 messages)"
    assert out.read_text() == (ROOT / "configs" / "drive.dbc").read_text()
    proc = subprocess.run([*cmd, "--output", str(tmp_path / "no" / "x.dbc")], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and "--output: directory" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("bad", ["motor: {node_id: 1", "drives: 3"])
def test_cli_export_bad_config(tmp_path: Path, bad: str) -> None:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(bad)
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "export", "dbc", "--config", str(cfg)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "bad.yaml" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
