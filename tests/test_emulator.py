"""The emulator around the plant: truth log, modes, fault injection, the serve loop in a thread."""

from __future__ import annotations

import itertools
import json
import math
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader

from drivers import codec
from drivers.codec import Frame, NmtCommand
from hil.config import EmulatorMode
from hil.config.faults import UNLIMITED, FaultKind, FaultSpec, parse_fault
from hil.log.columns import decode_columns
from hil.log.truth import FIELDS
from observer.errors import ConfigError
from sim_plant.emulator import Emulator
from sim_plant.plant import Plant
from tests.drive_master import Rig, paper_config, tpdos
from tests.reference import radau_step_deflection
from tests.scoring_ref import read_truth

COUNTS = 2**23 / (2 * math.pi)


def pd_run(rig: Rig, cycles: int) -> list[tuple[int, int]]:
    """A PD on motor position over the bus (the command sent after SYNC k uses TPDO k); returns the commands."""
    sent = []
    for k in range(cycles):
        frames = rig.sync()
        pos = tpdos(frames, 1)[0].position / COUNTS
        ref = 0.2 * math.sin(2 * math.pi * 2.0 * k * 1e-3)
        cmd = max(-5000, min(5000, round(1000 * (30 * (ref - pos)) / 2.0)))
        load = round(100 * math.sin(k * 0.01))
        sent.append((cmd, load))
        rig.send(codec.make_rpdo1(1, 0x0F, cmd), codec.make_rpdo1(2, 0x0F, load))
    return sent


def test_truth_log_records_the_delay_and_matches_an_independent_plant(tmp_path: Path) -> None:
    path = tmp_path / "truth.mcap"
    with Rig(truth_log=path) as rig:
        rig.start()
        rig.enable_cst()
        sent = pd_run(rig, 300)
    truth = read_truth(path)
    assert list(truth[0]) == [*FIELDS, "log_time"]
    assert len(truth) == 3 + 300
    assert [r["t"] for r in truth] == [1_000_000 * (k + 1) * 1e-9 for k in range(303)]  # plant time, lockstep
    assert {r["log_time"] for r in truth} == {rig.now}  # the run's clock at each SYNC (offset 0: the rig's ``now``)
    # The command sent after SYNC k (the record index 3 + k) is applied from SYNC k+1.
    for k, (cmd, load) in enumerate(sent):
        rec = truth[3 + k + 1] if 3 + k + 1 < len(truth) else None
        if rec is not None:
            assert rec["tau_m"] == cmd * (2.0 / 1000) and rec["tau_l"] == load * (2.0 / 1000)  # ‰ · N·m/‰
    assert truth[3]["tau_m"] == 0.0  # the first PD command is not applied at the SYNC it was computed on
    # Replaying the logged torques through a fresh plant reproduces the logged states exactly.
    plant = Plant(paper_config().plant)
    for prev, rec in itertools.pairwise(truth):
        plant.advance(1e-3, prev["tau_m"], prev["tau_l"])
        assert plant.state == (rec["theta_l"], rec["omega_l"], rec["theta_m"], rec["omega_m"])
    assert max(abs(r["theta_m"]) for r in truth) > 0.05  # it moved


def test_truth_log_format(tmp_path: Path) -> None:
    path = tmp_path / "fmt.mcap"
    with Rig(truth_log=path) as rig:
        rig.start()
        for _ in range(2):
            rig.advance(3_000_000)  # the run's clock moves 3 ms a SYNC; lockstep plant time 1 ms
            rig.sync()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert set(by_topic) == {"/plant/truth", "/plant/truth_columns"}
        channel = by_topic["/plant/truth"]
        schema = summary.schemas[channel.schema_id]
        assert (channel.topic, channel.message_encoding, schema.encoding) == ("/plant/truth", "json", "jsonschema")
        assert json.loads(schema.data)["required"] == list(FIELDS)
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        assert [(m.log_time, m.publish_time) for _s, _c, m in reader.iter_messages(topics=["/plant/truth"])] == [
            (3_000_000, 3_000_000), (6_000_000, 6_000_000)]  # the run's clock at the SYNC (offset 0 here)
        props = json.loads(schema.data)["properties"]
        assert props["theta_l"]["description"] == "true link angle at the SYNC [rad]"
        (_s, _c, block), = reader.iter_messages(topics=["/plant/truth_columns"])  # the last, partial block
        cols = decode_columns(block.data, FIELDS)
        assert cols["t_ns"].tolist() == [1_000_000, 2_000_000] and cols["t"].tolist() == [1e-3, 2e-3]  # plant time
        assert block.log_time == 6_000_000
        col_props = json.loads(summary.schemas[by_topic["/plant/truth_columns"].schema_id].data)["properties"]
        assert col_props["omega_l"]["description"].startswith("true link speed at the SYNC [rad/s]")
        assert col_props["t_ns"]["description"].startswith("plant time at the SYNC [ns]")


