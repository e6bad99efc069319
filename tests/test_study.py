"""``hil study`` without Dask: the spec and its errors, the cases it makes, the in-process run, results and report
helpers. (The studies on a LocalCluster and on a separately started scheduler are in test_study_dask.py.)"""

from __future__ import annotations

import dataclasses
import io
import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from hil.cli.main import main
from hil.config import EmulatorMode, load_config, with_overrides
from hil.study.cases import CaseKind, build_cases
from hil.study.inprocess import Transport, run_lockstep
from hil.study.report import spearman
from hil.study.results import ResultsFile, columns, format_value, read_results
from hil.study.runner import Progress
from hil.study.spec import parse_spec
from observer.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"
DOC = yaml.safe_load(PAPER.read_text(encoding="utf-8"))


def cases_of(spec_text: str) -> list:  # type: ignore[type-arg]
    return build_cases(DOC, str(PAPER), parse_spec(yaml.safe_load(spec_text), "spec.yaml"))


def test_grid_is_the_full_factorial_in_spec_order_and_samples_run_at_the_base_values() -> None:
    cases = cases_of("""
duration: 2 s
grid:
  loop.rate: [500 Hz, 1 kHz]
  observer.acceleration: [second_difference, lowpass]
random: {samples: 3, seed: 7, plant.k1: {scale: [0.8, 1.2]}}
""")
    grid = [c for c in cases if c.kind is CaseKind.GRID]
    mc = [c for c in cases if c.kind is CaseKind.MONTE_CARLO]
    assert [c.name for c in grid] == ["grid-0001", "grid-0002", "grid-0003", "grid-0004"]
    assert [c.name for c in mc] == ["mc-0001", "mc-0002", "mc-0003"]
    assert [dict(c.values) for c in grid] == [
        {"loop.rate": 500.0, "observer.acceleration": "second_difference"},
        {"loop.rate": 500.0, "observer.acceleration": "lowpass"},
        {"loop.rate": 1000.0, "observer.acceleration": "second_difference"},
        {"loop.rate": 1000.0, "observer.acceleration": "lowpass"}]
    base = load_config(PAPER)
    for c in cases:
        assert c.observed.loop.duration == 2.0 and c.observed.emulator.mode is EmulatorMode.LOCKSTEP
    assert grid[0].observed.loop.rate == 500.0 and grid[0].emulated.loop.rate == 500.0
    # hil run --rate 500: the TPDO window follows the period
    assert grid[0].observed.loop == with_overrides(base, rate=500.0, duration=2.0).loop
    assert grid[1].observed.observer.acceleration.name == "LOWPASS"
    for c in mc:  # the grid keys at the configuration's values
        assert c.observed.loop.rate == base.loop.rate and c.observed.observer == base.observer
        assert set(dict(c.values)) == {"plant.k1"}


def test_samples_at_every_grid_case_cross_the_grid_with_the_same_draws() -> None:
    """random.at: every_grid_case: each drawn plant runs at every grid combination (configs/study_soft.yaml: one
    plant, both sources of y2), with the same draws; the grid's own cases stay."""
    spec = """
duration: 2 s
grid:
  observer.acceleration: [second_difference, lowpass]
random: {samples: 2, seed: 3, at: every_grid_case, plant.k1: {scale: [0.8, 1.2]}}
"""
    cases = cases_of(spec)
    assert [c.name for c in cases] == ["grid-0001", "grid-0002", "mc-0001-g0001", "mc-0001-g0002", "mc-0002-g0001",
                                       "mc-0002-g0002"]
    mc = [c for c in cases if c.kind is CaseKind.MONTE_CARLO]
    assert [dict(c.values)["observer.acceleration"] for c in mc] == ["second_difference", "lowpass"] * 2
    assert mc[0].emulated.plant.k1 == mc[1].emulated.plant.k1 != mc[2].emulated.plant.k1
    assert mc[1].observed.observer.acceleration.name == "LOWPASS"
    assert mc[0].observed.plant == load_config(PAPER).plant  # the observers keep the model
    base = [c.name for c in cases_of(spec.replace("at: every_grid_case, ", ""))]
    assert base == ["grid-0001", "grid-0002", "mc-0001", "mc-0002"]
    with pytest.raises(ConfigError, match=r"random\.at"):
        parse_spec(yaml.safe_load("random: {samples: 2, at: every_grid_case, plant.k1: {scale: [0.8, 1.2]}}"))


