"""End to end on the clock (issue 17): ``hil run --emulate --wall-clock`` as a user types it, logging on.

The paper's result must hold in real time, not only in lockstep: the run completes, the proposed observer stays
within 10× of its lockstep RMSE against the load encoder (2.5e-7 rad), the conventional one is ≥ 10× worse, and
every cycle logs its SYNC's wire time and an interval h that is the difference of two of them. The run is real
time on this machine's two cores: it measures the machine as well (bench/realtime.py makes ten such runs).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.log.read import RunLogReader

# A wall-clock run measures the machine too: a 2-core VM shared with other work can stall the emulator's process
# for more than the 5 ms hold-over (bench/realtime.py counts how often). The fixture makes up to ATTEMPTS runs and
# keeps the first that completes; every check below is then made on it, and a failure of all of them fails.
ATTEMPTS = 3

ROOT = Path(__file__).resolve().parent.parent
DURATION = 6.0


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str], dict, Path]:  # type: ignore[type-arg]
    for attempt in range(ATTEMPTS):
        tmp = tmp_path_factory.mktemp(f"wall{attempt}")
        log, summary = tmp / "run.mcap", tmp / "summary.json"
        proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(ROOT / "configs/paper.yaml"),
                               "--emulate", "--wall-clock", "--duration", str(DURATION), "--log", str(log),
                               "--summary-json", str(summary)], cwd=ROOT, capture_output=True, text=True,
                              timeout=300)
        s = json.loads(summary.read_text()) if summary.exists() else {}
        if proc.returncode == 0:
            break
        print(f"\nwall-clock attempt {attempt + 1}: {s.get('stop')} {s.get('message')}")
    return proc, s, log


def test_completes(run) -> None:  # type: ignore[no-untyped-def]
    proc, s, _log = run
    assert proc.returncode == 0 and s["stop"] == "COMPLETED", (proc.returncode, proc.stderr[-500:])


def test_the_paper_s_result_holds_on_the_clock(run) -> None:  # type: ignore[no-untyped-def]
    _proc, s, _log = run
    enc = {n: e["rmse_rad"] for n, e in s["errors"]["vs_load_encoder"].items()}
    print(f"\nwall-clock RMSE vs load encoder: {enc}; missed {s['missed']}, held over {s['held_over']}")
    assert enc["proposed"] <= 2.5e-7
    assert enc["conventional"] / enc["proposed"] >= 10.0
    assert all(math.isfinite(v) for v in enc.values())


def test_every_cycle_logs_its_sync_wire_time_and_interval(run) -> None:  # type: ignore[no-untyped-def]
    _proc, _s, log = run
    cycles = list(RunLogReader(log).cycles())
    wire = np.array([c["sync_wire"] for c in cycles])
    h = np.array([c["h"] for c in cycles])
    k = np.array([c["cycle"] for c in cycles])
    ok = ~np.isnan(wire)
    assert ok.mean() > 0.99  # the echo of the SYNC, nearly always in its window
    both = ok[1:] & ok[:-1] & (np.diff(k) == 1)
    assert np.array_equal(h[1:][both], np.diff(wire)[both])  # h is the difference of two wire times, exactly
    assert 0.9e-3 < float(np.median(h)) < 1.1e-3
    assert {int(c["gap"]) for c in cycles} <= {0, 1, 2, 3}