def test_velocity_actual_in_counts_per_second() -> None:
    with Rig() as rig:
        rig.start()
        rig.enable_cst()
        for _ in range(5):
            rig.send(codec.make_rpdo1(1, 0x0F, 1000), codec.make_rpdo1(2, 0x0F, 0))
            rig.sync()
        w_m = rig.emu.state[3]
        assert w_m > 0.1
        assert int.from_bytes(rig.read(1, 0x606C).data[4:8], "little", signed=True) == round(w_m * COUNTS)


def test_lockstep_is_deterministic(tmp_path: Path) -> None:
    logs = []
    for i in range(2):
        path = tmp_path / f"run{i}.mcap"
        with Rig(truth_log=path, faults=["drop_tpdo:node=2,fraction=0.0001"]) as rig:
            rig.start()
            rig.enable_cst()
            pd_run(rig, 100)
            time.sleep(0.01 * i)  # wall time differs, plant time does not
        logs.append(read_truth(path))
    assert logs[0] == logs[1]


def test_wall_clock_mode_counts_plant_time_on_the_sync_instants() -> None:
    with can.Bus(interface="virtual", channel="wall") as bus, \
            Emulator(paper_config(), bus, mode=EmulatorMode.WALL_CLOCK) as emu:
        emu.start(0)
        now = 0
        for step in (1_500_000, 700_000, 2_000_000):  # no bus timestamps: the handling times count
            now += step
            emu.handle(can.Message(arbitration_id=0x080, is_extended_id=False), now)
        assert emu.t_ns == 2_700_000  # from the first SYNC
        assert emu.plant.t == pytest.approx(2.7e-3 + 0.9e-3, abs=1e-15)  # the look-ahead: 0.9 of a period
        for stamp in (100.0, 100.0025, 100.0035):  # bus timestamps win over late handling; never mixed with them
            emu.handle(can.Message(timestamp=stamp, arbitration_id=0x080, is_extended_id=False), now)
        # the switch of clocks starts the count anew after the look-ahead already integrated (0.9 ms)
        assert emu.t_ns == 2_700_000 + 900_000 + 3_500_000
        assert emu.plant.t == pytest.approx(7.1e-3 + 0.9e-3, abs=1e-12)


def test_wall_clock_truth_is_the_plant_on_jittered_sync_instants(tmp_path: Path) -> None:
    """SYNCs with jittered bus timestamps (some early, some late by more than the look-ahead leaves): each truth
    record is the state at its SYNC's instant — checked period by period against scipy Radau from the previous
    record with the torque the truth says was applied."""
    path = tmp_path / "truth.mcap"
    p = paper_config().plant
    rng = np.random.default_rng(7)
    # bus clock: epoch seconds after those of the virtual bus's SYNCs of the bring-up
    stamps = time.time() + 10.0 + np.cumsum(1e-3 + rng.uniform(-300e-6, 300e-6, 60))
    with Rig(truth_log=path, mode=EmulatorMode.WALL_CLOCK) as rig:
        rig.start()
        rig.enable_cst()
        for k, stamp in enumerate(stamps):
            rig.send(codec.make_rpdo1(1, 0x0F, round(400 * math.sin(k / 7.0))), codec.make_rpdo1(2, 0x0F, 0))
            rig.emu.handle(can.Message(timestamp=float(stamp), arbitration_id=0x080, is_extended_id=False), rig.now)
            rig.received()
    rec = read_truth(path)[-len(stamps):]
    t = np.array([r["t"] for r in rec]) * 1e9  # plant time; log_time is the run's clock at the handling (issue 14)
    # plant time [ns] counted from a base instant, not summed: within a rounding of the instants' differences
    assert np.max(np.abs(np.diff(t) - np.diff(stamps) * 1e9)) <= 1.0
    worst = 0.0
    for a, b, h in zip(rec[:-1], rec[1:], np.diff(stamps), strict=True):
        x0 = np.array([a["theta_l"], a["omega_l"], a["theta_m"], a["omega_m"]])
        x1, _ = radau_step_deflection(p, x0, float(h), a["tau_m"], a["tau_l"], rtol=1e-12, atol=1e-15)
        got = np.array([b["theta_l"], b["omega_l"], b["theta_m"], b["omega_m"]])
        worst = max(worst, float(np.max(np.abs(got[[0, 2]] - x1[[0, 2]]))))
    assert any(abs(r["tau_m"]) > 0.1 for r in rec)  # the torque did act
    assert worst < 1e-9, worst