def test_plant_keys_change_the_emulated_plant_only_other_keys_the_whole_case() -> None:
    cases = cases_of("""
duration: 2 s
grid:
  plant.f_c: [0.75 N*m]
  encoder.resolution: [65536 counts/rev]
  controller.trajectory.amplitude: [0.5 rad]
""")
    (c,) = cases
    base = load_config(PAPER)
    assert c.emulated.plant == dataclasses.replace(base.plant, f_c=0.75)
    assert c.observed.plant == base.plant  # the observers keep the configured model: a mismatch
    assert c.observed.encoder.resolution == c.emulated.encoder.resolution == 65536
    assert c.observed.controller.trajectory.amplitudes == (0.5,) == c.emulated.controller.trajectory.amplitudes
    assert dataclasses.replace(c.emulated, plant=c.observed.plant) == c.observed


def test_monte_carlo_draws_are_uniform_seeded_and_one_stream_per_key() -> None:
    spec = """
duration: 2 s
random:
  samples: 400
  seed: 3
  plant.k1: {scale: [0.8, 1.2]}
  encoder.noise: {uniform: [0 counts, 2 counts]}
"""
    cases = cases_of(spec)
    k1 = [c.emulated.plant.k1 for c in cases]
    noise = [c.observed.encoder.noise for c in cases]
    base = load_config(PAPER).plant.k1
    assert all(0.8 * base <= v <= 1.2 * base for v in k1) and all(0.0 <= v <= 2.0 for v in noise)
    assert [dict(c.values)["plant.k1"] for c in cases] == k1  # the results hold the SI value used
    # uniform: mean and variance of U(0.8, 1.2) within 4 standard errors
    f = [v / base for v in k1]
    mean = sum(f) / len(f)
    assert abs(mean - 1.0) < 4 * math.sqrt(0.4 ** 2 / 12 / len(f))
    assert cases_of(spec)[5].values == cases[5].values  # seeded
    # one stream per key: dropping a key, or drawing more samples, leaves the other key's draws as they were
    alone = cases_of(spec.replace("  encoder.noise: {uniform: [0 counts, 2 counts]}\n", "").replace("400", "401"))
    assert [c.emulated.plant.k1 for c in alone][:400] == k1
    assert cases_of(spec.replace("seed: 3", "seed: 4"))[0].values != cases[0].values


def test_named_gains_are_a_grid_axis() -> None:
    cases = cases_of("""
duration: 2 s
observers: [proposed, rigid]
gains:
  table2: [324.77 1/s, 302.86 1/s^2, 160.21 1/s, 667.88 1/s^2]
  slow: [100 1/s, 30 1/s^2, 50 1/s, 60 1/s^2]
""")
    assert [dict(c.values) for c in cases] == [{"gain": "table2"}, {"gain": "slow"}]
    assert cases[1].observed.observer.gain == (100.0, 30.0, 50.0, 60.0)
    assert all(c.observed.observer.run == ("proposed", "rigid") for c in cases)


