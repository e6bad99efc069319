"""``hil run --emulate --lockstep`` runs the emulated rig in its own process (over an in-process link, as a study's
case does); ``--emulator-process`` runs it as ``sim-plant`` on udp_multicast. Same frames, same estimates, same
truth: every value of every cycle is bit-identical, only the timing columns differ."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from hil.log.read import RunLogReader
from hil.log.truth import TOPIC as TRUTH_TOPIC

ROOT = Path(__file__).resolve().parents[1]
TIMING = {"late_us", "compute_us", "sync_wire", "wire_late_us", "t_ns"}  # the machine's, not the run's


def _run(tmp: Path, name: str, *extra: str) -> tuple[Path, dict]:
    log = tmp / f"{name}.mcap"
    summary = tmp / f"{name}.json"
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(ROOT / "configs/paper.yaml"),
                           "--emulate", "--lockstep", "--duration", "1.5", "--log", str(log), "--summary-json",
                           str(summary), *extra], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    return log, json.loads(summary.read_text(encoding="utf-8"))


def test_in_process_and_process_emulators_give_the_same_run(tmp_path: Path) -> None:
    a_log, a = _run(tmp_path, "inproc")
    b_log, b = _run(tmp_path, "proc", "--emulator-process")
    assert RunLogReader(a_log).metadata()["run"]["emulator"] == "in_process"
    assert RunLogReader(b_log).metadata()["run"]["emulator"] == "process"
    assert a["errors"] == b["errors"] and a["cycles"] == b["cycles"] == 1500
    ca, cb = list(RunLogReader(a_log).cycles()), list(RunLogReader(b_log).cycles())
    assert len(ca) == len(cb) == 1500
    for x, y in zip(ca, cb, strict=True):
        assert {k: v for k, v in x.items() if k not in TIMING} == {k: v for k, v in y.items() if k not in TIMING}
        assert x["sync_wire"] is not None and y["sync_wire"] is not None  # both see their SYNC's echo
    ta = [r for _t, r in RunLogReader(a_log.with_name("inproc.truth.mcap")).messages(TRUTH_TOPIC)]
    tb = [r for _t, r in RunLogReader(b_log.with_name("proc.truth.mcap")).messages(TRUTH_TOPIC)]
    assert ta == tb and len(ta) >= 1500
    # the same frames on the bus from the first SYNC on, in the same order (the cycles' SYNC, TPDOs and RPDOs, then
    # the shutdown). Before it bring-up differs as CiA 301 allows: the in-process drives' boot-up messages wait for
    # the master (NMT pre-operational at once), the child's went out before it listened (NMT reset communication
    # first). The heartbeats (0x700 + node) go by the wall clock: their number and place differ from run to run.
    def cyclic(log: Path) -> list[tuple[int, bytes, bool]]:
        frames = [(f.id, f.data, f.rx) for f in RunLogReader(log).frames() if not 0x700 <= f.id < 0x780]
        return frames[next(i for i, f in enumerate(frames) if f[0] == 0x080):]

    fa, fb = cyclic(a_log), cyclic(b_log)
    assert len(fa) > 5 * 1500 and fa == fb