def test_rate_override_sets_the_lockstep_period() -> None:
    cfg = paper_config()
    with can.Bus(interface="virtual", channel="rate-test") as bus, Emulator(cfg, bus, rate=250.0) as emu:
        emu.handle(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False), 0)
        assert emu.t_ns == 4_000_000


def collect_tpdos(faults: list[str], syncs: int) -> tuple[Rig, list[list[Frame]]]:
    rig = Rig(faults=faults)
    rig.start()
    rig.nmt(NmtCommand.START)
    return rig, [rig.sync() for _ in range(syncs)]


def test_drop_and_duplicate_and_wrong_dlc() -> None:
    rig, per_sync = collect_tpdos(["drop_tpdo:node=2,at=0.003,count=2", "duplicate_tpdo:node=1,at=0.002",
                                   "wrong_dlc:node=1,at=0.004,count=2"], 6)
    rig.close()
    ids = [[f.arbitration_id for f in frames] for frames in per_sync]
    assert ids == [[0x181, 0x182], [0x181, 0x181, 0x182], [0x181], [0x181], [0x181, 0x182], [0x181, 0x182]]
    lengths = [[len(f.data) for f in frames if f.arbitration_id == 0x181] for frames in per_sync]
    assert lengths == [[8], [8, 8], [8], [7], [7], [8]]


def test_drop_fraction_is_seeded() -> None:
    rig, per_sync = collect_tpdos(["drop_tpdo:node=1,fraction=0.25"], 2000)
    rig.close()
    dropped = sum(1 for frames in per_sync if not any(f.arbitration_id == 0x181 for f in frames))
    assert 400 <= dropped <= 600
    assert all(any(f.arbitration_id == 0x182 for f in frames) for frames in per_sync)


def test_delay_tpdo() -> None:
    rig, per_sync = collect_tpdos(["delay_tpdo:node=1,us=800"], 1)
    assert [f.arbitration_id for f in per_sync[0]] == [0x182]
    assert rig.advance(799_999) == []
    assert [f.arbitration_id for f in rig.advance(1)] == [0x181]
    rig.close()


def test_silent_emcy_glitch_leave_enabled() -> None:
    with Rig(faults=["silent:node=1,at=0.004", "emcy:node=2,at=0.002,code=0x2300"]) as rig:
        rig.start()
        for n in (1, 2):
            rig.write(n, 0x1017, 0, (1).to_bytes(2, "little"))
        rig.nmt(NmtCommand.START)
        rig.sync()
        frames = rig.sync()
        assert Frame(0x082, bytes.fromhex("0023030000000000")) in frames  # current + generic
        rig.sync()
        assert {f.arbitration_id for f in rig.sync()} == {0x182}  # node 1 silent from t = 4 ms
        assert rig.advance(5_000_000) == [Frame(0x702, b"\x05")]  # no heartbeat from node 1
        assert rig.send(codec.make_sdo_upload_request(1, 0x6041, 0)) == []
    with Rig(faults=["encoder_glitch:node=2,at=0.002,counts=1000", "leave_enabled:node=1,at=0.004"]) as rig:
        rig.start()
        rig.enable_cst()  # SYNCs at 1, 2 (glitch), 3 ms
        rig.send(codec.make_rpdo1(1, 0x0F, 0), codec.make_rpdo1(2, 0x0F, 0))
        frames = rig.sync()  # 4 ms: node 1 drops out of operation enabled, without a fault
        assert [t.statusword for t in tpdos(frames, 1)] == [0x0240]
        assert [f.arbitration_id for f in frames] == [0x181, 0x182]  # no EMCY
        assert rig.statusword(2) == 0x0237
    with Rig(faults=["encoder_glitch:node=2,at=0.002,counts=1000"]) as rig:
        rig.start()
        rig.nmt(NmtCommand.START)
        assert [[t.position for t in tpdos(rig.sync(), 2)] for _ in range(3)] == [[0], [1000], [0]]


