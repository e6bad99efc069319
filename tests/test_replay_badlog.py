"""``hil replay`` refuses bad logs and bad arguments with one line naming the file or option, exit code 2."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import NonSeekingReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

from hil.cli.exitcodes import exit_code
from hil.cli.main import main
from hil.cli.replay import parse_gains
from hil.log.errors import BadLogError, LogError
from hil.log.runlog import RunLog
from observer.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
OBS = ("proposed", "rigid")


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(argv)
    err = capsys.readouterr().err.strip()
    return code, err


def _write_log(path: Path, metadata: dict[str, dict[str, str]], cycles: int = 20) -> Path:
    yaml_text = (ROOT / "configs/paper.yaml").read_text()
    meta = {"config": {"source": "paper.yaml", "json": "{}", "yaml": yaml_text, "overrides": "{}"}, **metadata}
    meta = {k: v for k, v in meta.items() if v}
    with RunLog(path, OBS, meta) as log:
        for k in range(cycles):
            head = (k, k * 1e-3, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            log.cycle(k * 1_000_000, head, [(0.0, 0.0, 0.0, 0.0)] * len(OBS), 0, 1000)
    return path


def test_exit_code_of_a_bad_log() -> None:
    assert exit_code(BadLogError("x")) == 2
    assert exit_code(LogError("x")) == 1
    assert isinstance(BadLogError("x"), LogError)


def test_not_mcap(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "notes.mcap"
    p.write_text("hello, not a log\n" * 10)
    code, err = _run(["replay", str(p), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and err.count("\n") == 0
    assert str(p) in err and "not an MCAP file" in err
    assert not (tmp_path / "o").exists()


def test_empty(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "empty.mcap"
    p.write_bytes(b"")
    code, err = _run(["replay", str(p)], capsys)
    assert code == 2 and str(p) in err and "empty" in err and "\n" not in err


def test_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "nope.mcap"
    code, err = _run(["replay", str(p)], capsys)
    assert code == 2 and str(p) in err and "cannot open" in err


def test_missing_cycle_topic(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "other.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("x", SchemaEncoding.JSONSchema, b"{}")
        cid = w.register_channel("/plant/truth", MessageEncoding.JSON, sid)
        w.add_message(cid, 0, b'{"theta_l": 0.0}', 0)
        w.finish()
    code, err = _run(["replay", str(p)], capsys)
    assert code == 2 and str(p) in err and "/hil/cycle" in err and "\n" not in err


def test_missing_config_metadata(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _write_log(tmp_path / "noconfig.mcap", {"config": {}})
    code, err = _run(["replay", str(p)], capsys)
    assert code == 2 and str(p) in err and "'config' metadata" in err


def test_missing_yaml_in_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _write_log(tmp_path / "noyaml.mcap", {"config": {"source": "x", "json": "{}"}})
    code, err = _run(["replay", str(p)], capsys)
    assert code == 2 and str(p) in err and "'yaml'" in err


def test_other_log_format(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = _write_log(tmp_path / "v2.mcap", {})
    p = tmp_path / "v4.mcap"
    with open(src, "rb") as fh, open(p, "wb") as out:  # the same log, its "log" record saying format 4
        w = Writer(out)
        w.start()
        for rec in NonSeekingReader(fh).iter_metadata():
            w.add_metadata(rec.name, {**rec.metadata, "format": "4"} if rec.name == "log" else dict(rec.metadata))
        fh.seek(0)
        ids: dict[int, int] = {}
        for schema, channel, msg in NonSeekingReader(fh).iter_messages(log_time_order=False):
            if channel.id not in ids:
                assert schema is not None
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                     w.register_schema(schema.name, schema.encoding, schema.data))
            w.add_message(ids[channel.id], msg.log_time, msg.data, msg.publish_time)
        w.finish()
    code, err = _run(["replay", str(p)], capsys)
    assert code == 2 and str(p) in err and "log format '4'" in err and "reads formats 1, 2, 3" in err


def test_synthetic_log_of_the_current_format_replays(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The control for the cases above: the same writer with the metadata intact replays (exit 0)."""
    p = _write_log(tmp_path / "ok.mcap", {})
    code, err = _run(["replay", str(p), "--from", "0", "--out", str(tmp_path / "o")], capsys)
    assert code == 0, err
    assert (tmp_path / "o" / "report.json").exists()


def test_cut_before_the_first_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = _write_log(tmp_path / "full.mcap", {})
    p = tmp_path / "head.mcap"
    p.write_bytes(src.read_bytes()[:12])  # the magic and a few bytes: no channels, no metadata
    code, err = _run(["replay", str(p)], capsys)
    assert code == 2 and str(p) in err and "/hil/cycle" in err


@pytest.mark.parametrize(("spec", "why"), [
    ("proposed=1,2,3", "expected 4"),
    ("proposed=1,2,3,4,5", "expected 4"),
    ("proposed=1,2,x,4", "not a number"),
    ("proposed=1,2,nan,4", "finite"),
    ("nosuch=1,2,3,4", "NAME one of"),
    ("proposed", "NAME=L1"),
])
def test_bad_gain(spec: str, why: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _write_log(tmp_path / "ok.mcap", {})
    code, err = _run(["replay", str(p), "--gain", spec], capsys)
    assert code == 2 and "--gain" in err and why in err and "\n" not in err


def test_gain_for_an_observer_not_replayed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _write_log(tmp_path / "ok.mcap", {})
    code, err = _run(["replay", str(p), "--observers", "rigid", "--gain", "proposed=1,2,3,4"], capsys)
    assert code == 2 and "--gain" in err and "not replayed" in err


def test_unknown_observer(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _write_log(tmp_path / "ok.mcap", {})
    code, err = _run(["replay", str(p), "--observers", "proposed,kalman"], capsys)
    assert code == 2 and "--observers" in err and "kalman" in err


@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=4, max_size=4),
       st.sampled_from(("proposed", "conventional", "luenberger", "rigid")))
def test_gain_spec_round_trips(values: list[float], name: str) -> None:
    got = parse_gains([f"{name}={','.join(repr(v) for v in values)}"])
    assert got == {name: tuple(values)}
    assert all(math.isfinite(v) for v in got[name])


def test_gain_spec_rejects_every_wrong_length() -> None:
    for n in (0, 1, 2, 3, 5, 8):
        with pytest.raises(ConfigError, match="expected 4"):
            parse_gains([f"proposed={','.join(['1'] * n)}" if n else "proposed="])


def test_bad_truth_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _write_log(tmp_path / "ok.mcap", {})
    bad = tmp_path / "truth.txt"
    bad.write_text("not a truth log")
    code, err = _run(["replay", str(p), "--truth", str(bad), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and str(bad) in err and "truth log" in err and "not an MCAP file" in err and "\n" not in err
    assert not (tmp_path / "o").exists()
