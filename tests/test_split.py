"""Split logs: the writers cut a run into complete, indexed parts at the same cycles, and the parts read back — and
replay — bit for bit as the unsplit run.

Writer level: the real writer classes (``LogFile``, ``TruthFile``) fed the same wire records split and unsplit.
End to end: ``hil run --emulate --lockstep`` split and unsplit (lockstep is deterministic), then ``hil replay`` of
the parts named by the first file, a glob and the directory.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hil.analysis.replay import replay
from hil.cli.main import main
from hil.log import wire as logwire
from hil.log.columns import TOPIC_COLUMNS, decode_columns
from hil.log.parts import PartsReader, open_run
from hil.log.read import ReadMode, RunLogReader
from hil.log.schemas import cycle_fields
from hil.log.split import cycle_index, existing_parts, part_path, record_index, splitting
from hil.log.truth import TOPIC as TRUTH_TOPIC
from hil.log.truthproc import TAIL, TruthFile
from hil.log.wire import Kind
from hil.log.writer import LogFile

ROOT = Path(__file__).resolve().parents[1]
OBSERVERS = ("proposed", "rigid")
FIELDS = cycle_fields(OBSERVERS)


def test_part_names() -> None:
    assert part_path(Path("runs/x.mcap"), 1) == Path("runs/x-0001.mcap")
    assert part_path(Path("runs/x.truth.mcap"), 12) == Path("runs/x-0012.truth.mcap")
    assert part_path(Path("a.b.mcap"), 3) == Path("a.b-0003.mcap")


def _records(n: int, shutdown_frames: int = 7) -> list[tuple[Kind, bytes]]:
    """n cycles as the loop hands them over: each cycle's five frames, then its record; an event now and then;
    after the last cycle, frames and events of a shutdown (they follow the last cycle)."""
    rng = np.random.default_rng(1)
    layout = logwire.cycle_struct(FIELDS)
    out: list[tuple[Kind, bytes]] = []
    head = logwire.HEAD.size
    for k in range(n):
        t = 10**9 + k * 10**6
        for j in range(5):
            out.append((Kind.FRAME, logwire.make_frame(t + j, 1.0 + k * 1e-3, 0x80 if j == 0 else 0x181, 8,
                                                       bytes([k % 256] * 8), j % 2 == 1)[head:]))
        if k % 250 == 7:
            out.append((Kind.EVENT, logwire.make_event(t + 9, logwire.EventKind.FAULT, f"event {k}")[head:]))
        if k == 100:  # a record the run adds on the way (as bring-up does with the drives' identities)
            out.append((Kind.METADATA, logwire.make_metadata("drives", {"motor": "id 1"})[head:]))
        values = [k, k * 1e-3, int(rng.integers(-2**31, 2**31)), int(rng.integers(-2**31, 2**31)),
                  *(float(v) for v in rng.normal(size=len(FIELDS) - 4))]
        out.append((Kind.CYCLE, logwire.make_cycle(layout, t + 10, values)[head:]))
    for j in range(shutdown_frames):
        out.append((Kind.FRAME, logwire.make_frame(10**9 + n * 10**6 + j, 9.0, 0x201, 4, b"\0\0\0\0", False)[head:]))
    out.append((Kind.EVENT, logwire.make_event(10**9 + n * 10**6 + 99, logwire.EventKind.STOP, "stop")[head:]))
    return out


def _write(path: Path, records: list[tuple[Kind, bytes]], cycles_per_part: int) -> None:
    header = {"path": str(path), "overwrite": False, "observers": list(OBSERVERS), "fields": list(FIELDS),
              "t0_ns": 10**9, "clock_offset_ns": 0, "can_channel": "emulated", "frames": [],
              "chunk_size": 8192, "flush_interval": 100.0, "queue_size": 1, "library": "test",
              "metadata": {"config": {"yaml": "x: 1"}}, "split": {"cycles": cycles_per_part, "run_id": "r-1"}}
    f = splitting(header, LogFile, cycle_index(FIELDS))
    for kind, payload in records:
        f.add(kind, payload)
    f.finish({"cycles": 0, "frames": 0, "events": 0, "t_ns": 10**9 + 10**9})


def _columns(reader: RunLogReader | PartsReader) -> dict[str, np.ndarray]:
    blocks = [decode_columns(d, FIELDS) for d in reader.message_data(TOPIC_COLUMNS)]
    return {k: np.concatenate([b[k] for b in blocks]) for k in blocks[0]}


@pytest.mark.parametrize("n", [1000, 1234])  # ending exactly at a part boundary, and inside a part
def test_parts_read_back_as_the_unsplit_log(tmp_path: Path, n: int) -> None:
    recs = _records(n)
    _write(tmp_path / "one.mcap", recs, 0)
    _write(tmp_path / "run.mcap", recs, 250)
    parts = existing_parts(tmp_path / "run.mcap")
    assert [p.name for p in parts] == [f"run-{i:04d}.mcap" for i in range(1, -(-n // 250) + 1)]
    one = RunLogReader(tmp_path / "one.mcap")
    for i, p in enumerate(parts, start=1):  # each part: complete, indexed, with the run's metadata and its number
        r = RunLogReader(p, ReadMode.INDEXED)
        meta = r.metadata()
        assert meta["config"] == {"yaml": "x: 1"} and meta["log"]["fields"] == ",".join(FIELDS)
        assert meta["drives"] == {"motor": "id 1"}  # in the part it came in, and in every later one
        assert meta["split"] == {"sequence": str(i), "run_id": "r-1", "cycles_per_part": "250",
                                 "first_cycle": str(250 * (i - 1)), "run": "run.mcap"}
        assert ("summary" in meta) == (i == len(parts))
        cycles = [c["cycle"] for c in r.cycles()]
        assert cycles == list(range(250 * (i - 1), min(n, 250 * i)))
        frames = list(r.frames())
        assert frames[0].id == 0x80 and frames[0].t_ns == 10**9 + cycles[0] * 10**6  # the part's first SYNC
        if i < len(parts):
            assert [e.message for e in r.events()][-1] == f"log continues in run-{i + 1:04d}.mcap"
    whole = open_run(parts[0])
    assert isinstance(whole, PartsReader) and whole.complete and whole.paths == tuple(parts)
    assert list(whole.cycles()) == list(one.cycles())
    assert list(whole.frames()) == list(one.frames())  # the shutdown frames are in the last part
    assert [e for e in whole.events() if "log continues" not in e.message][:-1] == list(one.events())[:-1]
    a, b = _columns(whole), _columns(one)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    st_whole, st_one = whole.statistics(), one.statistics()
    assert st_whole.message_counts["/hil/cycle"] == st_one.message_counts["/hil/cycle"] == n
    assert whole.summary()["cycles"] == one.summary()["cycles"] == n  # type: ignore[index]
    assert whole.metadata()["summary"]["cycles"] == str(n)


@pytest.mark.parametrize(("n", "counts"), [(620, [250, 250, 120]), (504, [250, 254])])
def test_truth_parts_split_at_the_same_cycles(tmp_path: Path, n: int, counts: list[int]) -> None:
    """Record i is SYNC i: parts of 250; the few SYNCs after a run that ended on a cut (here 500 cycles and the 4
    SYNCs of the shutdown) stay in the last part, as the run log's last frames do."""
    head = logwire.HEAD.size
    recs = [logwire.make_truth(k * 10**6, 5 + k, (k * 1e-3, 1.0 * k, 2.0, 3.0, 4.0, 0.5, 0.0, 0.0))[head:]
            for k in range(n)]
    header = {"path": str(tmp_path / "run.truth.mcap"), "clock_offset_ns": 0, "chunk_size": 8192, "flush_interval": 100.0,
              "metadata": {}, "split": {"cycles": 250, "run_id": "r-1"}}
    f = splitting(header, TruthFile, record_index(), lazy=TAIL)
    for r in recs:
        f.add(Kind.TRUTH, r)
    f.finish({"records": 0})
    parts = existing_parts(tmp_path / "run.truth.mcap")
    assert [p.name for p in parts] == [f"run-{i:04d}.truth.mcap" for i in range(1, len(counts) + 1)]
    assert [RunLogReader(p, ReadMode.INDEXED).statistics().message_counts[TRUTH_TOPIC] for p in parts] == counts
    assert [RunLogReader(p).metadata()["split"]["first_cycle"] for p in parts] == [str(250 * i) for i in range(len(counts))]
    whole = open_run(tmp_path / "run-0002.truth.mcap")  # any part names the run
    assert [r["theta_l"] for _t, r in whole.messages(TRUTH_TOPIC)] == [1.0 * k for k in range(n)]


