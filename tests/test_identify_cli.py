"""``hil identify --emulate`` end to end at a short duration: the emulated rig's plant (``emulator.plant``) comes
out of the experiments from a configuration ±30–50 % off, identified.yaml merges back with ``--plant``, ``--from``
refits the logs to the same numbers, and bad input and safe stops behave as the rest of the command line."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
import yaml

from hil.config import load_config, with_plant_file
from hil.log.parts import open_run
from tests import processes

ROOT = Path(__file__).resolve().parents[1]
TRUTH = {"J_m": "0.001027 kg*m^2", "J_l": "0.004108 kg*m^2", "D": "0.02 N*m*s/rad", "k1": "500 N*m/rad",
         "k2": "1.0e6 N*m/rad^3", "f_v": "0.006 N*m*s/rad", "f_c": "1.5 N*m", "mu_k": 0.5, "alpha": "5 s/rad",
         "beta": "0.5 s/rad"}
GUESS = {"J_m": "0.0014 kg*m^2", "J_l": "0.0027 kg*m^2", "D": "0.03 N*m*s/rad", "k1": "330 N*m/rad",
         "k2": "1.5e6 N*m/rad^3", "f_v": "0.009 N*m*s/rad", "f_c": "1.0 N*m", "mu_k": 0.35, "alpha": "7 s/rad",
         "beta": "0.7 s/rad"}
SHORT = {"friction": {"levels": 8, "plateau": "0.8 s", "settle": "0.3 s"}, "frf": {"periods": 4},
         "validation": {"duration": "3 s"}, "fit": {"starts": 1}}


def hil(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return processes.hil(*args, cwd=cwd, timeout=600.0)


def config(tmp: Path, **identify: object) -> Path:
    doc = yaml.safe_load((ROOT / "configs" / "soft_shaft.yaml").read_text(encoding="utf-8"))
    doc["plant"].update(GUESS)
    doc["emulator"]["plant"] = TRUTH
    doc["identify"] = {**SHORT, **identify}
    path = tmp / "guess.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def identified(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, subprocess.CompletedProcess[str]]:
    tmp = tmp_path_factory.mktemp("identify")
    cfg = config(tmp)
    out = tmp / "out"
    return cfg, out, hil("identify", "--config", str(cfg), "--emulate", "--out", str(out), cwd=tmp)


def test_the_emulated_plant_comes_out_of_the_fit(identified: tuple[Path, Path, subprocess.CompletedProcess[str]]
                                                 ) -> None:
    cfg_path, out, r = identified
    assert r.returncode == 0, r.stderr
    assert "the emulated rig's plant differs from plant: in J_m, J_l, D, k1, k2, f_v, f_c, mu_k, alpha, beta" in r.stderr
    cfg = with_plant_file(load_config(cfg_path), out / "identified.yaml")
    truth = load_config(cfg_path)
    from hil.config import emulated_plant

    t = emulated_plant(truth)
    p = cfg.plant
    tolerances = {"J_m": 0.02, "J_l": 0.02, "k1": 0.02, "f_c": 0.01, "f_v": 0.05, "D": 0.10, "k2": 0.15}
    for key, tol in tolerances.items():
        assert abs(getattr(p, key) / getattr(t, key) - 1) < tol, (key, getattr(p, key), getattr(t, key))
    rep = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert rep["greybox"]["converged"] and rep["validation"]["fit_percent_motor"] >= 95.0
    assert rep["validation"]["fit_percent_load"] >= 95.0
    assert rep["design"]["certified"] is True
    assert "theta_B" in rep["kept"]  # the deflections seldom cross the break point: reported, not written
    text = (out / "identified.yaml").read_text(encoding="utf-8")
    assert "theta_B:" not in text.split("# kept")[0] and "#   theta_B: |δ| exceeded θ_B" in text
    assert "  k1: " in text and "N*m/rad" in text and "# 95 %: [" in text
    md = (out / "report.md").read_text(encoding="utf-8")
    for png in ("friction.png", "frf.png", "validation.png"):
        assert (out / png).stat().st_size > 10_000 and f"]({png})" in md
    for kind in ("friction", "frf", "validation"):  # every experiment is a run log like any, nothing dropped
        summary = open_run(out / f"{kind}.mcap").metadata()["summary"]
        assert summary["dropped_cycles"] == "0" and summary["dropped_frames"] == "0"
    assert load_config(cfg_path).plant.k1 == 330.0  # the input config is never changed


def test_from_refits_the_logs_to_the_same_numbers(identified: tuple[Path, Path, subprocess.CompletedProcess[str]],
                                                  tmp_path: Path) -> None:
    cfg, out, r = identified
    assert r.returncode == 0, r.stderr
    again = tmp_path / "again"
    logs = [str(out / f"{k}.mcap") for k in ("friction", "frf", "validation")]
    r2 = hil("identify", "--config", str(cfg), "--from", *logs, "--out", str(again), cwd=tmp_path)
    assert r2.returncode == 0, r2.stderr
    a = json.loads((out / "report.json").read_text(encoding="utf-8"))["written"]
    b = json.loads((again / "report.json").read_text(encoding="utf-8"))["written"]
    assert a == b


def test_run_design_and_replay_take_the_identified_plant(
        identified: tuple[Path, Path, subprocess.CompletedProcess[str]], tmp_path: Path) -> None:
    cfg, out, r = identified
    assert r.returncode == 0, r.stderr
    plant = str(out / "identified.yaml")
    d = hil("design", "--config", str(cfg), "--plant", plant, "--method", "structured", "--json", cwd=tmp_path)
    assert d.returncode == 0, d.stderr
    log = tmp_path / "run.mcap"
    run = hil("run", "--config", str(cfg), "--plant", plant, "--emulate", "--duration", "1.5", "--log", str(log),
              "--summary-json", str(tmp_path / "s.json"), cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    s = json.loads((tmp_path / "s.json").read_text(encoding="utf-8"))
    assert "k1" in s["emulated_plant_differs"] and "theta_B" not in s["emulated_plant_differs"]
    assert "the emulated plant differs from the observers' model in" in run.stdout
    rep = hil("replay", str(log), "--out", str(tmp_path / "rep"), cwd=tmp_path)
    assert rep.returncode == 0, rep.stderr
    assert "bit-identical yes" in rep.stdout and "bit-identical no" not in rep.stdout


def test_bad_input_and_safe_stops(identified: tuple[Path, Path, subprocess.CompletedProcess[str]],
                                  tmp_path: Path) -> None:
    cfg, out, r = identified
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load(cfg.read_text(encoding="utf-8"))
    doc["loop"]["rate"] = "500 Hz"
    doc["identify"]["frf"]["band_high"] = "200 Hz"
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump(doc), encoding="utf-8")
    bad = hil("identify", "--config", str(other), "--from", str(out / "frf.mcap"), "--out", str(tmp_path / "x"),
              cwd=tmp_path)
    assert bad.returncode == 2, bad.stderr
    assert "frf.mcap: recorded with loop.rate = 1000.0, the configuration has 500.0" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and "Traceback" not in bad.stderr
    only = hil("identify", "--config", str(cfg), "--from", str(out / "frf.mcap"), "--out", str(tmp_path / "y"),
               cwd=tmp_path)
    assert only.returncode == 2 and "the friction record is missing" in only.stderr, only.stderr
    assert not (tmp_path / "y" / "identified.yaml").exists()
    notours = tmp_path / "run.mcap"
    run = hil("run", "--config", str(ROOT / "configs" / "paper.yaml"), "--emulate", "--duration", "0.2", "--log",
              str(notours), cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    nb = hil("identify", "--config", str(cfg), "--from", str(notours), "--out", str(tmp_path / "z"), cwd=tmp_path)
    assert nb.returncode == 2 and "not a log of hil identify" in nb.stderr, nb.stderr
    # an experiment whose torque reaches its limit is a safe stop; its log is kept, nothing is fitted
    limited = config(tmp_path, torque_limit="1 N*m")
    stop = hil("identify", "--config", str(limited), "--emulate", "--experiment", "friction", "--out",
               str(tmp_path / "s"), cwd=tmp_path)
    assert stop.returncode == 1, stop.stderr
    assert "safe stop: ENVELOPE: the torque demand reached the experiment's limit of 1 N m" in stop.stderr
    assert (tmp_path / "s" / "friction.mcap").exists() and not (tmp_path / "s" / "identified.yaml").exists()


def test_on_a_bus_it_asks_first_and_runs_on_the_clock(tmp_path: Path) -> None:
    """Without --emulate: a sim-plant started by hand on the config's port stands in for the rig. No terminal and
    no --yes: refused before anything moves; with --yes: the confirmation is printed and the experiment runs."""
    from hil.run.emulate import free_udp_port

    port = free_udp_port()
    cfg = config(tmp_path, validation={"duration": "1 s"})
    doc = yaml.safe_load(cfg.read_text(encoding="utf-8"))
    doc["bus"]["port"] = port
    doc["emulator"]["mode"] = "wall_clock"
    doc["safety"]["tpdo_holdover"] = "50 ms"  # this 2-core VM stalls a process now and then (test_wallclock_e2e.py)
    cfg.write_text(yaml.safe_dump(doc), encoding="utf-8")
    with processes.sim_plant(cfg, cwd=tmp_path):
        no = hil("identify", "--config", str(cfg), "--experiment", "validation", "--out", str(tmp_path / "no"),
                 cwd=tmp_path)
        assert no.returncode == 2 and "refusing to move a real rig without confirmation" in no.stderr, no.stderr
        assert not (tmp_path / "no").exists()
        yes = hil("identify", "--config", str(cfg), "--experiment", "validation", "--yes", "--out",
                  str(tmp_path / "yes"), cwd=tmp_path)
        assert yes.returncode == 0, yes.stderr
        assert "about to identify a real rig: validation, 1 s of motion" in yes.stderr
        assert "confirmed by --yes" in yes.stderr
        meta = open_run(tmp_path / "yes" / "validation.mcap").metadata()
        assert meta["run"]["mode"] == "wall_clock" and meta["identify"]["experiment"] == "validation"
        assert int(meta["summary"]["cycles"]) >= 990

