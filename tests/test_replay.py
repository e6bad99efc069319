"""``hil replay`` on a real ``hil run --emulate --lockstep`` log: bit-identity, other gains, window, report, plots."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import pytest
from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

from hil.analysis.plots import LOCKSTEP_NOTE, error_figure, timing_figure, write_plots
from hil.analysis.replay import replay
from hil.analysis.scoring import score_log
from hil.cli.main import main
from hil.log.columns import TOPIC_COLUMNS
from hil.log.columns_read import TruthByCycle, open_truth
from hil.log.errors import LogError
from hil.log.read import RunLogReader
from tests.scoring_ref import TRUTH_TOPIC, TruthAligner, score

ROOT = Path(__file__).resolve().parent.parent
DURATION = 3.0
CYCLES = 3000
OBSERVERS = ("proposed", "conventional", "rigid", "luenberger")


@pytest.fixture(scope="session")
def run_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One 3 s lockstep run of configs/paper.yaml on the emulated rig (≈ 6–15 s here), shared by the session."""
    log = tmp_path_factory.mktemp("replay") / "run.mcap"
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(ROOT / "configs/paper.yaml"),
                           "--emulate", "--lockstep", "--duration", str(DURATION), "--log", str(log)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert log.with_name("run.truth.mcap").exists()
    return log


@pytest.fixture(scope="session")
def recorded(run_log: Path):  # type: ignore[no-untyped-def]
    return replay(run_log, truth=run_log.with_name("run.truth.mcap"))


def test_recorded_configuration_is_bit_identical(run_log: Path, recorded) -> None:  # type: ignore[no-untyped-def]
    assert recorded.cycles == CYCLES
    assert not recorded.truncated
    assert recorded.recorded_config
    assert set(recorded.identity) == set(OBSERVERS)
    for name, ident in recorded.identity.items():
        assert ident.compared == CYCLES, name
        assert ident.mismatched == 0, (name, ident)
        assert ident.max_abs_diff == 0.0
    # Independently: the replayed θ̂l series equals the logged one float for float (series kept at stride 1 here).
    logged = list(RunLogReader(run_log).cycles())
    assert recorded.series.stride == 1
    for name in OBSERVERS:
        assert list(recorded.series.estimates[name]) == [c[f"{name}_theta_l"] for c in logged]


def test_scores_match_the_logged_estimates(run_log: Path, recorded) -> None:  # type: ignore[no-untyped-def]
    """The replay's RMSE equals score() on the estimates logged online (encoder and truth)."""
    truth = RunLogReader(run_log.with_name("run.truth.mcap"))
    ref = score(RunLogReader(run_log).cycles(), OBSERVERS, 1.0, (r for _t, r in truth.messages(TRUTH_TOPIC)))
    assert recorded.scores.truth_cycles == CYCLES
    for name in OBSERVERS:
        for mine, theirs in ((recorded.scores.vs_encoder[name], ref.vs_encoder[name]),
                             (recorded.scores.vs_truth[name], ref.vs_truth[name])):
            assert mine.n == theirs.n == CYCLES - 1000
            assert mine.rmse == pytest.approx(theirs.rmse, rel=1e-12)
            assert mine.max_abs == theirs.max_abs


def test_summary_scores_match_the_json_records(run_log: Path, tmp_path: Path) -> None:
    """The ``hil run`` summary's scores (column reader) equal score() over the JSON records, one at a time, on the
    log as written (column blocks) and as format 1 wrote it (JSON only, decoded in batches)."""
    truth = run_log.with_name("run.truth.mcap")
    ref = score(RunLogReader(run_log).cycles(), OBSERVERS, 1.0,
                (r for _t, r in RunLogReader(truth).messages(TRUTH_TOPIC)))
    old, old_truth = tmp_path / "old.mcap", tmp_path / "old.truth.mcap"
    _as_format_1(run_log, old)
    _as_format_1(truth, old_truth, "/plant/truth_columns")
    for log, tlog in ((run_log, truth), (old, old_truth)):
        got = score_log(RunLogReader(log), OBSERVERS, 1.0, open_truth(tlog), batch=333)
        assert got.truth_cycles == ref.truth_cycles == CYCLES
        for name in OBSERVERS:
            for mine, theirs in ((got.vs_encoder[name], ref.vs_encoder[name]),
                                 (got.vs_truth[name], ref.vs_truth[name])):
                assert mine.n == theirs.n == CYCLES - 1000
                assert mine.rmse == pytest.approx(theirs.rmse, rel=1e-12)
                assert mine.max_abs == theirs.max_abs