@pytest.mark.parametrize(("spec", "expected"), [
    ("drop_tpdo:node=1,fraction=0.1", FaultSpec(FaultKind.DROP_TPDO, 1, count=UNLIMITED, fraction=0.1)),
    ("drop_tpdo:node=2,at=2.0,count=5", FaultSpec(FaultKind.DROP_TPDO, 2, at=2.0, count=5)),
    ("delay_tpdo:node=1,us=800", FaultSpec(FaultKind.DELAY_TPDO, 1, count=UNLIMITED, delay=800e-6)),
    ("emcy:node=1,at=2.0,code=0x2300", FaultSpec(FaultKind.EMCY, 1, at=2.0, code=0x2300)),
    ("encoder_glitch:node=2,at=1.5,counts=-1000", FaultSpec(FaultKind.ENCODER_GLITCH, 2, at=1.5, counts=-1000)),
    (" boot_in_fault:node=1 ", FaultSpec(FaultKind.BOOT_IN_FAULT, 1)),
    ("error_frames:at=1,rate=100Hz", FaultSpec(FaultKind.ERROR_FRAMES, 0, at=1.0, count=UNLIMITED, rate=100.0,
                                               error_class="warning")),
    ("error_frames:rate=5,class=passive,count=3", FaultSpec(FaultKind.ERROR_FRAMES, 0, count=3, rate=5.0,
                                                            error_class="passive")),
    ("bus_off:at=2", FaultSpec(FaultKind.BUS_OFF, 0, at=2.0)),
    ("tx_full:at=2,duration=20ms", FaultSpec(FaultKind.TX_FULL, 0, at=2.0, duration=0.02)),
    ("tx_full:at=2,duration=300us", FaultSpec(FaultKind.TX_FULL, 0, at=2.0, duration=300e-6)),
    ("reboot:node=2,at=2", FaultSpec(FaultKind.REBOOT, 2, at=2.0)),
    ("quick_stop:node=1,at=2", FaultSpec(FaultKind.QUICK_STOP, 1, at=2.0)),
])
def test_parse_fault(spec: str, expected: FaultSpec) -> None:
    import dataclasses
    assert parse_fault(spec) == dataclasses.replace(expected, text=spec.strip())


def test_bad_bus_fault_spec_names_the_key() -> None:
    for spec, message in (("bus_off:node=1,at=2", "bus_off is the bus's, not a node's"),
                          ("tx_full:at=2", "tx_full needs duration=<time> > 0"),
                          ("tx_full:at=2,duration=20", "duration='20' needs a unit (s, ms, us)"),
                          ("error_frames:at=1", "error_frames needs rate=<Hz> > 0"),
                          ("error_frames:rate=10Hz,class=loud", "class='loud' is not one of bus_error, warning, passive"),
                          ("reboot:at=2", "missing node")):
        with pytest.raises(ConfigError) as err:
            parse_fault(spec)
        assert message in str(err.value) and repr(spec) in str(err.value) and "\n" not in str(err.value), err.value


