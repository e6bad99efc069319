"""``hil replay LOG.mcap``: re-run the observers from a run log's recorded inputs; report, compare and plot.

With the recorded configuration (the default) the estimates are bit-identical to the logged ones. ``--from`` and
``--to`` select the scored window only: the observers always run from the first cycle so that their state at the
window's start is the one of the run.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from hil.analysis.plots import write_plots
from hil.analysis.replay import Gain, apply_recorded_overrides, check_config, open_log, open_truth, progress_line, replay
from hil.analysis.report import write_report
from hil.analysis.summary import INTEGRATED_NOTE
from hil.cli.commands import help_of
from hil.config import OBSERVER_NAMES, load_config, with_plant_file
from hil.run.session import truth_path_for
from observer.errors import ConfigError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help=help_of("replay"))
    p.add_argument("log", type=Path,
                   help="the run log (MCAP) written by hil run; of a split run: its first part, its directory or a "
                        "glob (quoted) — the parts are replayed as one run")
    p.add_argument("--config", type=Path, help="replay with this configuration instead of the recorded one")
    p.add_argument("--plant", type=Path, metavar="FILE",
                   help="merge FILE's plant: (e.g. hil identify's identified.yaml) over the configuration replayed")
    p.add_argument("--observers", help="comma-separated observers to replay (default: the configuration's)")
    p.add_argument("--gain", action="append", default=None, metavar="NAME=L1,L2,L3,L4",
                   help="gain for one observer in 1/s, 1/s^2, 1/s, 1/s^2 (repeatable)")
    p.add_argument("--truth", type=Path, help="the emulator's truth log (default: LOG.truth.mcap when it exists)")
    p.add_argument("--out", type=Path, help="output directory (default: LOG without .mcap, + '.replay')")
    p.add_argument("--from", dest="t_from", type=float, default=1.0, help="scored window start [s] (default 1)")
    p.add_argument("--to", dest="t_to", type=float, help="scored window end [s] (default: the end)")
    p.set_defaults(func=run)


def parse_gains(specs: list[str] | None) -> dict[str, Gain]:
    """``NAME=L1,L2,L3,L4`` → {name: gain}; a ConfigError naming the bad spec otherwise."""
    out: dict[str, Gain] = {}
    for spec in specs or ():
        name, sep, values = spec.partition("=")
        if not sep or name not in OBSERVER_NAMES:
            raise ConfigError(f"--gain {spec!r}: expected NAME=L1,L2,L3,L4 with NAME one of {', '.join(OBSERVER_NAMES)}")
        parts = values.split(",")
        if len(parts) != 4:
            raise ConfigError(f"--gain {spec!r}: expected 4 comma-separated numbers, got {len(parts)}")
        try:
            g = [float(v) for v in parts]
        except ValueError:
            raise ConfigError(f"--gain {spec!r}: not a number") from None
        if not all(math.isfinite(x) for x in g):
            raise ConfigError(f"--gain {spec!r}: must be finite")
        out[name] = (g[0], g[1], g[2], g[3])
    return out


def parse_observers(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in OBSERVER_NAMES]
    if bad or not names:
        raise ConfigError(f"--observers: unknown observer {bad[0] if bad else text!r} (one of: {', '.join(OBSERVER_NAMES)})")
    return names


def run(args: argparse.Namespace) -> int:
    gains = parse_gains(args.gain)
    names = parse_observers(args.observers)
    reader, rec = open_log(args.log)  # a bad log fails here, before anything is written
    first = reader.path  # the log, or the first part of a split run
    run_name = getattr(reader, "run", first)
    cfg = None
    if args.config is not None:
        cfg = apply_recorded_overrides(load_config(args.config), rec.config_overrides, args.log)
        check_config(cfg, rec)
    if args.plant is not None:
        cfg = with_plant_file(rec.config if cfg is None else cfg, args.plant)
    truth = args.truth
    if truth is None and truth_path_for(first).exists():
        truth = truth_path_for(first)
    truth_reader = open_truth(truth) if truth is not None else None  # a bad truth log fails here too
    out = args.out if args.out is not None else run_name.with_name(run_name.stem + ".replay")
    out.mkdir(parents=True, exist_ok=True)
    if not rec.complete:
        print(f"hil replay: {args.log}: the log ends early (no footer / no summary: the run crashed); "
              "replaying what is there", file=sys.stderr)
    if args.t_from > 0.0:
        print(f"hil replay: scoring from {args.t_from:g} s; the observers run from the first cycle", file=sys.stderr)
    res = replay(args.log, config=cfg, observers=names, gains=gains, truth=truth, window=(args.t_from, args.t_to),
                 progress=progress_line, opened=(reader, rec), truth_reader=truth_reader)
    sys.stderr.write("\n")
    plots = write_plots(res, out)
    rep = write_report(res, plots, out)
    if res.truncated:
        print(f"hil replay: the log ended early after {res.cycles} cycles ({res.duration:.3f} s)", file=sys.stderr)
    print(f"link acceleration y2: {res.acceleration}")
    enc = rep["errors"].get("vs_load_encoder", {})
    truth = rep["errors"].get("vs_true_link_angle", {})
    for n, e in enc.items():
        ident = rep["bit_identity"].get(n, {}).get("identical")
        vs_truth = f"  vs truth {truth[n]['rmse_rad']:.3e} rad" if n in truth else ""
        print(f"{n:<13} RMSE vs encoder {e['rmse_rad']:.3e} rad  {e['rmse_arcsec']:.3e} arcsec{vs_truth}"
              + ("" if ident is None else f"  bit-identical {'yes' if ident else 'no'}"))
    if "integrated" in enc:
        print(INTEGRATED_NOTE)
    ratio = rep["target"]["ratio"]
    if ratio is not None:
        print(f"conventional/proposed on the paper's metric {ratio:.1f}  (paper 124.84 / 7.8889 = 15.8, units not given)")
    for path in (out / "report.md", out / "report.json", *plots):
        print(f"wrote {path}")
    return 0