def test_other_gain_changes_the_estimates_and_nothing_else(run_log: Path, recorded) -> None:  # type: ignore[no-untyped-def]
    gain = (200.0, 150.0, 100.0, 300.0)
    other = replay(run_log, gains={"proposed": gain}, truth=run_log.with_name("run.truth.mcap"))
    assert other.gains["proposed"] == gain and not other.recorded_config
    assert other.identity["proposed"].mismatched > CYCLES // 2
    assert other.identity["proposed"].max_abs_diff > 0.0
    assert list(other.series.estimates["proposed"]) != list(recorded.series.estimates["proposed"])
    for name in ("conventional", "rigid", "luenberger"):
        assert other.identity[name].mismatched == 0
        assert list(other.series.estimates[name]) == list(recorded.series.estimates[name])
        assert other.scores.vs_encoder[name] == recorded.scores.vs_encoder[name]
        assert other.scores.vs_truth[name] == recorded.scores.vs_truth[name]
    assert other.scores.vs_encoder["proposed"] != recorded.scores.vs_encoder["proposed"]
    assert list(other.series.encoder) == list(recorded.series.encoder)
    assert list(other.series.truth) == list(recorded.series.truth)
    assert other.loop.as_json() == recorded.loop.as_json()


def test_window_selects_the_scored_cycles_only(run_log: Path) -> None:
    res = replay(run_log, window=(1.5, 2.5))
    assert res.identity["proposed"].compared == CYCLES  # the observers ran from the start
    rows = [c for c in RunLogReader(run_log).cycles() if 1.5 <= c["t"] <= 2.5]
    ref = score(rows, OBSERVERS, 1.5)
    for name in OBSERVERS:
        assert res.scores.vs_encoder[name].n == len(rows) == ref.vs_encoder[name].n
        assert res.scores.vs_encoder[name].rmse == pytest.approx(ref.vs_encoder[name].rmse, rel=1e-12)
    assert not res.scores.vs_truth  # no truth given


