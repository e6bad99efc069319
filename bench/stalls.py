"""How long this machine takes a CPU away from a process that is running: the floor under every wall-clock figure.

    python bench/stalls.py [--seconds 60] [--rounds 1] [--fifo PRIORITY] [--alone]

One probe process per CPU, pinned, busy-reading the monotonic clock for ``--seconds`` (all at once, so that nothing
of ours is left to run on any CPU). Every gap between two clock reads longer than 0.5 ms is a time the probe was not
running. Printed per CPU and round:

- the gaps longer than 1, 2, 5 (the default ``safety.tpdo_holdover``) and 10 ms, the longest, and their sum;
- ``waited``: the probe's run-queue delay (``/proc/self/schedstat``): the guest kernel ran something else;
- ``irq``: the CPU's time in interrupt and softirq handlers (``/proc/stat``);
- ``stolen``: the CPU's steal time (``/proc/stat``, 10 ms ticks): the hypervisor ran something else.

With ``--fifo`` the probes run under SCHED_FIFO (as the emulator does, ``emulator.rt_priority``), which no ordinary
task of the guest preempts; they spin in bursts of 0.5 s with 0.1 s of sleep between (so that the kernel's RT
throttling, 950 ms a second, never stops them) and only the gaps inside a burst count.

With ``--alone`` each round first probes the last CPU alone, the others idle (marked ``*``), then all CPUs:
how much more this host stalls a vCPU while the VM's other vCPUs run too. Measured here (2 rounds of 20 s): CPU 1
alone 2 and 0 gaps > 1 ms, beside a busy CPU 0 7 and 10 (CPU 0: 39 and 33). That is why ``hil run`` keeps a
wall-clock emulator on the loop's CPU (``emulator.cpu: loop``), hands the log writers their records every
``hil.log.pipe.HANDOVER_EVERY`` cycles, and asks no PM QoS in the emulated configurations (it keeps idle CPUs
polling).

A gap the guest did not cause (``waited`` ≪ the sum of the gaps) is the hypervisor's: no priority, pinning or PM QoS
inside the guest shortens it. A drive that must answer within the hold-over cannot be emulated on such a CPU for
longer than its gaps allow; ``bench/realtime.py`` shows what that does to a run.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

GAP_NS = 500_000
TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def cpu_times_s(cpu: int) -> tuple[float, float]:
    """The CPU's (interrupt + softirq, steal) time so far [s] (``/proc/stat``: user nice system idle iowait irq
    softirq steal …)."""
    with open("/proc/stat", encoding="ascii") as f:
        for line in f:
            if line.startswith(f"cpu{cpu} "):
                v = line.split()
                return (int(v[6]) + int(v[7])) * TICK_S, int(v[8]) * TICK_S
    raise LookupError(f"/proc/stat: no line for cpu{cpu}")


def steal_s(cpu: int) -> float:
    """The CPU's steal time so far [s]."""
    return cpu_times_s(cpu)[1]


def run_delay_s() -> float:
    """This process' time waiting on a run queue so far [s] (``/proc/self/schedstat``: run, wait [ns], slices)."""
    with open("/proc/self/schedstat", encoding="ascii") as f:
        return int(f.read().split()[1]) * 1e-9


BURST_S, REST_S = 0.5, 0.1  # --fifo: spin, then sleep (RT throttling allows 0.95 s of every 1 s)


def probe(cpu: int, seconds: float, fifo: int, out: mp.Queue) -> None:  # type: ignore[type-arg]
    os.sched_setaffinity(0, {cpu})
    if fifo:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
    gaps: list[int] = []
    clock = time.perf_counter_ns
    waited0, (irq0, stolen0) = run_delay_s(), cpu_times_s(cpu)
    start = clock()
    end = start + round(seconds * 1e9)
    burst = round((BURST_S if fifo else seconds) * 1e9)
    last = start
    while last < end:
        stop = min(end, last + burst)
        while last < stop:
            now = clock()
            if now - last > GAP_NS:
                gaps.append(now - last)
            last = now
        if fifo and last < end:
            time.sleep(REST_S)
            last = clock()
    irq, stolen = cpu_times_s(cpu)
    out.put((cpu, gaps, run_delay_s() - waited0, irq - irq0, stolen - stolen0))


def one_round(cpus: list[int], seconds: float, fifo: int) -> list[tuple[int, list[int], float, float, float]]:
    """A probe on each of ``cpus`` at once (the others left idle); their (cpu, gaps, waited, irq, stolen)."""
    q: mp.Queue = mp.Queue()  # type: ignore[type-arg]
    procs = [mp.Process(target=probe, args=(c, seconds, fifo, q)) for c in cpus]
    for p in procs:
        p.start()
    results = sorted(q.get() for _ in procs)
    for p in procs:
        p.join()
    return results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority of the probes (0: normal)")
    ap.add_argument("--alone", action="store_true",
                    help="each round first probes the last CPU alone, the others idle, then all of them")
    args = ap.parse_args()
    cpus = sorted(os.sched_getaffinity(0))
    print(f"{len(cpus)} CPUs, {args.rounds} round(s) of {args.seconds:g} s, "
          f"{f'SCHED_FIFO {args.fifo}' if args.fifo else 'normal priority'}, load average {os.getloadavg()[0]:.2f}")
    print(f"{'round':>5} {'cpu':>5} {'>1 ms':>6} {'>2 ms':>6} {'>5 ms':>6} {'>10 ms':>7} {'longest':>9} "
          f"{'sum':>9} {'waited':>9} {'irq':>8} {'stolen':>8}")
    over5 = 0
    over1 = {"alone": 0, "beside": 0}  # gaps > 1 ms of the last CPU: probed alone, and beside the others
    for r in range(args.rounds):
        for alone in ((True, False) if args.alone and len(cpus) > 1 else (False,)):
            for cpu, gaps, waited, irq, stolen in one_round(cpus[-1:] if alone else cpus, args.seconds, args.fifo):
                n = [sum(g > ms * 1_000_000 for g in gaps) for ms in (1, 2, 5, 10)]
                if cpu == cpus[-1] and args.alone:
                    over1["alone" if alone else "beside"] += n[0]
                if not alone:
                    over5 += n[2]
                name = f"{cpu}{'*' if alone else ''}"
                print(f"{r:>5} {name:>5} {n[0]:>6} {n[1]:>6} {n[2]:>6} {n[3]:>7} {max(gaps, default=0) / 1e6:>6.1f} ms "
                      f"{sum(gaps) / 1e6:>6.0f} ms {waited * 1e3:>6.0f} ms {irq * 1e3:>5.0f} ms {stolen * 1e3:>5.0f} ms")
    minutes = args.rounds * args.seconds / 60.0 * (BURST_S / (BURST_S + REST_S) if args.fifo else 1.0)
    print(f"gaps over 5 ms: {over5 / len(cpus) / minutes:.1f} per CPU-minute; a 10 s run on 2 of them meets "
          f"{2 * over5 / len(cpus) / minutes / 6:.2f} on average")
    if args.alone and len(cpus) > 1:
        print(f"CPU {cpus[-1]}'s gaps over 1 ms: {over1['alone']} alone (*), {over1['beside']} beside the others "
              f"busy: {over1['beside'] / max(over1['alone'], 1):.1f}x")


if __name__ == "__main__":
    main()
