"""The fault campaign as a table: case, reaction (stop reason, exit code), time to zero torque [cycles after the
loop's last SYNC, from the truth log], and the data kept (cycles logged, last cycle time, whether the log is
complete). In-process cases by default (python-can ``virtual``, lockstep); ``--processes`` adds the real-process
cases (signals, SIGKILL, full disk) through ``hil run --emulate`` (≈ 10–20 s each here).

    python bench/faults.py [--processes]
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import signal
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.config import EmulatorMode
from tests.faults.harness import (
    SHUTDOWN_SYNCS,
    Outcome,
    campaign_config,
    cycles_to_zero_torque,
    hil_run,
    loop_syncs,
    run_in_process,
    truth_with_publish_times,
)
from tests.faults.test_drive import FailingBus

Case = tuple[str, Callable[[Path], Outcome]]


def _wall(faults: list[str]) -> Callable[[Path], Outcome]:
    def run(tmp: Path) -> Outcome:
        c = campaign_config(1.0, rate=100.0, following_error=2.0)
        c = dataclasses.replace(c, controller=dataclasses.replace(c.controller, kp=0.5, ki=0.0, kd=0.02))
        return run_in_process(tmp, c, faults, mode=EmulatorMode.WALL_CLOCK, deadline=0.004)
    return run


IN_PROCESS: list[Case] = [
    ("TPDO dropped once", lambda t: run_in_process(t, campaign_config(1.0), ["drop_tpdo:node=1,at=0.5"])),
    ("TPDO dropped > hold-over", lambda t: run_in_process(t, campaign_config(1.0), ["drop_tpdo:node=2,at=0.5,count=10"])),
    ("TPDO delayed past window (wall, 100 Hz)", _wall(["delay_tpdo:node=1,at=0.5,us=6000"])),
    ("TPDO duplicated", lambda t: run_in_process(t, campaign_config(1.0), ["duplicate_tpdo:node=1,at=0.5"])),
    ("TPDO wrong DLC", lambda t: run_in_process(t, campaign_config(1.0), ["wrong_dlc:node=2,at=0.5"])),
    ("drive leaves operation enabled", lambda t: run_in_process(t, campaign_config(1.0), ["leave_enabled:node=1,at=0.5"])),
    ("drive sends EMCY", lambda t: run_in_process(t, campaign_config(1.0), ["emcy:node=2,at=0.5,code=0x2310"])),
    ("drive heartbeat stops", lambda t: run_in_process(t, campaign_config(2.5, tpdo_holdover=0.010), ["silent:node=2,at=0.3"])),
    ("drive boots in fault", lambda t: run_in_process(t, campaign_config(0.5), ["boot_in_fault:node=1"])),
    ("CAN bus raises", lambda t: run_in_process(t, campaign_config(1.0), wrap_bus=lambda b: FailingBus(b, 1500))),
    # the real bus's own faults: error frames, bus-off, a full transmit queue; a drive that reboots or quick-stops
    ("error frames 100 Hz (passive)", lambda t: run_in_process(t, campaign_config(1.0),
                                                               ["error_frames:at=0.3,rate=100Hz,class=passive"])),
    ("error frames (wall, 100 Hz)", _wall(["error_frames:at=0.3,rate=100Hz,class=warning"])),
    ("bus-off", lambda t: run_in_process(t, campaign_config(1.0), ["bus_off:at=0.5"])),
    ("bus-off (wall, 100 Hz)", _wall(["bus_off:at=0.5"])),
    ("tx queue full 0.3 ms", lambda t: run_in_process(t, campaign_config(1.0), ["tx_full:at=0.5,duration=0.3ms"])),
    ("tx queue full 20 ms", lambda t: run_in_process(t, campaign_config(1.0), ["tx_full:at=0.5,duration=20ms"])),
    ("tx queue full 50 ms (wall, 100 Hz)", _wall(["tx_full:at=0.5,duration=50ms"])),
    ("drive reboots", lambda t: run_in_process(t, campaign_config(1.0), ["reboot:node=2,at=0.5"])),
    ("drive reboots (wall, 100 Hz)", _wall(["reboot:node=2,at=0.5"])),
    ("drive quick-stops on its own", lambda t: run_in_process(t, campaign_config(1.0), ["quick_stop:node=1,at=0.5"])),
    ("drive quick-stops (wall, 100 Hz)", _wall(["quick_stop:node=1,at=0.5"])),
]


def _limit() -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (400_000, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))


PROCESSES: list[Case] = [
    ("SIGINT in the loop", lambda t: hil_run(t, "--lockstep", "--duration", "3", signal_after=(0.0, signal.SIGINT),
                                             wait_for="1.0 /")),
    ("SIGTERM in bring-up", lambda t: hil_run(t, "--lockstep", "--duration", "3",
                                              signal_after=(0.05, signal.SIGTERM), wait_for="bring-up")),
    ("SIGKILL of hil", lambda t: hil_run(t, "--lockstep", "--duration", "3", signal_after=(0.3, signal.SIGKILL),
                                         wait_for="1.0 /")),
    ("log disk full (RLIMIT_FSIZE 400 kB)", lambda t: hil_run(t, "--lockstep", "--duration", "3", preexec=_limit)),
]


def describe(name: str, o: Outcome) -> tuple[str, str, str, str]:
    reaction = f"{o.result.reason.name} (exit {o.exit_code})" if o.result is not None else f"exit {o.exit_code}"
    bus = o.result.stats.bus if o.result is not None else {}
    counted = [f"{k.replace('_', ' ')} {n}" for k, n in bus.items() if n and k in ("error_frames", "tx_retries",
                                                                                    "tx_missed")]
    reaction += f"; {', '.join(counted)}" if counted else ""
    try:
        frames, truth = o.frames(), o.truth_records()
        on_wire = any(not f.rx and f.id in (0x201, 0x202) and f.data[:2] == b"\x06\x00" for f in frames)
        if o.exit_code == -signal.SIGKILL:  # hil dead: the emulator ran SYNC-less periods (one publish time)
            pub, _ = truth_with_publish_times(o.truth)
            k = next(i for i in range(1, len(pub)) if pub[-1 - i] != pub[-1])
            zero = f"by watchdog: {k} periods"
        elif o.reader().truncated:  # the run log lacks the shutdown's frames: the complete truth log counts
            zero = str(cycles_to_zero_torque(truth, len(truth) - SHUTDOWN_SYNCS))
        elif not on_wire:  # the bus died: nothing could be sent
            zero = f"by watchdog: {cycles_to_zero_torque(truth, loop_syncs(frames))} periods"
        else:
            zero = str(cycles_to_zero_torque(truth, loop_syncs(frames)))
    except Exception as exc:
        zero = f"? ({type(exc).__name__})"
    try:
        r = o.reader()
        cycles = list(r.cycles())
        kept = f"{len(cycles)} cycles to t={cycles[-1]['t']:.3f} s" if cycles else "0 cycles"
        kept += ", truncated" if r.truncated else ", complete"
    except Exception as exc:
        kept = f"unreadable ({exc})"
    return name, reaction, zero, kept


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--processes", action="store_true", help="also the real-process cases (slow)")
    args = ap.parse_args()
    cases = IN_PROCESS + (PROCESSES if args.processes else [])
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for i, (name, run) in enumerate(cases):
            tmp = Path(d) / str(i)
            tmp.mkdir()
            o = run(tmp)
            rows.append((*describe(name, o), f"{o.wall_s:.1f}"))
            print(f"  done: {name}", file=sys.stderr)
    head = ("case", "reaction", "zero torque [cycles]", "data kept", "wall [s]")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    for r in [head, tuple("-" * w for w in widths), *rows]:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
