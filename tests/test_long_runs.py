"""Long runs: ``loop.duration: inf`` / ``--duration inf`` until SIGINT, ``log.split`` and ``log.min_free`` keys, the
disk check before the start and the writer's free-space watch during the run.

A small filesystem is a real tmpfs mounted for the test (``mount -t tmpfs -o size=…``: CI runs as root). Where
mounting is impossible (not root), the in-process checks fall back to a monkeypatched ``shutil.disk_usage`` and
say so in a warning; the watch test needs the real filesystem (a separate process writes it) and is skipped then.
"""

from __future__ import annotations

import contextlib
import math
import shutil
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from hil.cli.exitcodes import EXIT_CODES
from hil.cli.main import main
from hil.cli.run import _check_disk
from hil.config import load_config, parse_config, with_overrides
from hil.log import space
from hil.log.read import ReadMode, RunLogReader
from hil.log.runlog import RunLog
from hil.log.truth import TOPIC as TRUTH_TOPIC
from hil.run.loop import StopReason
from observer.errors import ConfigError
from tests.faults.harness import hil_run, replay_ok, safe_stop_event

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"


def _doc(**sections: dict[str, object]) -> dict[str, object]:
    doc = yaml.safe_load(PAPER.read_text())
    for name, values in sections.items():
        doc.setdefault(name, {}).update(values)
    return doc


# ---- configuration ----------------------------------------------------------------------------------------------

def test_duration_inf_and_the_log_keys() -> None:
    for value in ("inf", ".inf", math.inf):
        assert parse_config(_doc(loop={"duration": value})).loop.duration == math.inf
    cfg = parse_config(_doc(log={"split": "10 min", "min_free": "1 GiB"}))
    assert cfg.log.split_time == 600.0 and cfg.log.split_size == 0.0 and cfg.log.min_free == 2**30
    assert space.split_cycles(cfg) == 600_000  # cycles at 1 kHz
    cfg = parse_config(_doc(log={"split": "500 MB"}))
    assert cfg.log.split_size == 500e6
    assert space.split_cycles(cfg) == math.floor(500e6 / (space.RUN_LOG_BASE + 4 * space.RUN_LOG_PER_OBSERVER))
    default = load_config(PAPER)
    assert default.log.split_time == default.log.split_size == 0.0 and default.log.min_free == 64e6
    assert space.split_cycles(default) == 0
    over = with_overrides(default, duration=math.inf, split="2 h")
    assert over.loop.duration == math.inf and over.log.split_time == 7200.0


@pytest.mark.parametrize(("section", "message"), [
    ({"log": {"split": "5 rad"}}, "log.split: expected a time such as '10 min' or a size such as '500 MB', got '5 rad'"),
    ({"log": {"split": "0 s"}}, "log.split: must be > 0, got '0 s'"),
    ({"log": {"min_free": "3 s"}}, "log.min_free: unit of '3 s' is a time, expected a data size"),
    ({"log": {"spilt": "1 min"}}, "log.spilt: unknown key (did you mean 'split'?)"),
    ({"loop": {"duration": "forever"}}, "loop.duration: expected '<number> <unit>', got 'forever'"),
])
def test_bad_long_run_keys_are_one_line(section: dict[str, dict[str, object]], message: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_config(_doc(**section), "f.yaml")
    assert str(exc.value) == f"f.yaml: {message}"


def test_bad_split_on_the_command_line_is_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--config", str(PAPER), "--emulate", "--split", "5 rad", "--log", str(tmp_path / "r.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hil run: --split: expected a time") and "\n" not in err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("name", ["paper", "accelerometer"])
def test_the_size_estimate_holds_for_a_real_run(name: str, tmp_path: Path) -> None:
    """The disk check's rates against what a 5 s lockstep run writes: run log and candump within 5 % a cycle
    (measured: 802 and 893 B of run log), with and without an accelerometer on the bus (its TPDO and columns:
    hil.log.space.RUN_LOG_PER_ACCELEROMETER; without it the estimate was 10 % short)."""
    config = ROOT / "configs" / f"{name}.yaml"
    cfg = load_config(config)
    log, dump = tmp_path / "r.mcap", tmp_path / "r.log"
    # a process of its own, as a user runs it (in this one, hil run would pin pytest: tests/conftest.py)
    subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(config), "--emulate", "--lockstep",
                    "--duration", "5", "--log", str(log), "--candump", str(dump)], cwd=ROOT, check=True,
                   capture_output=True, timeout=300)
    cycles = 5 * cfg.loop.rate
    assert (cfg.sensors.accelerometer is not None) == (name == "accelerometer")
    assert log.stat().st_size / cycles == pytest.approx(space.run_log_bytes_per_cycle(cfg), rel=0.05)
    assert dump.stat().st_size / cycles == pytest.approx(space.CANDUMP_PER_FRAME * space.frames_per_cycle(cfg),
                                                         rel=0.05)


