"""End to end: ``hil run --emulate --lockstep`` on configs/paper.yaml, then the log is read back and checked.

One run (module fixture) feeds every assertion: cycles, frames against cycles, the estimation errors against the
emulator's truth log (the bounds of the observer issue), the shutdown sequence on the wire, one clock across the run
log, the truth log and the candump export, and the DBC decoding that export with cantools.
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import pytest
from cantools.logreader import Parser
from mcap.reader import make_reader

from drivers.codec import ControlWord, parse_rpdo1, parse_tpdo1
from hil.cli.export import dbc_text
from hil.config import load_config
from hil.log.errors import LogError
from hil.log.read import ReadMode, RunLogReader
from hil.log.schemas import EventKind
from hil.log.truthsync import TOPIC_ERR, align_truth
from tests.scoring_ref import TRUTH_TOPIC, score

ROOT = Path(__file__).resolve().parent.parent
DURATION = 3.0
CYCLES = 3000
OBSERVERS = ("proposed", "conventional", "rigid", "luenberger")
Run = tuple[Path, Path, str, tuple[int, int]]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    out = tmp_path_factory.mktemp("e2e")
    log = out / "run.mcap"
    before = time.time_ns()
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(ROOT / "configs/paper.yaml"),
                           "--emulate", "--lockstep", "--duration", str(DURATION), "--log", str(log),
                           "--candump", str(out / "run.log"), "--summary-json", str(out / "summary.json")],
                          cwd=ROOT, capture_output=True, text=True, timeout=240)
    after = time.time_ns()
    assert proc.returncode == 0, proc.stderr
    return log, out / "run.truth.mcap", proc.stdout, (before, after)


def _messages(path: Path, topic: str) -> list[tuple[int, int, dict]]:  # type: ignore[type-arg]
    """(log_time, publish_time, JSON) of every message on ``topic``, in file order."""
    with open(path, "rb") as f:
        return [(m.log_time, m.publish_time, json.loads(m.data))
                for _s, _c, m in make_reader(f).iter_messages(topics=[topic], log_time_order=False)]


def test_summary_printed(run: Run) -> None:
    _log, _truth, stdout, _wall = run
    assert f"cycles {CYCLES}  missed 0" in stdout
    assert "against the true link angle" in stdout and "conventional/proposed" in stdout


def test_summary_json_scores_equal_the_json_records(run: Run) -> None:
    """--summary-json: its keys, and its errors (the column reader) equal score() over the JSON records."""
    log, truth, _, _wall = run
    s = json.loads(log.with_name("summary.json").read_text(encoding="utf-8"))
    assert set(s) == {"stop", "message", "cycles", "missed", "held_over", "rate_hz", "bus_load", "late_us",
                      "compute_us", "log", "errors", "truth_log", "drives", "warnings", "acceleration",
                      "at_limit", "at_limit_share", "emulated_plant_differs", "bus"}
    assert s["emulated_plant_differs"] == []  # the emulator simulates the configured plant
    # a clean bus: every health count present, every one zero
    assert s["bus"] == {k: 0 for k in ("error_frames", "error_warning", "error_passive", "bus_off", "tx_retries",
                                       "tx_missed")}
    assert s["cycles"] == CYCLES and s["log"] == str(log) and s["truth_log"] == str(truth)
    assert [(d["role"], d["node"], d["name"]) for d in s["drives"]] == [("motor", "1", "sim_plant CiA 402 drive"),
                                                                       ("load", "2", "sim_plant CiA 402 drive")]
    assert s["warnings"] == [f"node {n}: 0x60C2:01 absent, interpolation period value 1 not written" for n in (1, 2)]
    names = ("proposed", "conventional", "rigid", "luenberger")
    ref = score(RunLogReader(log).cycles(), names, 1.0, (rec for _t, rec in RunLogReader(truth).messages(TRUTH_TOPIC)))
    for key, table in (("vs_load_encoder", ref.vs_encoder), ("vs_true_link_angle", ref.vs_truth)):
        assert list(s["errors"][key]) == list(names)
        for n in names:
            got = s["errors"][key][n]
            assert got["samples"] == table[n].n == CYCLES - 1000
            assert got["rmse_rad"] == pytest.approx(table[n].rmse, rel=1e-12)
            assert got["max_rad"] == table[n].max_abs


def test_every_cycle_present_and_indexed(run: Run) -> None:
    log, _truth, _, _wall = run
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


def test_frames_consistent_with_cycles(run: Run) -> None:
    """Each cycle: SYNC out, both TPDO1 in, both RPDO1 out; the logged counts are the TPDO positions."""
    log, _truth, _, _wall = run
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
        assert rpdo.target_torque * (2.0 / 1000.0) == cycles[k]["tau_cmd"]


def test_shutdown_sequence_on_the_wire(run: Run) -> None:
    log, _truth, _, _wall = run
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


def test_truth_log_and_zero_torque_after_the_run(run: Run) -> None:
    _log, truth, _, _wall = run
    recs = [rec for _t, rec in RunLogReader(truth).messages(TRUTH_TOPIC)]
    assert len(recs) == CYCLES + 4
    # the command of the last loop cycle acts over [SYNC N, N+1); the shutdown's zero torque from then on
    assert all(r["tau_m"] == 0.0 and r["tau_l"] == 0.0 for r in recs[CYCLES + 1:])


def test_observer_errors_against_truth(run: Run) -> None:
    """The bounds of the observer issue for a 2^23-count encoder (tests/test_observers.py checks them offline)."""
    log, truth, _, _wall = run
    names = OBSERVERS
    s = score(RunLogReader(log).cycles(), names, 1.0, (rec for _t, rec in RunLogReader(truth).messages(TRUTH_TOPIC)))
    enc = {n: s.vs_encoder[n].rmse for n in names}
    tru = {n: s.vs_truth[n].rmse for n in names}
    assert s.truth_cycles == CYCLES
    assert enc["proposed"] < enc["rigid"]
    assert enc["conventional"] / enc["proposed"] >= 10
    assert tru["proposed"] <= 1.05 * tru["rigid"]
    assert tru["conventional"] / tru["proposed"] >= 3
    assert all(math.isfinite(v) for v in (*enc.values(), *tru.values()))


def test_aligned_truth_against_the_stock_reader(run: Run, tmp_path: Path) -> None:
    """align_truth parses the truth log itself: read back with mcap's own reader, each truth record of a logged cycle
    sits at that cycle's log_time, and /plant/observer_err is estimate − true θl to the bit. A truncated truth log
    is one LogError naming it, the file left as it was and no part file beside it."""
    log, truth, _, _wall = run
    cycles = {d["cycle"]: (t, d) for t, _p, d in _messages(log, "/hil/cycle")}
    records = _messages(truth, TRUTH_TOPIC)
    errors = {d["cycle"]: (t, d) for t, _p, d in _messages(truth, TOPIC_ERR)}
    assert len(errors) == len(cycles) == CYCLES
    for k, (t, _p, rec) in enumerate(records):
        if k not in cycles:
            continue
        t_cycle, doc = cycles[k]
        assert t == t_cycle and errors[k][0] == t_cycle
        for o in OBSERVERS:
            assert errors[k][1][f"{o}_err"] == doc[f"{o}_theta_l"] - rec["theta_l"]
    cut = tmp_path / "cut.truth.mcap"
    cut.write_bytes(truth.read_bytes()[: truth.stat().st_size // 2])
    before = cut.read_bytes()
    with pytest.raises(LogError, match=r"cut\.truth\.mcap: cannot align the truth log to run\.mcap"):
        align_truth(log, cut)
    assert cut.read_bytes() == before and not (tmp_path / "cut.truth.mcap.part").exists()


def test_candump_trace_matches_frames(run: Run) -> None:
    """The candump trace written by --candump, read back by python-can, equals /can/frames frame for frame."""
    log, _truth, stdout, _wall = run
    trace = log.with_suffix(".log")
    frames = list(RunLogReader(log).frames())
    read = list(can.CanutilsLogReader(trace))
    assert f"({len(frames)} frames)" in stdout
    assert len(read) == len(frames) > CYCLES * 5
    for f, m in zip(frames, read, strict=True):
        assert (m.arbitration_id, bytes(m.data), m.dlc, m.is_rx) == (f.id, f.data, f.dlc, f.rx)
    assert {m.channel for m in read} == {"emulated"}  # the emulated rig's bus (a multicast group) has no interface


def test_one_clock_across_run_log_truth_log_and_candump(run: Run) -> None:
    """The three files of a run on one time axis: epoch ns from one wall-clock reading plus the monotonic clock.

    Run log: every log_time is its message's monotonic t_ns plus the log's clock offset, inside the run's wall-clock
    interval. Truth log: the record of SYNC k sits at exactly the log_time of cycle k; its observer errors are the
    estimates minus the true link angle. candump: the k-th SYNC at cycle k's log_time (µs), the whole trace in time
    order, never a backward step.
    """
    log, truth, _, (before, after) = run
    offset = RunLogReader(log).clock_offset_ns()
    assert offset is not None and abs(offset - (time.time_ns() - time.monotonic_ns())) < 1_000_000_000
    cycles = _messages(log, "/hil/cycle")
    assert len(cycles) == CYCLES
    for topic in ("/hil/cycle", "/can/frames", "/hil/events"):
        msgs = _messages(log, topic)
        assert all(lt == pt == d["t_ns"] + offset and before <= lt <= after for lt, pt, d in msgs), topic
    tpdo = [lt for lt, _pt, d in _messages(log, "/can/frames") if d["id"] == 0x181 and d["is_rx"]]
    assert [lt for lt, _pt, _d in _messages(log, "/can/decoded/TPDO1_motor")] == tpdo  # decoded: at the frame's
    events = _messages(log, "/hil/events")
    assert events[-1][2]["kind"] == "SUMMARY" and events[-1][0] >= cycles[-1][0]  # the writer's own, not earlier
    assert [e[2]["timestamp"]["sec"] * 10**9 + e[2]["timestamp"]["nsec"] for e in events] == [e[0] for e in events]

    records = _messages(truth, TRUTH_TOPIC)
    assert len(records) == CYCLES + 4 and all(before <= lt <= after for lt, _pt, _d in records)
    for lt, _pt, d in cycles:
        assert records[d["cycle"]][0] == lt  # truth record k at the log_time of cycle k
    assert all(pt >= lt for (lt, pt, _r) in records[:CYCLES])  # published when the emulator handled the SYNC: later
    errs = _messages(truth, TOPIC_ERR)
    assert [(e[0], e[2]["cycle"]) for e in errs] == [(lt, d["cycle"]) for lt, _pt, d in cycles]
    for (_lt, _pt, e), (_l2, _p2, c) in zip(errs, cycles, strict=True):
        true_l = records[c["cycle"]][2]["theta_l"]
        assert all(e[f"{o}_err"] == c[f"{o}_theta_l"] - true_l for o in OBSERVERS)
        assert all(c[f"{o}_err"] == c[f"{o}_theta_l"] - c["theta_l"] for o in OBSERVERS)  # /hil/cycle: vs encoder

    lines = log.with_suffix(".log").read_text().splitlines()
    stamps = [int(line.split()[0].strip("()").replace(".", "")) for line in lines]  # µs since the epoch
    assert all(b >= a for a, b in itertools.pairwise(stamps))
    assert before // 1000 <= stamps[0] and stamps[-1] <= after // 1000
    syncs = [t for t, line in zip(stamps, lines, strict=True) if line.split()[2] == "080#"]
    assert len(syncs) == CYCLES + 4
    assert syncs[:CYCLES] == [lt // 1000 for lt, _pt, _d in cycles]


def test_cantools_decodes_the_candump_export_to_the_cycle_values(run: Run) -> None:
    """configs/drive.dbc is the DBC of configs/paper.yaml; cantools loads it, and decoding the candump export gives
    the positions and torques of /hil/cycle exactly (float equality), and the same as /can/decoded/*."""
    log, _truth, _, _wall = run
    dbc = ROOT / "configs" / "drive.dbc"
    assert dbc.read_text() == dbc_text(ROOT / "configs" / "paper.yaml")[0]
    db = cantools.database.load_file(dbc)
    assert {m.name for m in db.messages} >= {"SYNC", "RPDO1_motor", "RPDO1_load", "TPDO1_motor", "TPDO1_load",
                                             "HEARTBEAT_motor", "HEARTBEAT_load", "EMCY_motor", "EMCY_load"}
    names = {m.frame_id: m.name for m in db.messages}
    per_cycle: list[dict[str, dict[str, float]]] = []
    with open(log.with_suffix(".log")) as fh:
        for _line, df in Parser(fh).iterlines():
            if df is None:
                continue
            name = names.get(df.frame_id)
            if name == "SYNC":
                per_cycle.append({})
            elif name in ("TPDO1_motor", "TPDO1_load", "RPDO1_motor") and per_cycle and name not in per_cycle[-1]:
                per_cycle[-1][name] = db.decode_message(df.frame_id, df.data, decode_choices=False)
    cycles = list(RunLogReader(log).cycles())
    for c in cycles:
        got = per_cycle[c["cycle"]]
        assert got["TPDO1_motor"]["position_actual"] == c["theta_m"]
        assert got["TPDO1_load"]["position_actual"] == c["theta_l"]
        assert got["TPDO1_motor"]["torque_actual"] == c["tau_actual"]
        assert got["RPDO1_motor"]["target_torque"] == c["tau_cmd"]
    raw = db.get_message_by_name("TPDO1_motor")
    first = next(f for f in RunLogReader(log).frames() if f.id == raw.frame_id and f.rx)
    assert raw.decode(first.data, scaling=False)["position_actual"] == parse_tpdo1(first.data).position
    decoded = [d for _lt, _pt, d in _messages(log, "/can/decoded/TPDO1_load")]
    assert [d["position_actual"] for d in decoded[:CYCLES]] == [c["theta_l"] for c in cycles]
    head = "".join(log.with_suffix(".log").read_text().splitlines(keepends=True)[:300])
    proc = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(dbc)], input=head,
                          text=True, capture_output=True, timeout=60)
    assert proc.returncode == 0 and "TPDO1_motor(statusword: " in proc.stdout, proc.stderr


def test_the_foxglove_layout_names_only_what_a_run_writes(run: Run) -> None:
    """configs/foxglove-layout.json: every topic and field its panels name is in the run's two logs."""
    log, truth, _, _wall = run
    layout = json.loads((ROOT / "configs/foxglove-layout.json").read_text(encoding="utf-8"))
    panels = layout["configById"]
    wanted: dict[str, set[str]] = {}
    for cfg in panels.values():
        for p in cfg.get("paths", ()):
            topic, _, field = p["value"].partition(".")
            wanted.setdefault(topic, set()).add(field)
        for key in ("topicPath", "topicToRender"):
            if key in cfg:
                wanted.setdefault(cfg[key], set())
    assert {"/hil/cycle", "/plant/truth", "/plant/observer_err", "/can/frames", "/hil/events"} <= set(wanted)
    for topic, fields in wanted.items():
        reader = RunLogReader(truth if topic.startswith("/plant/") else log)
        first = next(iter(reader.messages(topic)), None)
        assert first is not None, f"{topic}: no message in {reader}"
        assert fields <= set(first[1]), (topic, fields - set(first[1]))

    def leaves(node: object) -> list[str]:
        return [node] if isinstance(node, str) else [x for k in ("first", "second") for x in leaves(node[k])]
    assert sorted(leaves(layout["layout"])) == sorted(panels)  # every panel placed, none missing
