"""``hil study`` speed: a case's real-time factor on one worker, and the speed-up of two workers over one, measured
in one run (plus what python-can's ``virtual`` interface would cost instead of the in-process link).

    python bench/study.py [--duration 5] [--cases 8] [--config configs/paper.yaml]

1. Real-time factor (target ≥ 10×): ``--cases`` Monte Carlo cases of ``--duration`` s at the configuration's rate on
   a LocalCluster of one worker; per case the simulated duration over the case's wall time on the worker (the
   ``seconds`` column: the lockstep run and the gain's certificate, solved once per model and gain on a worker).
   The lockstep run alone is also timed in this process, over the in-process link and over python-can ``virtual``,
   in wall and in CPU time (on a loaded machine the CPU time says what an idle core would do; the wall time is
   what the study got).
2. Speed-up (target ≥ 1.7×): the same cases on a LocalCluster of one worker and of two, the wall time from the
   first submission to the last row (the clusters are started and their workers warmed up before the clock starts).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[0] = str(ROOT)  # bench/*.py must not shadow the standard library

import yaml  # noqa: E402

from hil.study.cases import Case, build_cases  # noqa: E402
from hil.study.inprocess import Transport, run_lockstep  # noqa: E402
from hil.study.results import ResultsFile, columns  # noqa: E402
from hil.study.runner import Cluster, Tally, run_cases  # noqa: E402
from hil.study.spec import parse_spec  # noqa: E402
from hil.study.worker import Row, certified, warm_up  # noqa: E402


def make_cases(config: Path, duration: float, n: int) -> list[Case]:
    spec = parse_spec({"duration": f"{duration} s", "random": {"samples": n, "seed": 1,
                                                               "plant.k1": {"scale": [0.8, 1.2]},
                                                               "plant.f_c": {"scale": [0.5, 1.5]}}}, "bench")
    return build_cases(yaml.safe_load(config.read_text(encoding="utf-8")), str(config), spec)


def on_cluster(cases: list[Case], workers: int) -> tuple[Tally, list[Row]]:
    rows: list[Row] = []
    with tempfile.TemporaryDirectory() as tmp, Cluster(None, workers) as cluster, \
            ResultsFile(Path(tmp), columns(("plant.k1", "plant.f_c"), cases[0].observed.observer.run)) as results:
        tally = run_cases(cluster, cases, results, on_row=rows.append)
    return tally, rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=5.0, help="simulated seconds per case")
    p.add_argument("--cases", type=int, default=8, help="cases per study")
    p.add_argument("--config", type=Path, default=ROOT / "configs" / "paper.yaml")
    args = p.parse_args()
    cases = make_cases(args.config, args.duration, args.cases)
    rate = cases[0].observed.loop.rate
    print(f"{args.cases} cases of {args.duration:g} s at {rate:g} Hz ({args.config.name}); "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")

    warm_up(cases[0])  # in this process too: numba kernels, cvxpy
    walls: dict[Transport, list[float]] = {t: [] for t in Transport}
    cpus: dict[Transport, list[float]] = {t: [] for t in Transport}
    o = cases[0].observed
    cpu0 = time.process_time()
    certified.__wrapped__(o.plant, o.loop.rate, o.observer.gain, o.observer.epsilon)  # uncached: one solve
    cert = time.process_time() - cpu0
    for c in cases[:3]:
        for t in Transport:
            cpu0 = time.process_time()
            walls[t].append(run_lockstep(c.observed, c.emulated, t).wall_s)
            cpus[t].append(time.process_time() - cpu0)
    link, virtual = statistics.median(walls[Transport.LINK]), statistics.median(walls[Transport.VIRTUAL])
    link_cpu, virtual_cpu = statistics.median(cpus[Transport.LINK]), statistics.median(cpus[Transport.VIRTUAL])
    print(f"lockstep run alone, in process: {args.duration / link:.1f}x real time over the in-process link, "
          f"{args.duration / virtual:.1f}x over python-can virtual (the link {virtual / link:.2f}x faster)")
    print(f"  by CPU time (what an idle core would give): {args.duration / link_cpu:.1f}x over the link, "
          f"{args.duration / virtual_cpu:.1f}x over virtual; a certificate {1e3 * cert:.0f} ms CPU (one per model "
          f"and gain on a worker)")

    one, rows = on_cluster(cases, 1)
    factors = [args.duration / float(r["seconds"]) for r in rows if not r["error"]]
    print(f"one worker: a case at {statistics.median(factors):.1f}x real time (median; min "
          f"{min(factors):.1f}x, max {max(factors):.1f}x; the whole case)   target >= 10x")
    two, _ = on_cluster(cases, 2)
    print(f"study of {args.cases} cases: 1 worker {one.wall_s:.2f} s, 2 workers {two.wall_s:.2f} s: "
          f"speed-up {one.wall_s / two.wall_s:.2f}x   target >= 1.7x")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    start = time.perf_counter()
    main()
    print(f"({time.perf_counter() - start:.0f} s)")