BAD_SPECS = [
    ("unknown key", "grid: {loop.rat: [500 Hz]}", ["grid.loop.rat[0]", "loop.rat: unknown key", "rate"]),
    ("unknown section", "grid: {plnt.k1: [1 N*m/rad]}", ["plnt: unknown key", "plant"]),
    ("value without unit", "grid: {loop.rate: [500, 1000]}", ["grid.loop.rate[0]", "500", "needs its unit"]),
    ("resolution without unit", "grid: {encoder.resolution: [65536]}", ["grid.encoder.resolution[0]", "unit"]),
    ("wrong dimension", "grid: {plant.k1: [5 N*m]}", ["grid.plant.k1[0]", "torque", "stiffness"]),
    ("empty grid", "grid: {}", ["grid: empty"]),
    ("empty axis", "grid: {loop.rate: []}", ["grid.loop.rate", "non-empty list"]),
    ("nothing", "duration: 2 s", ["a grid or a random part"]),
    ("unknown spec key", "grid: {loop.rate: [500 Hz]}\nsampels: 3", ["sampels: unknown key"]),
    ("reserved key", "grid: {loop.duration: [2 s]}", ["loop.duration", "duration:"]),
    ("bus key", "grid: {bus.bitrate: [500 kbit/s]}", ["bus.bitrate", "in process"]),
    ("short duration", "duration: 1 s\ngrid: {loop.rate: [500 Hz]}", ["duration", "1 s"]),
    ("rate over the bus", "grid: {loop.rate: [2 kHz]}", ["grid.loop.rate[0] = '2 kHz'", "bus budget"]),
    ("lowpass above Nyquist", "grid: {loop.rate: [300 Hz, 1 kHz], observer.acceleration: [lowpass]}",
     ["grid loop.rate=300 Hz, observer.acceleration=lowpass", "Nyquist"]),
    ("bad factor", "random: {samples: 2, plant.k1: {scale: [0, 1.2]}}", ["random.plant.k1.scale", "positive"]),
    ("draw without kind", "random: {samples: 2, plant.k1: [1, 2]}", ["random.plant.k1", "expected a mapping"]),
    ("draw bound without unit", "random: {samples: 2, plant.f_c: {uniform: [1, 2]}}",
     ["random.plant.f_c.uniform", "needs its unit"]),
    ("integer key scaled", "random: {samples: 2, encoder.resolution: {scale: [0.9, 1.1]}}",
     ["random.encoder.resolution (low", "whole number"]),
    ("no samples", "random: {plant.k1: {scale: [0.9, 1.1]}}", ["random.samples: missing"]),
    ("unknown observer", "observers: [proposed, kalman]\ngrid: {loop.rate: [500 Hz]}", ["observers", "kalman"]),
    ("bad gain", "gains: {g: [1 1/s, 2 1/s, 3 1/s, 4 1/s^2]}", ["observer.gain[1]", "1/s^2"]),
    ("not yaml", "grid: [1, 2\n  - :", ["not valid YAML"]),
]


