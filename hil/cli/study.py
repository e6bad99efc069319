"""``hil study``: many lockstep runs on Dask — a grid of configuration values and Monte Carlo samples.

``hil study --config FILE --spec STUDY.yaml --out DIR [--scheduler ADDRESS] [--workers N] [--resume]``

Everything is checked before anything is written: the spec, every case's configuration (a bad spec is one line,
exit 2, and DIR is left as it was). Then the cases run (a progress bar on a terminal), each row lands in
``DIR/results.csv`` as its case finishes, and at the end come ``DIR/results.parquet`` (with pyarrow) and
``DIR/report.md``. Exit 0 once every case has its row (a failed case's row carries its error); 130 / 143 when
stopped by SIGINT / SIGTERM (the finished rows stay, ``--resume`` runs the rest); 1 when no cluster is reached.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import yaml

from hil.cli.commands import help_of
from hil.cli.exitcodes import EXIT_CODES
from hil.config import load_config
from hil.run.loop import StopReason
from hil.run.session import signal_reason
from hil.study.cases import build_cases, get_path, si_value
from hil.study.report import Layout, headline, write_report
from hil.study.results import RESULTS, ResultsFile, begin, columns, identity, prepare, read_results, write_parquet
from hil.study.runner import Cluster, Progress, run_cases
from hil.study.spec import load_spec
from observer.errors import ConfigError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("study", help=help_of("study"),
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", required=True, type=Path, help="YAML configuration (the base of every case)")
    p.add_argument("--spec", required=True, type=Path, help="YAML study spec (grid, random, duration, ...)")
    p.add_argument("--out", required=True, type=Path, help="directory for results.csv, report.md and the plots")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (tcp://host:port); "
                   "default: a local cluster")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: one per core)")
    p.add_argument("--resume", action="store_true", help="complete the study in --out (runs the missing cases)")
    p.set_defaults(func=run)


def _read(path: Path, what: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: the {what} is not a UTF-8 text file") from None


def run(args: argparse.Namespace) -> int:
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers: must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise ConfigError("--workers: not with --scheduler (that cluster has its own workers)")
    config_text, spec_text = _read(args.config, "configuration"), _read(args.spec, "spec")
    load_config(args.config)  # the configuration's own errors, as hil run reports them
    spec = load_spec(args.spec)
    doc = yaml.safe_load(config_text)
    cases = build_cases(doc, str(args.config), spec)
    observers = cases[0].observed.observer.run
    cols = columns(spec.keys, observers)
    ident = identity(config_text, spec_text, [c.name for c in cases], cols)
    done = prepare(args.out, ident, args.resume)
    todo = [c for c in cases if c.name not in done]
    print(f"hil study: {len(cases)} cases ({sum(c.name.startswith('grid-') for c in cases)} grid, "
          f"{spec.samples} Monte Carlo) of {spec.duration or cases[0].observed.loop.duration:g} s; "
          f"{len(done)} done before, {len(todo)} to run", file=sys.stderr)
    if todo:
        with Cluster(args.scheduler, args.workers) as cluster:
            begin(args.out, ident)  # the directory only now: a cluster that cannot start leaves nothing behind
            n = len(cluster.workers())
            print(f"hil study: Dask scheduler {cluster.address}, {n} worker{'s' * (n != 1)}", file=sys.stderr)
            progress = Progress(len(cases), len(done))
            progress.draw()
            with ResultsFile(args.out, cols) as results:
                tally = run_cases(cluster, todo, results, progress)
            progress.finish()
        if tally.stopped is not None:
            reason = signal_reason(tally.stopped) or StopReason.SIGINT
            print(f"hil study: stopped by {reason.name} after {len(done) + tally.ran} of {len(cases)} cases "
                  f"({args.out / RESULTS}); --resume runs the rest", file=sys.stderr)
            return EXIT_CODES[reason]
        print(f"hil study: {tally.ran} cases in {tally.wall_s:.1f} s, {tally.failed} failed", file=sys.stderr)
    _, rows = read_results(args.out / RESULTS)
    order = {c.name: i for i, c in enumerate(cases)}
    rows.sort(key=lambda r: order.get(str(r["case"]), math.inf))
    parquet = write_parquet(args.out)
    nominal = tuple((d.key, v) for d in spec.draws
                    if isinstance(v := si_value(get_path(doc, d.key)), float))
    layout = Layout(f"Study {args.spec.name} on {args.config.name}", tuple(a.key for a in spec.grid),
                    tuple(d.key for d in spec.draws), observers, nominal)
    report = write_report(rows, layout, args.out, preamble=[
        f"`hil study --config {args.config} --spec {args.spec}`: {spec.duration or cases[0].observed.loop.duration:g} s "
        f"per case, lockstep, in process.", ""])
    failed = sum(1 for r in rows if r["error"])
    print("\n".join(headline(rows, layout)[2:]))
    print(f"{len(rows)} cases, {failed} failed; results: {args.out / RESULTS}" + (f", {parquet}" if parquet else "")
          + f"; report: {report}")
    return 0


__all__ = ["add_parser", "run"]
