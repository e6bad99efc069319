"""Where ``hil run --emulate`` puts a wall-clock emulator (``emulator.cpu``): on the loop's CPU, its truth log's
writer on the helpers' CPUs (a write of it must not take the loop's CPU); in lockstep, or with ``others``, beside
the writers."""

from __future__ import annotations

import os
from pathlib import Path

from hil.config import EmulatorCpu, EmulatorMode, load_config
from hil.run.emulate import EmulatorProcess, emulator_cpu, free_udp_port
from tests.drive_master import PAPER

HELPERS = frozenset({0})


def test_the_loop_cpu_only_for_a_wall_clock_emulator_with_helpers() -> None:
    mine = min(os.sched_getaffinity(0))
    assert emulator_cpu(EmulatorCpu.LOOP, EmulatorMode.WALL_CLOCK, HELPERS) == mine
    assert emulator_cpu(EmulatorCpu.LOOP, EmulatorMode.LOCKSTEP, HELPERS) is None  # nothing waits on the clock
    assert emulator_cpu(EmulatorCpu.OTHERS, EmulatorMode.WALL_CLOCK, HELPERS) is None
    assert emulator_cpu(EmulatorCpu.LOOP, EmulatorMode.WALL_CLOCK, None) is None  # the loop is not pinned


def test_the_shipped_default_is_the_loop_cpu(tmp_path: Path) -> None:
    assert load_config(PAPER).emulator.cpu is EmulatorCpu.LOOP
    cfg = tmp_path / "c.yaml"
    cfg.write_text(PAPER.read_text(encoding="utf-8").replace("  cpu: loop ", "  cpu: others "), encoding="utf-8")
    assert load_config(cfg).emulator.cpu is EmulatorCpu.OTHERS


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children", encoding="ascii") as f:
            out += [int(c) for c in f.read().split()]
    return out


def test_the_emulator_moves_to_its_cpu_and_leaves_its_writer_on_the_helpers(tmp_path: Path) -> None:
    cpus = sorted(os.sched_getaffinity(0))
    helpers, loop_cpu = frozenset(cpus[:-1] or cpus), cpus[-1]  # one CPU: both 0 (the mechanism, not the split)
    truth = tmp_path / "t.truth.mcap"
    with EmulatorProcess(PAPER, free_udp_port(), EmulatorMode.WALL_CLOCK, 1000.0, truth, cpus=helpers,
                         cpu=loop_cpu) as emu:
        pid = emu.proc.pid
        assert os.sched_getaffinity(pid) == {loop_cpu}  # pinned itself before it said "ready"
        writers = _children(pid)
        assert len(writers) == 1, writers  # the truth log's writer
        assert os.sched_getaffinity(writers[0]) == helpers
    assert emu.exit_code() == 0
    assert truth.exists()


def test_without_a_cpu_the_emulator_stays_on_the_helpers() -> None:
    helpers = frozenset(sorted(os.sched_getaffinity(0))[:1])
    with EmulatorProcess(PAPER, free_udp_port(), EmulatorMode.WALL_CLOCK, 1000.0, None, cpus=helpers) as emu:
        assert os.sched_getaffinity(emu.proc.pid) == helpers  # set before exec: no race with its first child
