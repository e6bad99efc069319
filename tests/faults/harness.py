"""The fault campaign's rig and its checks: ``hil.run.session.run_session`` (the body of ``hil run``) against the
emulator over python-can ``virtual`` in a thread (in-process cases), or ``hil run --emulate`` as a process.

A safe stop is checked on the wire and in the truth log, never only in the loop's own words:

- zero torque: the truth log has one record per SYNC (torque applied from that SYNC on); the loop's SYNCs are
  all SYNCs sent minus the four of the shutdown, and every record from ``last loop SYNC + 2`` on must be zero;
- disabled: the last TPDO1 statusword of each drive is *switch on disabled* or *fault*;
- NMT stop: an NMT stop frame (0x000 [02 node]) was sent to each drive after the fault.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can

from drivers.codec import Cia402State, NmtState, decode_statusword
from drivers.faultbus import with_full_queue
from hil.cli.exitcodes import EXIT_CODES
from hil.config import Config, EmulatorMode, WaitStrategy, load_config
from hil.config.faults import parse_faults, tx_full_windows
from hil.log.read import EventRow, FrameRow, ReadMode, RunLogReader
from hil.log.runlog import config_metadata
from hil.log.truth import TOPIC as TRUTH_TOPIC
from hil.run.loop import StopReason
from hil.run.session import SessionResult, run_session, truth_path_for
from hil.run.signals import SignalGuard
from sim_plant.emulator import Emulator

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "paper.yaml"
SHUTDOWN_SYNCS = 4  # drivers.master._SHUTDOWN_STEPS
DEADLINE = 0.5  # s: lockstep TPDO window in-process (each missing TPDO costs one; stalls of 0.2 s seen here)
SYNC_ID, NMT_ID = 0x080, 0x000
DISABLED = (Cia402State.SWITCH_ON_DISABLED, Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE)


def campaign_config(duration: float = 1.5, rate: float = 1000.0, *, following_error: float | None = None,
                    tpdo_holdover: float | None = None, config: Path = CONFIG) -> Config:
    cfg = load_config(config)
    safety = cfg.safety
    if following_error is not None:
        safety = dataclasses.replace(safety, following_error=following_error)
    if tpdo_holdover is not None:
        safety = dataclasses.replace(safety, tpdo_holdover=tpdo_holdover)
    # In process the emulator is a thread on the loop's GIL: a spinning loop would starve it (sleep, not spin).
    return dataclasses.replace(
        cfg, loop=dataclasses.replace(cfg.loop, duration=duration, rate=rate, wait=WaitStrategy.SLEEP), safety=safety,
        emulator=dataclasses.replace(cfg.emulator, mode=EmulatorMode.LOCKSTEP),
        drives=dataclasses.replace(cfg.drives, heartbeat_timeout=1.0))  # a loaded machine stalls for 100s of ms


def metadata(cfg: Config) -> dict[str, dict[str, str]]:
    """What ``hil run`` records, so that ``hil replay`` can run the log."""
    return {"config": {**config_metadata(cfg), "yaml": Path(cfg.source).read_text(encoding="utf-8"),
                       "overrides": json.dumps({"rate": None, "duration": cfg.loop.duration, "mode": "lockstep"})},
            "observer": {"gain": ",".join(repr(g) for g in cfg.observer.gain), "run": ",".join(cfg.observer.run)},
            "run": {"emulate": "True", "mode": "lockstep", "rate_hz": repr(cfg.loop.rate), "bus_load": "0.515",
                    "truth_log": "run.truth.mcap"}}


@dataclasses.dataclass
class Outcome:
    """One case's result and everything it left behind."""

    result: SessionResult | None
    exit_code: int
    log: Path
    truth: Path
    stderr: str = ""
    wall_s: float = 0.0
    drive_states: tuple[tuple[Cia402State, NmtState], ...] = ()  # in-process: the emulated drives at the end

    def reader(self) -> RunLogReader:
        return RunLogReader(self.log, ReadMode.AUTO)

    def frames(self) -> list[FrameRow]:
        return list(self.reader().frames())

    def events(self) -> list[EventRow]:
        return list(self.reader().events())

    def cycles(self) -> list[dict[str, Any]]:
        return list(self.reader().cycles())

    def truth_records(self) -> list[dict[str, Any]]:
        return [rec for _t, rec in RunLogReader(self.truth, ReadMode.AUTO).messages(TRUTH_TOPIC)]


