"""Lockstep only with a lockstep emulator: without ``--emulate``, ``hil run`` asks a ``sim-plant`` (and only a node
whose identity is the emulator's) how it keeps time (0x2F00) and runs in lockstep only when both drives wait for
each SYNC; whatever ``emulator.mode`` says, anything else runs on the clock, and ``--lockstep`` against it is
refused with one line and exit 2 before anything moves."""

from __future__ import annotations

import subprocess
from contextlib import AbstractContextManager
from pathlib import Path

import yaml

from hil.log.parts import open_run
from hil.run.emulate import free_udp_port
from tests import processes

ROOT = Path(__file__).resolve().parents[1]


def _config(tmp: Path, port: int) -> Path:
    doc = yaml.safe_load((ROOT / "configs" / "paper.yaml").read_text(encoding="utf-8"))
    doc["bus"]["port"] = port
    assert doc["emulator"]["mode"] == "lockstep"  # what every shipped config says: the emulator's, not the far end's
    doc["safety"]["tpdo_holdover"] = "50 ms"  # this 2-core VM stalls a process now and then (test_wallclock_e2e.py)
    path = tmp / "far.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def _sim_plant(cfg: Path, mode: str) -> AbstractContextManager[object]:
    return processes.sim_plant(cfg, mode, cwd=cfg.parent)


def _hil(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return processes.hil(*args, cwd=cwd)


def test_a_wall_clock_sim_plant_runs_on_the_clock_and_refuses_lockstep(tmp_path: Path) -> None:
    cfg = _config(tmp_path, free_udp_port())
    with _sim_plant(cfg, "--wall-clock"):
        no = _hil("run", "--config", str(cfg), "--yes", "--lockstep", "--duration", "1", "--log",
                  str(tmp_path / "no.mcap"), cwd=tmp_path)
        assert no.returncode == 2, no.stderr
        assert no.stderr.strip().splitlines()[-1] == (
            "hil run: --lockstep: the far end is not a lockstep emulator (0x2F00 clock: node 1 wall_clock, node 2 "
            "wall_clock); a rig or a wall-clock sim-plant runs on the clock (leave out --lockstep)")
        assert "Traceback" not in no.stderr and not (tmp_path / "no.mcap").exists()
        run = _hil("run", "--config", str(cfg), "--yes", "--duration", "1", "--log", str(tmp_path / "wall.mcap"),
                   cwd=tmp_path)
        assert run.returncode == 0, run.stderr
    meta = open_run(tmp_path / "wall.mcap").metadata()
    assert meta["run"]["mode"] == "wall_clock"  # not the config's emulator.mode


def test_a_lockstep_sim_plant_is_run_in_lockstep(tmp_path: Path) -> None:
    cfg = _config(tmp_path, free_udp_port())
    with _sim_plant(cfg, "--lockstep"):
        run = _hil("run", "--config", str(cfg), "--yes", "--duration", "1", "--log", str(tmp_path / "ls.mcap"),
                   cwd=tmp_path)
        assert run.returncode == 0, run.stderr
        assert "cycles 1000  missed 0" in run.stdout
    meta = open_run(tmp_path / "ls.mcap").metadata()
    assert meta["run"]["mode"] == "lockstep"
