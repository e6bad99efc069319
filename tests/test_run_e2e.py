"""End to end: ``hil run --emulate --lockstep`` on configs/paper.yaml, then the log is read back and checked.

One run (module fixture) feeds every assertion: cycles, frames against cycles, the estimation errors against the
emulator's truth log (the bounds of the observer issue), and the shutdown sequence on the wire.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import can
import pytest

from drivers.codec import ControlWord, parse_rpdo1, parse_tpdo1
from hil.config import load_config
from hil.log.read import ReadMode, RunLogReader
from hil.log.schemas import EventKind
from tests.scoring_ref import TRUTH_TOPIC, score

ROOT = Path(__file__).resolve().parent.parent
DURATION = 3.0
CYCLES = 3000


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, str]:
    out = tmp_path_factory.mktemp("e2e")
    log = out / "run.mcap"
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(ROOT / "configs/paper.yaml"),
                           "--emulate", "--lockstep", "--duration", str(DURATION), "--log", str(log),
                           "--candump", str(out / "run.log"), "--summary-json", str(out / "summary.json")],
                          cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    return log, out / "run.truth.mcap", proc.stdout


def test_summary_printed(run: tuple[Path, Path, str]) -> None:
    _log, _truth, stdout = run
    assert f"cycles {CYCLES}  missed 0" in stdout
    assert "against the true link angle" in stdout and "conventional/proposed" in stdout


def test_summary_json_scores_equal_the_json_records(run: tuple[Path, Path, str]) -> None:
    """--summary-json: its keys, and its errors (the column reader) equal score() over the JSON records."""
    log, truth, _ = run
    s = json.loads(log.with_name("summary.json").read_text(encoding="utf-8"))
    assert set(s) == {"stop", "message", "cycles", "missed", "held_over", "rate_hz", "bus_load", "late_us",
                      "compute_us", "log", "errors", "truth_log"}
    assert s["cycles"] == CYCLES and s["log"] == str(log) and s["truth_log"] == str(truth)
    names = ("proposed", "conventional", "rigid", "luenberger")
    ref = score(RunLogReader(log).cycles(), names, 1.0, (rec for _t, rec in RunLogReader(truth).messages(TRUTH_TOPIC)))
    for key, table in (("vs_load_encoder", ref.vs_encoder), ("vs_true_link_angle", ref.vs_truth)):
        assert list(s["errors"][key]) == list(names)
        for n in names:
            got = s["errors"][key][n]
            assert got["samples"] == table[n].n == CYCLES - 1000
            assert got["rmse_rad"] == pytest.approx(table[n].rmse, rel=1e-12)
            assert got["max_rad"] == table[n].max_abs


def test_every_cycle_present_and_indexed(run: tuple[Path, Path, str]) -> None:
    log, _truth, _ = run
    r = RunLogReader(log, ReadMode.INDEXED)
    cycles = [c["cycle"] for c in r.cycles()]
    assert cycles == list(range(CYCLES))
    stats = r.statistics()
    assert stats.message_counts["/hil/cycle"] == CYCLES
    assert r.summary() is not None and r.summary()["dropped_cycles"] == 0
    streamed = RunLogReader(log, ReadMode.STREAMING)
    assert sum(1 for _ in streamed.cycles()) == CYCLES
    kinds = [e.kind for e in r.events()]
    assert kinds[0] is EventKind.START and EventKind.STOP in kinds


def test_frames_consistent_with_cycles(run: tuple[Path, Path, str]) -> None:
    """Each cycle: SYNC out, both TPDO1 in, both RPDO1 out; the logged counts are the TPDO positions."""
    log, _truth, _ = run
    r = RunLogReader(log)
    cfg = load_config(ROOT / "configs/paper.yaml")
    m, ld = cfg.drives.motor.node_id, cfg.drives.load.node_id
    frames = list(r.frames())
    syncs = [i for i, f in enumerate(frames) if f.id == 0x080]
    # 3000 loop cycles and 4 shutdown SYNCs
    assert len(syncs) == CYCLES + 4
    cycles = list(r.cycles())
    for k in (0, 1, 500, 1999, CYCLES - 2):  # (the last window also holds the first shutdown RPDOs)
        window = frames[syncs[k] + 1: syncs[k + 1]]
        ids = [(f.id, f.rx) for f in window if f.id in (0x180 + m, 0x180 + ld, 0x200 + m, 0x200 + ld)]
        assert sorted(ids) == sorted([(0x180 + m, True), (0x180 + ld, True), (0x200 + m, False), (0x200 + ld, False)])
        tpdo = {f.id: parse_tpdo1(f.data) for f in window if f.rx and f.id in (0x180 + m, 0x180 + ld)}
        assert tpdo[0x180 + m].position == cycles[k]["counts_m"]
        assert tpdo[0x180 + ld].position == cycles[k]["counts_l"]
        rpdo = next(parse_rpdo1(f.data) for f in window if f.id == 0x200 + m and not f.rx)
        assert rpdo.target_torque * 2.0 / 1000.0 == pytest.approx(cycles[k]["tau_cmd"], abs=1e-12)


def test_shutdown_sequence_on_the_wire(run: tuple[Path, Path, str]) -> None:
    log, _truth, _ = run
    frames = list(RunLogReader(log).frames())
    tx = [(f.id, f.data) for f in frames if not f.rx]
    rpdo_m = [parse_rpdo1(d) for i, d in tx if i == 0x201]
    # the last four motor RPDOs: zero torque, shutdown, disable voltage (twice)
    assert [(r.controlword, r.target_torque) for r in rpdo_m[-4:]] == [
        (ControlWord.ENABLE_OPERATION, 0), (ControlWord.SHUTDOWN, 0), (ControlWord.DISABLE_VOLTAGE, 0),
        (ControlWord.DISABLE_VOLTAGE, 0)]
    assert tx[-2:] == [(0x000, bytes([0x02, 1])), (0x000, bytes([0x02, 2]))]  # NMT stop, both nodes
    last_status = [parse_tpdo1(f.data).statusword for f in frames if f.rx and f.id == 0x181][-1]
    assert last_status & 0x4F == 0x40  # switch on disabled


def test_truth_log_and_zero_torque_after_the_run(run: tuple[Path, Path, str]) -> None:
    _log, truth, _ = run
    recs = [rec for _t, rec in RunLogReader(truth).messages(TRUTH_TOPIC)]
    assert len(recs) == CYCLES + 4
    # the command of the last loop cycle acts over [SYNC N, N+1); the shutdown's zero torque from then on
    assert all(r["tau_m"] == 0.0 and r["tau_l"] == 0.0 for r in recs[CYCLES + 1:])


def test_observer_errors_against_truth(run: tuple[Path, Path, str]) -> None:
    """The bounds of the observer issue for a 2^23-count encoder (tests/test_observers.py checks them offline)."""
    log, truth, _ = run
    names = ("proposed", "conventional", "rigid", "luenberger")
    s = score(RunLogReader(log).cycles(), names, 1.0, (rec for _t, rec in RunLogReader(truth).messages(TRUTH_TOPIC)))
    enc = {n: s.vs_encoder[n].rmse for n in names}
    tru = {n: s.vs_truth[n].rmse for n in names}
    assert s.truth_cycles == CYCLES
    assert enc["proposed"] < enc["rigid"]
    assert enc["conventional"] / enc["proposed"] >= 10
    assert tru["proposed"] <= 1.05 * tru["rigid"]
    assert tru["conventional"] / tru["proposed"] >= 3
    assert all(math.isfinite(v) for v in (*enc.values(), *tru.values()))


def test_candump_trace_matches_frames(run: tuple[Path, Path, str]) -> None:
    """The candump trace written by --candump, read back by python-can, equals /can/frames frame for frame."""
    log, _truth, stdout = run
    trace = log.with_suffix(".log")
    frames = list(RunLogReader(log).frames())
    read = list(can.CanutilsLogReader(trace))
    assert f"({len(frames)} frames)" in stdout
    assert len(read) == len(frames) > CYCLES * 5
    for f, m in zip(frames, read, strict=True):
        assert (m.arbitration_id, bytes(m.data), m.dlc) == (f.id, f.data, f.dlc)
        if f.rx:
            assert m.timestamp == pytest.approx(f.bus_timestamp, abs=1e-6)