def run_in_process(tmp: Path, cfg: Config, faults: Sequence[str] = (), *,
                   wrap_bus: Callable[[can.BusABC], can.BusABC] | None = None,
                   on_progress: Callable[[SignalGuard, int], None] | None = None,
                   extra_frames: Callable[[can.BusABC, int], None] | None = None,
                   mode: EmulatorMode = EmulatorMode.LOCKSTEP, deadline: float = DEADLINE) -> Outcome:
    """``run_session`` against an emulator thread on a fresh ``virtual`` channel; returns when both are closed."""
    log, truth = tmp / "run.mcap", truth_path_for(tmp / "run.mcap")
    channel = f"faults-{uuid.uuid4().hex}"
    ebus = can.Bus(interface="virtual", channel=channel)
    mbus: can.BusABC = can.Bus(interface="virtual", channel=channel)
    emu = Emulator(cfg, ebus, mode=mode, truth_log=truth, faults=parse_faults(faults))
    stop = threading.Event()
    thread = threading.Thread(target=emu.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    guard = SignalGuard()  # handlers not installed: cases set ``received`` themselves
    bus = wrap_bus(mbus) if wrap_bus is not None else mbus
    bus = with_full_queue(bus, tx_full_windows(parse_faults(faults)), cfg.loop.rate)  # as hil run --emulate does
    foreign = can.Bus(interface="virtual", channel=channel) if extra_frames is not None else None

    def progress(_t: float, k: int, _missed: int) -> None:
        if on_progress is not None:
            on_progress(guard, k)
        if extra_frames is not None and foreign is not None:
            extra_frames(foreign, k)

    t0 = time.monotonic()
    try:
        result = run_session(cfg, bus, log, metadata(cfg), guard, lockstep=mode is EmulatorMode.LOCKSTEP,
                             tpdo_deadline=deadline,
                             progress=progress)
    finally:
        time.sleep(0.05)  # the emulator acts on the last frames of the shutdown
        stop.set()
        thread.join(5.0)
        emu.expire_watchdog(time.monotonic_ns())  # as sim-plant does when it is stopped with a drive enabled
        emu.close()
        for b in (bus, mbus, ebus, foreign):
            if b is not None:
                b.shutdown()
    return Outcome(result, EXIT_CODES[result.reason], log, truth, wall_s=time.monotonic() - t0,
                   drive_states=tuple((d.state, d.nmt) for d in emu.drives))


def hil_run(tmp: Path, *args: str, signal_after: tuple[float, signal.Signals] | None = None,
            wait_for: str | None = None, preexec: Callable[[], None] | None = None,
            timeout: float = 60.0) -> Outcome:
    """``hil run --emulate`` as a process; optionally a signal once ``wait_for`` appears on stderr (+ delay)."""
    log = tmp / "run.mcap"
    cmd = [sys.executable, "-m", "hil.cli", "run", "--config", str(CONFIG), "--emulate", "--log", str(log), *args]
    t0 = time.monotonic()
    errf = open(tmp / "stderr.txt", "w+b")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=errf, preexec_fn=preexec,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    if signal_after is not None:
        delay, sig = signal_after
        end = time.monotonic() + timeout
        while wait_for is not None and wait_for.encode() not in (tmp / "stderr.txt").read_bytes():
            if time.monotonic() > end or proc.poll() is not None:
                break
            time.sleep(0.01)
        time.sleep(delay)
        proc.send_signal(sig)
    out, _ = proc.communicate(timeout=timeout)
    errf.seek(0)
    err = errf.read().decode(errors="replace")
    errf.close()
    return Outcome(None, proc.returncode, log, truth_path_for(log), stderr=out.decode() + err,
                   wall_s=time.monotonic() - t0)


# ---- checks ------------------------------------------------------------------------------------------------


def loop_syncs(frames: Sequence[FrameRow]) -> int:
    """SYNCs the loop sent: those before the shutdown's first one (the SYNC before the first RPDO1 carrying
    controlword *shutdown* 0x0006); all of them if no shutdown reached the wire (a dead bus)."""
    syncs = [i for i, f in enumerate(frames) if f.id == SYNC_ID and not f.rx]
    shut = next((i for i, f in enumerate(frames) if not f.rx and f.id in (0x201, 0x202) and f.data[:2] == b"\x06\x00"),
                None)
    if shut is None:
        return len(syncs)
    return sum(1 for i in syncs if i < shut) - 1


def cycles_to_zero_torque(truth: Sequence[dict[str, Any]], n_loop_syncs: int) -> int:
    """SYNCs after the loop's last one until the torque is zero for good (0: already zero at that SYNC)."""
    last_nonzero = max((i for i, r in enumerate(truth) if r["tau_m"] != 0.0 or r["tau_l"] != 0.0), default=-1)
    return max(0, last_nonzero + 1 - (n_loop_syncs - 1))


def last_statusword(frames: Sequence[FrameRow], node: int) -> int | None:
    sw = [int.from_bytes(f.data[:2], "little") for f in frames if f.rx and f.id == 0x180 + node and f.dlc == 8]
    return sw[-1] if sw else None


def assert_safe_state(o: Outcome, nodes: tuple[int, ...] = (1, 2), *, bus_works: bool = True) -> int:
    """Zero torque within 2 cycles, drives disabled, NMT stop; returns the cycles to zero torque."""
    frames = o.frames()
    truth = o.truth_records()
    n = loop_syncs(frames) if not o.reader().truncated else len(truth) - SHUTDOWN_SYNCS
    assert n >= 1 and len(truth) >= n, (n, len(truth))
    zero = cycles_to_zero_torque(truth, n)
    assert zero <= 2, f"torque not zero within 2 cycles: {zero}"
    assert truth[-1]["tau_m"] == 0.0 and truth[-1]["tau_l"] == 0.0
    if bus_works:
        for node in nodes:
            # disable voltage (controlword 0) by RPDO1, then NMT stop
            assert any(not f.rx and f.id == 0x200 + node and f.data[:2] == b"\x00\x00" for f in frames), node
            assert any(not f.rx and f.id == NMT_ID and f.data == bytes([0x02, node]) for f in frames), node
        for node, (state, nmt) in zip((1, 2), o.drive_states, strict=False):
            if node in nodes:  # (a silent drive is dead: it applies no torque and answers nothing)
                assert state in DISABLED and nmt is NmtState.STOPPED, (state, nmt)
        if not o.drive_states:  # a process: the drives' last TPDO1 says it (when one came after the shutdown)
            for node in nodes:
                sw = last_statusword(frames, node)
                assert sw is not None and decode_statusword(sw) in DISABLED, hex(sw or 0)
    return zero


def safe_stop_event(o: Outcome, reason: StopReason) -> EventRow:
    ev = [e for e in o.events() if e.kind.name == "SAFE_STOP"]
    assert len(ev) == 1 and ev[0].message.startswith(reason.name), [e.message for e in o.events()]
    return ev[0]


def replay_ok(o: Outcome, out: Path) -> int:
    """``hil replay LOG --out DIR`` in this process (the CLI's own entry point); returns its exit code."""
    from hil.cli.main import main

    code = main(["replay", str(o.log), "--out", str(out)])
    assert (out / "report.json").exists()
    return code


def truth_with_publish_times(path: Path) -> tuple[list[int], list[dict[str, float]]]:
    """The truth records and their publish times (the run's clock when the emulator wrote each)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        msgs = [m for _s, _c, m in make_reader(f).iter_messages(topics=["/plant/truth"])]
    return [m.publish_time for m in msgs], [json.loads(m.data) for m in msgs]
