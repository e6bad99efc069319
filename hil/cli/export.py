"""``hil export dbc --config FILE [--output PATH]``: the CAN database of the run's cyclic frames.

The DBC (Vector syntax; cantools, SavvyCAN, python-can tools read it) is generated from the object dictionary and
the configured node IDs, directions, offsets, rated torques and encoder resolution (:mod:`drivers.dbc`): SYNC,
RPDO1 and TPDO1 of both drives with their signals in SI units, the heartbeats and EMCYs. ``configs/drive.dbc`` is
this output for ``configs/paper.yaml`` (and ``configs/rig.yaml``, which has the same drives). Decode a run's
candump export with it, e.g. ``cantools decode configs/drive.dbc < run.log``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from drivers.dbc import config_frames, render_dbc
from hil.cli.commands import help_of
from hil.config import load_config
from observer.errors import ConfigError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help=help_of("export"),
                       description=__doc__)
    what = p.add_subparsers(dest="what", required=True, parser_class=type(p))
    dbc = what.add_parser("dbc", help="the CAN database (DBC) of SYNC, RPDO1, TPDO1, heartbeat and EMCY")
    dbc.add_argument("--config", required=True, type=Path, help="YAML configuration (drives, encoder)")
    dbc.add_argument("--output", type=Path, help="write here (default: standard output)")
    dbc.set_defaults(func=run_dbc)


def dbc_text(config: Path) -> tuple[str, int]:
    """The DBC of a configuration file (what ``hil export dbc`` writes) and its number of messages."""
    cfg = load_config(config)
    frames = config_frames(cfg.drives, cfg.encoder.resolution)
    return render_dbc(frames, f"elastic-joint-hil {Path(config).name}"), len(frames)


def run_dbc(args: argparse.Namespace) -> int:
    text, n = dbc_text(args.config)
    if args.output is None:
        sys.stdout.write(text)
        return 0
    parent = args.output.parent if str(args.output.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(f"--output: directory {str(parent)!r} does not exist")
    tmp = args.output.with_name(args.output.name + ".part")
    try:
        tmp.write_text(text, encoding="ascii")
        tmp.replace(args.output)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"--output: cannot write {args.output}: {exc.strerror or exc}") from None
    print(f"DBC: {args.output} ({n} messages)")
    return 0


__all__ = ["add_parser", "dbc_text", "run_dbc"]
