"""Process-level faults of ``hil run --emulate`` (real signals, real processes, udp_multicast with hop_limit=0):
SIGINT/SIGTERM during bring-up and during the loop, SIGKILL of hil, SIGKILL of the emulator, a full log disk."""

from __future__ import annotations

import resource
import signal
import time
from pathlib import Path

from hil.cli.exitcodes import EXIT_CODES
from hil.log.pipe import HANDOVER_EVERY
from hil.log.read import ReadMode, RunLogReader
from hil.run.loop import StopReason
from tests.faults.harness import (
    Outcome,
    assert_safe_state,
    hil_run,
    replay_ok,
    safe_stop_event,
    truth_with_publish_times,
)

WATCHDOG_CYCLES = 5  # configs/paper.yaml drives.watchdog_cycles


def test_sigint_during_the_loop_is_a_safe_stop_with_exit_130(tmp_path: Path) -> None:
    o = hil_run(tmp_path, "--lockstep", "--duration", "5", signal_after=(0.0, signal.SIGINT), wait_for="1.0 /")
    assert o.exit_code == EXIT_CODES[StopReason.SIGINT] == 130, o.stderr
    assert "Traceback" not in o.stderr and "safe stop: SIGINT" in o.stderr
    ev = safe_stop_event(o, StopReason.SIGINT)
    assert any(e.kind.name == "STATE" and "loop starts" in e.message for e in o.events())
    assert ev.t > 0.0
    assert sum(1 for _ in RunLogReader(o.log).cycles()) >= 1000  # it came during the loop, after 1 s of plant time
    assert assert_safe_state(o) <= 2
    assert replay_ok(o, tmp_path / "replay") == 0


def test_sigterm_during_bring_up_never_enables_the_loop_exit_143(tmp_path: Path) -> None:
    # To hit bring-up for sure, the emulator is frozen (SIGSTOP) the moment hil announces bring-up: the master
    # then waits for answers that do not come, and the SIGTERM lands there. SIGCONT lets the emulator see the
    # shutdown frames (and hil's SIGTERM) afterwards.
    import os
    import subprocess
    import sys

    from tests.faults.harness import CONFIG, ROOT

    log = tmp_path / "run.mcap"
    errpath = tmp_path / "stderr.txt"
    with open(errpath, "w+b") as err:
        proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", "--config", str(CONFIG), "--emulate",
                                 "--emulator-process", "--lockstep", "--duration", "2", "--log", str(log)], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=err)
        end = time.monotonic() + 60
        while b"bring-up" not in errpath.read_bytes() and time.monotonic() < end and proc.poll() is None:
            time.sleep(0.001)
        (emu,) = _emulators(proc.pid)
        os.kill(emu, signal.SIGSTOP)
        time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.3)
        os.kill(emu, signal.SIGCONT)
        out, _ = proc.communicate(timeout=60)
        err.seek(0)
        text = out.decode() + err.read().decode()
    o = Outcome(None, proc.returncode, log, tmp_path / "run.truth.mcap", stderr=text)
    assert o.exit_code == EXIT_CODES[StopReason.SIGTERM] == 143, o.stderr
    assert "Traceback" not in o.stderr
    safe_stop_event(o, StopReason.SIGTERM)
    assert not any("loop starts" in e.message for e in o.events())
    assert not list(o.reader().cycles())
    frames = o.frames()
    assert any(not f.rx and f.id == 0 and f.data == bytes([0x02, n]) for f in frames for n in (1, 2))
    truth = o.truth_records()
    assert all(r["tau_m"] == 0.0 and r["tau_l"] == 0.0 for r in truth)


def test_sigint_while_the_emulator_starts_starts_nothing(tmp_path: Path) -> None:
    import subprocess
    import sys

    from tests.faults.harness import CONFIG, ROOT

    log = tmp_path / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", "--config", str(CONFIG), "--emulate",
                             "--emulator-process", "--lockstep", "--log", str(log)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    end = time.monotonic() + 60
    while not _emulators(proc.pid) and time.monotonic() < end:  # the emulator runs: hil waits for its "ready"
        time.sleep(0.005)
    proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert b"Traceback" not in err and b"during set-up; nothing was started" in err
    assert not log.exists() and not (tmp_path / "run.truth.mcap").exists()


def _wait_complete(path: Path, timeout: float = 15.0) -> RunLogReader:
    end = time.monotonic() + timeout
    while True:
        try:
            r = RunLogReader(path, ReadMode.AUTO)
            if not r.truncated:
                return r
        except Exception:
            if time.monotonic() > end:
                raise
        if time.monotonic() > end:
            return r
        time.sleep(0.1)


def test_sigkill_of_hil_the_rpdo_watchdog_zeroes_the_torque(tmp_path: Path) -> None:
    o = hil_run(tmp_path, "--emulator-process", "--lockstep", "--duration", "5", signal_after=(0.3, signal.SIGKILL),
                wait_for="1.0 /")
    assert o.exit_code == -signal.SIGKILL
    # hil's death SIGTERMs the emulator (PR_SET_PDEATHSIG): it lets the watchdog expire, then closes its log
    truth_reader = _wait_complete(o.truth)
    assert not truth_reader.truncated
    pub, truth = truth_with_publish_times(o.truth)
    # the SYNC-less periods the emulator ran after hil died share one publish time: the tail of the log
    k = next(i for i in range(1, len(pub)) if pub[-1 - i] != pub[-1])
    last_sync = truth[-1 - k]
    assert last_sync["tau_m"] != 0.0  # the PID was applying torque when hil died
    assert 1 <= k <= WATCHDOG_CYCLES + 1, k  # the pending RPDO acts one period, then 5 periods without RPDO
    assert all(r["tau_m"] != 0.0 for r in truth[-k:-1])  # torque held while the watchdog counts
    assert truth[-1]["tau_m"] == 0.0 and truth[-1]["tau_l"] == 0.0
    assert round((truth[-1]["t"] - last_sync["t"]) * 1000) == k  # one period each, in plant time
    # the run log: its writer process finished it with everything hil had handed over (hil hands over every
    # HANDOVER_EVERY cycles: to within that many of the kill), an event that says hil died, and no summary
    # record; it replays
    r = _wait_complete(o.log)
    assert r.complete and r.summary() is None
    assert "ended without closing its log" in list(r.events())[-1].message
    cycles = list(r.cycles())
    assert cycles and last_sync["t"] - cycles[-1]["t"] < (HANDOVER_EVERY + 2) * 1e-3
    assert replay_ok(o, tmp_path / "replay") == 0