def test_cli_writes_report_and_plots(run_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rep"
    assert main(["replay", str(run_log), "--out", str(out)]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["truth_log"] == str(run_log.with_name("run.truth.mcap"))  # found beside the log
    assert rep["replayed_cycles"] == CYCLES and rep["truncated"] is False
    assert rep["loop"]["cycles"] == CYCLES and rep["loop"]["missed"] == 0
    assert set(rep["loop"]["late_us"]) >= {"p50", "p99", "max"}
    assert rep["loop"]["end"] == f"completed {CYCLES} cycles" and rep["loop"]["safe_stop"] is False
    late = [c["late_us"] for c in RunLogReader(run_log).cycles()]
    comp = sorted(c["compute_us"] for c in RunLogReader(run_log).cycles())
    assert rep["loop"]["late_us"]["max"] == pytest.approx(max(late), rel=1e-9)
    assert rep["loop"]["compute_us"]["max"] == pytest.approx(comp[-1], rel=1e-9)
    assert rep["loop"]["compute_us"]["p50"] == pytest.approx((comp[1499] + comp[1500]) / 2, rel=1e-9)
    assert rep["paper"]["conventional"] == 124.84 and rep["paper"]["proposed"] == 7.8889
    assert rep["paper"]["ratio"] == pytest.approx(15.825, abs=1e-3)
    enc, tru = rep["errors"]["vs_load_encoder"], rep["errors"]["vs_true_link_angle"]
    for table in (enc, tru):
        assert set(table) == set(OBSERVERS)
        for e in table.values():
            assert e["rmse_arcsec"] == pytest.approx(e["rmse_rad"] * 180 * 3600 / math.pi, rel=1e-12)
            assert e["rmse_counts"] == pytest.approx(e["rmse_rad"] * 2**23 / (2 * math.pi), rel=1e-12)
    ratio = enc["conventional"]["rmse_rad"] / enc["proposed"]["rmse_rad"]
    assert rep["target"]["ratio"] == pytest.approx(ratio, rel=1e-12)
    assert ratio >= 10.0 and rep["target"]["met"] is True
    assert all(b["identical"] for b in rep["bit_identity"].values())
    md = (out / "report.md").read_text()
    assert "124.84" in md and "7.8889" in md and "units not given" in md and "| proposed |" in md
    for name in ("trajectory.png", "zoom.png", "error.png", "lateness.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, name
    printed = capsys.readouterr()
    assert "conventional/proposed on the paper's metric" in printed.out
    assert "observers run from the first cycle" in printed.err


def test_cli_observers_and_gain(run_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "rep"
    assert main(["replay", str(run_log), "--out", str(out), "--observers", "proposed,rigid",
                 "--gain", "proposed=300,300,150,600", "--from", "1", "--to", "2"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert set(rep["errors"]["vs_load_encoder"]) == {"proposed", "rigid"}
    assert rep["configuration"]["gains"]["proposed"] == [300.0, 300.0, 150.0, 600.0]
    assert rep["bit_identity"]["proposed"]["identical"] is False
    assert rep["bit_identity"]["rigid"]["identical"] is True
    assert rep["window"]["from_s"] == 1.0 and rep["window"]["to_s"] == 2.0
    assert rep["errors"]["vs_load_encoder"]["rigid"]["samples"] == 1001


def test_truncated_log_replays_to_its_end(run_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = run_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6) + 123])  # mid-chunk: no footer, no summary
    out = tmp_path / "rep"
    assert main(["replay", str(cut), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "ends early" in err
    rep = json.loads((out / "report.json").read_text())
    assert rep["truncated"] is True and rep["truth_log"] is None
    assert 1000 < rep["replayed_cycles"] < CYCLES
    assert all(b["identical"] and b["compared"] == rep["replayed_cycles"] for b in rep["bit_identity"].values())
    assert "ends early" in (out / "report.md").read_text()
    assert rep["loop"]["end"].startswith("no stop event")


def test_cli_other_config(run_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--config with the same YAML replays bit-identically; with another loop rate it is refused (exit 2)."""
    text = (ROOT / "configs/paper.yaml").read_text()
    same = tmp_path / "same.yaml"
    same.write_text(text)
    out = tmp_path / "rep"
    assert main(["replay", str(run_log), "--config", str(same), "--observers", "rigid", "--out", str(out)]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["configuration"]["recorded"] is False and rep["bit_identity"]["rigid"]["identical"] is True
    other = tmp_path / "other.yaml"
    other.write_text(text.replace("rate: 1000 Hz", "rate: 500 Hz"))
    capsys.readouterr()
    assert main(["replay", str(run_log), "--config", str(other), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--config" in err and "500 Hz" in err and "\n" not in err


def _as_format_1(src: Path, dst: Path, topic: str = TOPIC_COLUMNS) -> None:
    """The log as format 1 wrote it: the same messages and metadata, without /hil/columns (or ``topic``)."""
    with open(src, "rb") as fh, open(dst, "wb") as out:
        reader = NonSeekingReader(fh)
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start()
        for rec in reader.iter_metadata():
            meta = dict(rec.metadata)
            if rec.name == "log":
                meta["format"] = "1"
            w.add_metadata(rec.name, meta)
        fh.seek(0)
        channels: dict[int, int] = {}
        for schema, channel, msg in NonSeekingReader(fh).iter_messages(log_time_order=False):
            if channel.topic == topic:
                continue
            if channel.id not in channels:
                assert schema is not None
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid)
            w.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()


def test_log_without_columns_replays_the_same(run_log: Path, recorded, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """A format-1 log (no /hil/columns) replays from /hil/cycle: same cycles, same identity, same scores."""
    old = tmp_path / "format1.mcap"
    _as_format_1(run_log, old)
    assert TOPIC_COLUMNS not in RunLogReader(old).topics()
    res = replay(old, truth=run_log.with_name("run.truth.mcap"))
    assert res.cycles == recorded.cycles == CYCLES
    assert all(i.identical and i.compared == CYCLES for i in res.identity.values())
    for name in OBSERVERS:
        assert res.scores.vs_encoder[name].rmse == recorded.scores.vs_encoder[name].rmse
        assert res.scores.vs_truth[name].rmse == recorded.scores.vs_truth[name].rmse
        assert list(res.series.estimates[name]) == list(recorded.series.estimates[name])


def test_truth_columns_match_the_record_aligner(run_log: Path, tmp_path: Path) -> None:
    """The column reader's truth gives the θl of TruthAligner (record at a time), batch boundaries anywhere."""
    import numpy as np

    truth = run_log.with_name("run.truth.mcap")
    cycles = np.array([0, 1, 2, 5, 6, 7, 8, 100, 101, 102, *range(500, 620), 2999, 3000, 3050, 10**6])
    ref = TruthAligner(r for _t, r in RunLogReader(truth).messages(TRUTH_TOPIC))
    want = np.array([ref.theta_l(int(c)) for c in cycles])
    json_only = tmp_path / "truth_json_only.mcap"
    _as_format_1(truth, json_only, "/plant/truth_columns")
    assert "/plant/truth_columns" in RunLogReader(truth).topics()
    assert "/plant/truth_columns" not in RunLogReader(json_only).topics()
    for path in (truth, json_only):  # the column blocks, and the JSON records decoded in batches of 7
        tc = TruthByCycle(open_truth(path), batch=7)
        got = np.concatenate([tc.theta_l(cycles[lo:hi]) for lo, hi in ((0, 3), (3, 8), (8, 9), (9, 60), (60, 134))])
        assert np.array_equal(np.isnan(got), np.isnan(want)) and np.isnan(want[-1])
        assert np.array_equal(got[~np.isnan(got)], want[~np.isnan(want)])


def test_error_figure_sets_proposed_against_conventional_and_the_others_apart(recorded) -> None:  # type: ignore[no-untyped-def]
    fig = error_figure(recorded)
    axes = fig.axes
    assert len(axes) == 4  # rows: load encoder, true link angle; columns: the paper's pair, the others
    labels = [[ln.get_label() for ln in ax.get_lines()] for ax in axes]
    assert labels[0] == labels[2] == ["proposed", "conventional"]
    assert labels[1] == labels[3] == ["rigid", "luenberger"]
    assert "proposed vs conventional" in axes[0].get_title() and "true link angle" in axes[2].get_title()
    plt.close(fig)


def test_timing_figure_draws_the_period_and_leaves_out_lockstep_lateness(recorded) -> None:  # type: ignore[no-untyped-def]
    assert recorded.lockstep
    fig = timing_figure(recorded)
    (ax,) = fig.axes  # lockstep: compute time only
    assert ax.get_ylabel() == "compute time [µs]" and LOCKSTEP_NOTE in ax.get_title()
    assert [tuple(ln.get_ydata()) for ln in ax.get_lines()][1] == (1000.0, 1000.0)  # the period as a line
    plt.close(fig)
    fig = timing_figure(dataclasses.replace(recorded, lockstep=False))
    late, comp = fig.axes
    assert late.get_ylabel() == "wake lateness [µs]" and LOCKSTEP_NOTE not in late.get_title()
    assert all(tuple(ax.get_lines()[1].get_ydata()) == (1000.0, 1000.0) for ax in (late, comp))
    plt.close(fig)


def test_plots_drawn_in_two_processes_are_the_serial_ones(recorded, tmp_path: Path,  # type: ignore[no-untyped-def]
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """write_plots draws two of its PNGs in a forked child: the four files are those drawn one after the other,
    byte for byte, and a figure the child cannot save is an error naming it."""
    import multiprocessing

    import hil.analysis.plots as plots

    forked = tmp_path / "forked"
    forked.mkdir()
    names = [p.name for p in write_plots(recorded, forked)]
    serial = tmp_path / "serial"
    serial.mkdir()
    monkeypatch.setattr(multiprocessing, "get_all_start_methods", lambda: ["spawn"])
    assert [p.name for p in plots.write_plots(recorded, serial)] == names
    monkeypatch.undo()
    for n in names:
        assert (forked / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (forked / n).read_bytes() == (serial / n).read_bytes(), n
    broken = tmp_path / "broken"
    (broken / "lateness.png").mkdir(parents=True)  # the child's last: savefig cannot write over a directory
    with pytest.raises(LogError, match=r"broken: drawing trajectory\.png, zoom\.png and lateness\.png failed"):
        write_plots(recorded, broken)
    assert (broken / "error.png").exists() and (broken / "trajectory.png").exists()


def test_cli_prints_every_file_it_wrote(run_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rep"
    assert main(["replay", str(run_log), "--out", str(out)]) == 0
    printed = [line.removeprefix("wrote ") for line in capsys.readouterr().out.splitlines() if line.startswith("wrote ")]
    assert sorted(printed) == sorted(str(p) for p in out.iterdir())
    assert "lockstep: the loop does not wait, zero by construction" in (out / "report.md").read_text()