@pytest.mark.parametrize(("what", "text", "expect"), BAD_SPECS, ids=[b[0] for b in BAD_SPECS])
def test_bad_spec_is_one_line_exit_2_and_nothing_written(what: str, text: str, expect: list[str], tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "spec.yaml"
    spec.write_text(text if "duration" in text or what == "not yaml" else "duration: 2 s\n" + text, encoding="utf-8")
    out = tmp_path / "out"
    try:
        code = main(["study", "--config", str(PAPER), "--spec", str(spec), "--out", str(out), "--workers", "1"])
    except SystemExit as exc:
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("hil study: ")
    for e in expect:
        assert e in lines[0], (e, lines[0])
    assert not out.exists()


def test_a_case_over_python_can_virtual_is_the_same_run_as_over_the_in_process_link() -> None:
    cfg = with_overrides(load_config(PAPER), duration=1.2, rate=500.0, mode=EmulatorMode.LOCKSTEP)
    soft = dataclasses.replace(cfg.plant, f_c=1.0)  # a mismatched plant, to see that it is the emulator's
    a = run_lockstep(cfg, dataclasses.replace(cfg, plant=soft), Transport.LINK)
    b = run_lockstep(cfg, dataclasses.replace(cfg, plant=soft), Transport.VIRTUAL)
    assert a.completed and b.completed and a.cycles == b.cycles == 600
    assert a.rmse_enc == b.rmse_enc and a.rmse_true == b.rmse_true
    assert all(math.isfinite(v) and v > 0 for v in a.rmse_true.values())
    nominal = run_lockstep(cfg, cfg)
    assert nominal.rmse_true["proposed"] != a.rmse_true["proposed"]  # the emulated friction did change


def test_a_case_builds_no_frame_record(monkeypatch: pytest.MonkeyPatch) -> None:
    """A case keeps no /can/frames, so the master's port gets no sink: a record per frame was ~8 % of a case."""
    import drivers.monitor

    built: list[object] = []

    class Counted(drivers.monitor.FrameRecord):
        def __init__(self, *a: Any) -> None:
            built.append(a)
            super().__init__(*a)

    monkeypatch.setattr(drivers.monitor, "FrameRecord", Counted)
    cfg = with_overrides(load_config(PAPER), duration=1.05, rate=500.0, mode=EmulatorMode.LOCKSTEP)
    res = run_lockstep(cfg, cfg)
    assert res.completed and res.cycles == 525
    assert built == []


def test_spearman_against_the_textbook_formula() -> None:
    # rho = 1 - 6 sum d^2 / (n (n^2 - 1)) with ranks d = (0, 1, -1, 0): 1 - 12/60
    assert spearman([1.0, 2.0, 3.0, 4.0], [1.0, 3.0, 2.0, 4.0]) == pytest.approx(0.8)
    assert spearman([1.0, 2.0, 3.0, 4.0], [9.0, 7.0, 5.0, 1.0]) == pytest.approx(-1.0)
    assert math.isnan(spearman([1.0, 1.0, 1.0], [1.0, 2.0, 3.0]))
    assert spearman([1.0, 2.0, math.nan, 3.0, 4.0], [1.0, 3.0, 5.0, 2.0, 4.0]) == pytest.approx(0.8)


def test_results_round_trip_bit_for_bit_and_a_torn_line_is_dropped(tmp_path: Path) -> None:
    cols = columns(("loop.rate", "observer.acceleration"), ("proposed",))
    rows = [{"case": "grid-0001", "loop.rate": 500.0, "observer.acceleration": "lowpass",
             "proposed_rmse_enc": 0.1 + 0.2, "proposed_rmse_true": 2.227203597683094e-08, "certified": True,
             "seconds": 1.5, "worker": "tcp://127.0.0.1:1", "error": ""},
            {"case": "grid-0002", "loop.rate": 1000.0, "observer.acceleration": "second_difference",
             "proposed_rmse_enc": None, "proposed_rmse_true": None, "certified": False, "seconds": 0.1,
             "worker": "", "error": "FOLLOWING_ERROR: following error, in one line"}]
    with ResultsFile(tmp_path, cols) as f:
        for r in rows:
            f.add(r)
    with open(tmp_path / "results.csv", "a", encoding="utf-8") as f:
        f.write("grid-0003,2000.0,lowp")  # killed mid-write
    header, back = read_results(tmp_path / "results.csv")
    assert header == cols
    assert back == rows
    assert format_value(math.nan) == "" and format_value(1e-300) == "1e-300"


def test_progress_bar_draws_on_a_terminal_only() -> None:
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty, pipe = Tty(), io.StringIO()
    for stream in (tty, pipe):
        p = Progress(10, done=2, stream=stream, width=10)
        p.update(failed=False)
        p.update(failed=True)
        p.finish()
    last = tty.getvalue().rstrip("\n").split("\r")[-1]
    assert last.startswith("hil study [####......] 4/10 cases, 1 failed") and last.endswith("s left\x1b[K")
    assert pipe.getvalue() == ""


def test_an_unreachable_scheduler_is_one_error() -> None:
    from hil.study.runner import Cluster, StudyError

    with pytest.raises(StudyError, match=r"^cannot reach the scheduler at tcp://127\.0\.0\.1:9: "):
        Cluster("tcp://127.0.0.1:9", timeout=1.0)