def _emulators(pid: int) -> list[int]:
    """Children of ``pid`` that run sim_plant (exec'd already)."""
    out = []
    for c in _children(pid):
        try:
            if b"sim_plant.cli" in Path(f"/proc/{c}/cmdline").read_bytes():
                out.append(c)
        except OSError:
            pass
    return out


def _children(pid: int) -> list[int]:
    text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    return [int(p) for p in text.split()]


def test_sigkill_of_the_emulator_is_drive_lost_and_a_safe_stop(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    log = tmp_path / "run.mcap"
    from tests.faults.harness import CONFIG, ROOT

    err = open(tmp_path / "stderr.txt", "w+b")  # noqa: SIM115
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", "--config", str(CONFIG), "--emulate",
                             "--emulator-process", "--lockstep", "--duration", "5", "--log", str(log)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=err)
    end = time.monotonic() + 60
    while b"1.0 /" not in (tmp_path / "stderr.txt").read_bytes() and time.monotonic() < end:
        time.sleep(0.02)
    kids = _emulators(proc.pid)
    assert len(kids) == 1
    os.kill(kids[0], signal.SIGKILL)
    out, _ = proc.communicate(timeout=60)
    err.seek(0)
    text = out.decode() + err.read().decode()
    err.close()
    assert proc.returncode == EXIT_CODES[StopReason.DRIVE_LOST] == 1, text
    assert "Traceback" not in text
    o = Outcome(None, proc.returncode, log, tmp_path / "run.truth.mcap", stderr=text)
    ev = safe_stop_event(o, StopReason.DRIVE_LOST)
    assert "no heartbeat" in ev.message and "exited with code -9" in ev.message
    frames = o.frames()
    assert any(not f.rx and f.id == 0 and f.data == bytes([0x02, 1]) for f in frames)  # NMT stop still sent
    truth = o.truth_records()  # cut by the kill: read streaming, up to the last complete chunk
    cycles = list(o.reader().cycles())
    assert truth and cycles[-1]["t"] - truth[-1]["t"] < 1.0
    assert replay_ok(o, tmp_path / "replay") == 0


def _limit_file_size() -> None:
    _soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (400_000, hard))


def test_full_log_disk_is_a_safe_stop_that_says_so(tmp_path: Path) -> None:
    o = hil_run(tmp_path, "--emulator-process", "--lockstep", "--duration", "4", preexec=_limit_file_size)
    assert o.exit_code == EXIT_CODES[StopReason.LOG_ERROR] == 1, o.stderr
    assert "Traceback" not in o.stderr
    assert "safe stop: LOG_ERROR" in o.stderr and "write failed" in o.stderr
    assert o.log.stat().st_size <= 400_000
    r = o.reader()
    assert r.truncated
    cycles = list(r.cycles())
    assert len(cycles) > 100  # the log is readable up to its last complete chunk
    truth = o.truth_records()  # the emulator (the rig) is not limited: its log is complete
    n_loop = len(truth) - 4
    assert all(rec["tau_m"] == 0.0 and rec["tau_l"] == 0.0 for rec in truth[n_loop + 1:])
    assert truth[-1]["t"] - cycles[-1]["t"] < 1.0


def test_the_loop_has_a_cpu_of_its_own(tmp_path: Path) -> None:
    """loop.cpu: auto — hil on the last CPU, its emulator and both log writers on the others (2+ CPUs)."""
    import os
    import subprocess
    import sys

    from tests.faults.harness import CONFIG, ROOT

    err = open(tmp_path / "stderr.txt", "w+b")  # noqa: SIM115
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", "--config", str(CONFIG), "--emulate",
                             "--emulator-process", "--lockstep", "--duration", "3", "--log",
                             str(tmp_path / "run.mcap")], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
    try:
        end = time.monotonic() + 60
        while b"1.0 /" not in (tmp_path / "stderr.txt").read_bytes() and time.monotonic() < end:
            time.sleep(0.02)
        allowed = sorted(os.sched_getaffinity(0))
        mine = sorted(os.sched_getaffinity(proc.pid))
        kids = {c: sorted(os.sched_getaffinity(c)) for c in _children(proc.pid)}
        grandkids = {g: sorted(os.sched_getaffinity(g)) for c in kids for g in _children(c)}
    finally:
        assert proc.wait(timeout=60) == 0
        err.close()
    if len(allowed) >= 2:
        assert mine == [allowed[-1]]
        assert len(kids) == 2 and len(grandkids) == 1  # emulator + run-log writer; the emulator's truth writer
        assert all(cpus == allowed[:-1] for cpus in (*kids.values(), *grandkids.values())), (kids, grandkids)
    else:
        assert mine == allowed