# ---- a small filesystem ----------------------------------------------------------------------------------------

@contextlib.contextmanager
def small_fs(tmp: Path, size: str, monkeypatch: pytest.MonkeyPatch | None) -> Iterator[tuple[Path, bool]]:
    """(a directory on a filesystem of ``size``, whether it is a real mount)."""
    where = tmp / f"fs-{size}"
    where.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                             capture_output=True).returncode == 0
    if not mounted:
        if monkeypatch is None:
            pytest.skip("cannot mount a tmpfs here (not root): the free-space watch needs a real small filesystem")
        warnings.warn("cannot mount a tmpfs here (not root): shutil.disk_usage is monkeypatched instead", stacklevel=2)
        total = int(size.rstrip("m")) * 2**20
        real = shutil.disk_usage
        monkeypatch.setattr(shutil, "disk_usage", lambda p: real(p)._replace(total=total, free=total)
                            if str(p).startswith(str(where)) else real(p))
    try:
        yield where, mounted
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(where)], check=False)


def test_a_run_that_cannot_fit_is_refused_before_anything_starts(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    with small_fs(tmp_path, "2m", monkeypatch) as (fs, _real):
        code = main(["run", "--config", str(PAPER), "--emulate", "--lockstep", "--duration", "60",
                     "--log", str(fs / "run.mcap")])
        err = capsys.readouterr().err.strip()
        assert code == 2
        assert "\n" not in err and err.startswith(f"hil run: disk: run log + truth log in {fs}: the run writes about ")
        cfg = load_config(PAPER)
        need = 60 * 1000 * (space.run_log_bytes_per_cycle(cfg) + 2 * space.truth_log_bytes_per_cycle(cfg))  # + its copy
        assert f"about {need / 1e6:.1f} MB, 2.1 MB free" in err  # both figures
        assert not list(fs.iterdir())  # nothing written
        # with a candump trace on the same filesystem its estimate is added
        assert main(["run", "--config", str(PAPER), "--emulate", "--duration", "60", "--log", str(fs / "run.mcap"),
                     "--candump", str(fs / "run.log")]) == 2
        assert "run log + truth log + candump in" in capsys.readouterr().err


def test_tight_and_unbounded_runs_are_told_how_it_stands(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    with small_fs(tmp_path, "64m", monkeypatch) as (fs, _real):
        cfg = parse_config(_doc(log={"min_free": "1 MB"}))
        rate = (space.run_log_bytes_per_cycle(cfg) + space.truth_log_bytes_per_cycle(cfg)) * 1000  # bytes/s at 1 kHz
        truth = space.truth_log_bytes_per_cycle(cfg) * 1000
        tight = with_overrides(cfg, duration=40e6 / (rate + truth))  # 40 MB + 1 MB: fits 1.25x, not 2x, into 67 MB
        _check_disk(tight, fs / "run.mcap", True, None)
        err = capsys.readouterr().err
        assert err.startswith("hil run: disk (tight): run log + truth log in") and "the run writes about 40.0 MB" in err
        _check_disk(with_overrides(cfg, duration=1.0), fs / "run.mcap", True, None)
        assert capsys.readouterr().err == ""  # plenty of room: nothing said
        _check_disk(with_overrides(cfg, duration=math.inf), fs / "run.mcap", True, None)
        err = capsys.readouterr().err
        lasts = (64 * 2**20 - 1e6) / rate
        assert f"the disk lasts about {space.duration(lasts)}" in err and "B an hour" in err
        with pytest.raises(ConfigError, match="disk: run log in"):  # not even 10 s of an unbounded run
            _check_disk(with_overrides(parse_config(_doc(log={"min_free": "62 MB"})), duration=math.inf),
                        fs / "run.mcap", False, None)


def test_the_writer_says_when_free_space_is_low_and_still_finishes_the_log(tmp_path: Path) -> None:
    """RunLog with a min_free beyond any disk: the writer process says ``low`` once; the producer sees it without
    blocking (RunLog.disk_low) and the log is still written to the end and closed."""
    log = RunLog(tmp_path / "low.mcap", ("rigid",), {}, min_free=10**18)
    est = [(0.0, 0.0, 0.0, 0.0)]
    deadline = time.monotonic() + 30
    k = 0
    while not log.disk_low and time.monotonic() < deadline:
        log.cycle(k, (k, k * 1e-3, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), est, 0, 0)
        k += 1
        time.sleep(0.0005)
    assert log.disk_low.startswith(f"{tmp_path}: ") and "below log.min_free 1000000000.00 GB" in log.disk_low
    for j in range(k, k + 500):  # the log goes on being written after the warning
        log.cycle(j, (j, j * 1e-3, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), est, 0, 0)
    log.close()
    r = RunLogReader(tmp_path / "low.mcap", ReadMode.INDEXED)
    assert r.summary()["cycles"] == k + 500  # type: ignore[index]


def test_the_writer_stops_the_run_before_the_disk_is_full(tmp_path: Path) -> None:
    """An unbounded run on a 16 MiB filesystem keeping 4 MB free: the writer's watch ends it through the safe stop
    (DISK_FULL, exit 1) with a complete log — footer, index, summary record — and a complete truth log."""
    with small_fs(tmp_path, "16m", None) as (fs, _real):
        config = tmp_path / "min_free.yaml"
        # (a heartbeat timeout for a loaded machine: with 6 engineers' runs on 2 cores even main's 8 s lockstep
        # runs stopped with DRIVE_LOST after silences of 0.4-1 s)
        text = PAPER.read_text().replace("heartbeat_timeout: 350 ms", "heartbeat_timeout: 3 s")
        assert "heartbeat_timeout: 3 s" in text
        config.write_text(text + "\nlog:\n  min_free: 4 MB\n")
        log = fs / "run.mcap"
        proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(config), "--emulate",
                               "--lockstep", "--duration", "inf", "--log", str(log)],
                              cwd=ROOT, capture_output=True, text=True, timeout=240)
        assert proc.returncode == EXIT_CODES[StopReason.DISK_FULL] == 1, proc.stderr[-2000:]
        assert "the disk lasts about" in proc.stderr
        assert "safe stop: DISK_FULL" in proc.stderr and "below log.min_free 4.0 MB" in proc.stderr
        assert "Traceback" not in proc.stderr
        r = RunLogReader(log, ReadMode.INDEXED)  # complete: footer and index
        assert r.complete and r.summary() is not None
        ev = [e for e in r.events() if e.kind.name == "SAFE_STOP"]
        assert len(ev) == 1 and ev[0].message.startswith("DISK_FULL")
        n = r.statistics().message_counts["/hil/cycle"]
        assert n > 5000 and r.summary()["cycles"] == n  # type: ignore[index]
        truth = RunLogReader(fs / "run.truth.mcap", ReadMode.INDEXED)
        assert truth.statistics().message_counts[TRUTH_TOPIC] >= n
        assert shutil.disk_usage(fs).free > 2e6  # stopped well before the disk was full
        assert f"cycles {n}" in proc.stdout  # the summary was printed


def test_duration_inf_ends_cleanly_on_sigint(tmp_path: Path) -> None:
    o = hil_run(tmp_path, "--lockstep", "--duration", "inf", signal_after=(0.0, signal.SIGINT),
                wait_for="2.0 s (until Ctrl-C)", timeout=120)
    assert o.exit_code == EXIT_CODES[StopReason.SIGINT] == 130, o.stderr
    assert "Traceback" not in o.stderr and "safe stop: SIGINT" in o.stderr
    safe_stop_event(o, StopReason.SIGINT)
    r = RunLogReader(o.log, ReadMode.INDEXED)  # complete: the writer finished it after the loop closed it
    summary = r.summary()
    assert summary is not None and summary["cycles"] >= 2000 and summary["dropped_cycles"] == 0
    assert f"cycles {summary['cycles']}" in o.stderr  # the summary printed (stdout is captured with stderr)
    assert "wake lateness  p50" in o.stderr and "against the true link angle" in o.stderr
    assert RunLogReader(o.truth, ReadMode.INDEXED).complete
    assert replay_ok(o, tmp_path / "replay") == 0
