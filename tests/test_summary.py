"""The run summary a user reads at a glance: no NaN for an empty window, compute time above the period flagged,
the rigid/this column explained."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hil.analysis.summary import RIGID_NOTE, RunSummary, print_summary


def _summary(samples: int, compute_max: float) -> RunSummary:
    rmse = 2e-7 if samples else math.nan
    table = {n: {"rmse_rad": rmse * f, "rmse_arcsec": rmse * f * 206264.8, "rmse_counts": rmse * f * 1.3e6,
                 "max_rad": 0.0, "max_arcsec": 0.0, "max_counts": 0.0, "samples": samples}
             for n, f in (("proposed", 1.0), ("conventional", 30.0), ("rigid", 2.5))}
    return RunSummary("COMPLETED", "", 300, 0, 0, 1000.0, 0.515, {"p50": 0.0, "p99": 0.0, "p999": 0.0, "max": 0.0},
                      {"p50": 90.0, "p99": 250.0, "p999": 300.0, "max": compute_max}, Path("run.mcap"),
                      {"vs_load_encoder": table})


def test_a_window_without_samples_reads_no_samples(capsys: pytest.CaptureFixture[str]) -> None:
    print_summary(_summary(0, 400.0))
    out = capsys.readouterr().out
    assert "nan" not in out.lower()
    assert out.count("no samples (the run ended within the 1 s settling time)") == 3
    assert RIGID_NOTE not in out and "above the period" not in out


def test_compute_above_the_period_is_flagged_and_rigid_this_explained(capsys: pytest.CaptureFixture[str]) -> None:
    print_summary(_summary(2000, 1500.0))
    out = capsys.readouterr().out
    assert "compute time   p50 90.0 us  p99 250.0 us  p99.9 300.0 us  max 1500.0 us  ** max above the period (1000 us) **" in out
    assert "rigid/this 2.50" in out and "rigid/this 0.08" in out
    assert out.count(RIGID_NOTE) == 1


def test_a_run_without_cycles_reads_no_samples(capsys: pytest.CaptureFixture[str]) -> None:
    nan = {"p50": math.nan, "p99": math.nan, "p999": math.nan, "max": math.nan}
    print_summary(RunSummary("TPDO_LOST", "x", 0, 3, 7, 1000.0, 0.515, nan, nan, None, {"vs_load_encoder": {}}))
    out = capsys.readouterr().out
    assert "nan" not in out and "wake lateness  no samples (no cycle ran)" in out