@pytest.mark.parametrize(("spec", "message"), [
    ("bogus:node=1", "unknown kind 'bogus'"),
    ("drop_tpdo:fraction=0.1", "missing node"),
    ("drop_tpdo:node=1,fraction=2", "fraction must be in [0, 1]"),
    ("drop_tpdo:node=1,us=3", "unknown key 'us' for drop_tpdo"),
    ("delay_tpdo:node=1", "delay_tpdo needs us="),
    ("emcy:node=1,code=0x12", "code must be an EMCY error code"),
    ("silent:node=1,at=-1", "at must be >= 0"),
    ("silent:node=x", "node='x' is not an integer"),
    ("silent:node=1,at", "expected key=value"),
    ("silent:node=1,node=2", "given twice"),
    ("encoder_glitch:node=1", "needs counts"),
])
def test_bad_fault_spec(spec: str, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_fault(spec)
    assert message in str(err.value) and repr(spec) in str(err.value) and "\n" not in str(err.value)


def test_fault_for_unknown_node_is_a_config_error() -> None:
    with can.Bus(interface="virtual", channel="bad-node") as bus, pytest.raises(ConfigError, match="node 5"):
        Emulator(paper_config(faults=["silent:node=5"]), bus)


def test_serve_in_a_thread(tmp_path: Path) -> None:
    """The in-process API as other engineers use it: serve() in a thread, a master on its own bus."""
    path = tmp_path / "served.mcap"
    channel = "serve-thread"
    with can.Bus(interface="virtual", channel=channel) as emu_bus, \
            can.Bus(interface="virtual", channel=channel) as master:
        emu = Emulator(paper_config(), emu_bus, truth_log=path)
        stop = threading.Event()
        thread = threading.Thread(target=emu.serve, kwargs={"stop": stop})
        thread.start()
        try:
            boot = [master.recv(1.0), master.recv(1.0)]
            assert sorted((m.arbitration_id, bytes(m.data)) for m in boot if m) == [(0x701, b"\x00"),
                                                                                   (0x702, b"\x00")]
            master.send(can.Message(arbitration_id=0x000, data=b"\x01\x00", is_extended_id=False))
            got = []
            for _ in range(50):
                master.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
                for _ in range(2):
                    m = master.recv(1.0)
                    assert m is not None
                    got.append(m.arbitration_id)
            assert sorted(set(got)) == [0x181, 0x182] and len(got) == 100
        finally:
            stop.set()
            thread.join(2.0)
        assert not thread.is_alive()
        emu.close()
        emu.close()  # idempotent
    assert len(read_truth(path)) == 50
    start = time.monotonic()
    with can.Bus(interface="virtual", channel="serve-duration") as bus, Emulator(paper_config(), bus) as emu:
        emu.serve(duration=0.2)
    assert 0.2 <= time.monotonic() - start < 1.0


def _record_sends(rig: Rig, monkeypatch: pytest.MonkeyPatch) -> list[can.Message]:
    """The messages the emulator hands its bus, as built (the virtual bus stamps its copies itself)."""
    sent: list[can.Message] = []
    send = rig.emu_bus.send

    def record(msg: can.Message, timeout: float | None = None) -> None:
        sent.append(msg)
        send(msg, timeout)

    monkeypatch.setattr(rig.emu_bus, "send", record)
    return sent


def test_wall_clock_answers_carry_their_wire_time_however_late_they_are_sent(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every SYNC is answered, in time or not, each TPDO carrying the instant a drive would have had it on the wire:
    the SYNC's bus stamp + emulator.reply_time. Lockstep (no bus clock) sends without one (0)."""
    with Rig(mode=EmulatorMode.WALL_CLOCK) as rig:
        rig.start()
        rig.enable_cst()
        sent = _record_sends(rig, monkeypatch)
        reply = rig.emu.cfg.emulator.reply_time
        assert reply == 250e-6  # the shipped default
        for late in (0.0, 0.8e-3, 12e-3):  # handled at once, a period late, past the hold-over
            stamp = time.time() - late
            sent.clear()
            rig.emu.handle(can.Message(timestamp=stamp, arbitration_id=0x080, is_extended_id=False), rig.now)
            assert [f.arbitration_id for f in rig.received()] == [0x181, 0x182]
            assert [(m.arbitration_id, m.timestamp) for m in sent] == [(0x181, stamp + reply), (0x182, stamp + reply)]
        monkeypatch.undo()
    with Rig() as rig:
        rig.start()
        rig.enable_cst()
        sent = _record_sends(rig, monkeypatch)
        rig.sync()
        assert [(m.arbitration_id, m.timestamp) for m in sent] == [(0x181, 0.0), (0x182, 0.0)]