# ---- end to end ------------------------------------------------------------------------------------------------

DURATION = "2.2"


def _hil_run(log: Path, *extra: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(ROOT / "configs/paper.yaml"),
                           "--emulate", "--lockstep", "--duration", DURATION, "--log", str(log), *extra],
                          cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The same lockstep run twice: unsplit (one/run.mcap) and in parts of 0.8 s (split/run-000N.mcap)."""
    base = tmp_path_factory.mktemp("split")
    (base / "one").mkdir()
    (base / "split").mkdir()
    _hil_run(base / "one" / "run.mcap")
    stale = [base / "split" / "run-0004.mcap", base / "split" / "run-0007.truth.mcap"]  # of an earlier, longer run
    for f in stale:
        f.write_bytes(b"old")
    _hil_run(base / "split" / "run.mcap", "--split", "0.8 s", "--overwrite")
    assert not any(f.exists() for f in stale)  # --overwrite replaced the earlier run's parts, all of them
    return base / "one" / "run.mcap", base / "split" / "run.mcap"


def test_an_earlier_runs_parts_are_not_overwritten_unasked(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "run-0002.truth.mcap").write_bytes(b"old")
    code = main(["run", "--config", str(ROOT / "configs/paper.yaml"), "--emulate", "--split", "1 min",
                 "--log", str(tmp_path / "run.mcap")])
    assert code == 2
    assert capsys.readouterr().err.strip() == (f"hil run: --log: {tmp_path / 'run-0002.truth.mcap'} exists "
                                               "(use --overwrite to replace it)")
    assert [p.name for p in tmp_path.iterdir()] == ["run-0002.truth.mcap"]


_TIMING = ("late_us", "compute_us", "t_ns", "sync_wire", "wire_late_us")  # clock readings: differ between any two runs


def _logged(reader: Any) -> list[dict[str, Any]]:
    return [{k: v for k, v in c.items() if k not in _TIMING} for c in reader.cycles()]


def test_a_split_run_logs_what_the_unsplit_run_logs(runs: tuple[Path, Path]) -> None:
    one, split = runs
    parts = existing_parts(split)
    truth_parts = existing_parts(split.with_name("run.truth.mcap"))
    assert [p.name for p in parts] == ["run-0001.mcap", "run-0002.mcap", "run-0003.mcap"]
    assert [p.name for p in truth_parts] == ["run-0001.truth.mcap", "run-0002.truth.mcap", "run-0003.truth.mcap"]
    assert not split.exists()
    counts = [RunLogReader(p, ReadMode.INDEXED).statistics().message_counts["/hil/cycle"] for p in parts]
    assert counts == [800, 800, 600]
    tcounts = [RunLogReader(p, ReadMode.INDEXED).statistics().message_counts[TRUTH_TOPIC] for p in truth_parts]
    assert tcounts[:2] == [800, 800]  # the last also holds the SYNCs of the shutdown
    # hil run put each truth part on its run-log part's cycles (hil.log.truthsync), part by part
    assert [RunLogReader(p).metadata()["aligned"]["records_aligned"] for p in truth_parts] == ["800", "800", "600"]
    ids = {RunLogReader(p).metadata()["split"]["run_id"] for p in (*parts, *truth_parts)}
    assert len(ids) == 1
    assert _logged(open_run(parts[0])) == _logged(RunLogReader(one))
    truth_one = [r for _t, r in RunLogReader(one.with_name("run.truth.mcap")).messages(TRUTH_TOPIC)]
    assert [r for _t, r in open_run(truth_parts[0]).messages(TRUTH_TOPIC)] == truth_one


def test_split_parts_replay_bit_identically_as_one_run(runs: tuple[Path, Path], tmp_path: Path) -> None:
    one, split = runs
    ref = replay(one, truth=one.with_name("run.truth.mcap"))
    first = part_path(split, 1)
    for spec in (first, split.parent, str(split.parent / "run-*.mcap")):
        res = replay(Path(spec), truth=part_path(split.with_name("run.truth.mcap"), 1))
        assert res.cycles == ref.cycles == 2200 and not res.truncated
        for name, ident in res.identity.items():  # against the estimates the loop logged, across the cuts
            assert ident.compared == 2200 and ident.mismatched == 0, (spec, name)
        for name in ref.observers:
            assert np.array_equal(res.series.estimates[name], ref.series.estimates[name])
            for mine, theirs in ((res.scores.vs_encoder[name], ref.scores.vs_encoder[name]),
                                 (res.scores.vs_truth[name], ref.scores.vs_truth[name])):
                assert mine.n == theirs.n and mine.max_abs == theirs.max_abs
                assert mine.rmse == pytest.approx(theirs.rmse, rel=1e-12)
        assert res.scores.truth_cycles == ref.scores.truth_cycles == 2200
    window = replay(first, window=(1.0, 1.7))  # a time range across the first cut (0.8 s) and the second (1.6 s)
    ref_w = replay(one, window=(1.0, 1.7))
    for name in ref_w.observers:
        assert window.scores.vs_encoder[name].n == ref_w.scores.vs_encoder[name].n == 701
        assert window.scores.vs_encoder[name].rmse == pytest.approx(ref_w.scores.vs_encoder[name].rmse, rel=1e-12)
    assert main(["replay", str(first), "--out", str(tmp_path / "rep")]) == 0
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert rep["replayed_cycles"] == 2200 and all(b["identical"] for b in rep["bit_identity"].values())
    assert rep["truth_log"].endswith("run-0001.truth.mcap") and "vs_true_link_angle" in rep["errors"]


def test_a_missing_part_is_bad_input(runs: tuple[Path, Path], tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    _one, split = runs
    for p in existing_parts(split):
        (tmp_path / p.name).write_bytes(p.read_bytes())
    (tmp_path / "run-0002.mcap").unlink()
    assert main(["replay", str(tmp_path / "run-0001.mcap"), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"hil replay: {tmp_path / 'run-0001.mcap'}: part run-0002.mcap of run.mcap is missing"
    assert not (tmp_path / "rep").exists()
