"""The ``hil`` command line: ``hil design``, ``hil run``, ``hil replay``, ``hil doctor``, ``hil identify``, ``hil export``,
``hil study``.

Exit codes: 0 ok, 1 run-time fault or infeasible design, 2 bad input. Errors are one line, no traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hil.cli.exitcodes import exit_code
from hil.log.schemas import dist_version
from observer.errors import HilError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="hil", description=__doc__)
    parser.add_argument("--version", action="version", version=f"hil {dist_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    from hil.cli import design as cmd_design
    from hil.cli import doctor as cmd_doctor
    from hil.cli import export as cmd_export
    from hil.cli import identify as cmd_identify
    from hil.cli import replay as cmd_replay
    from hil.cli import run as cmd_run
    from hil.cli import study as cmd_study

    cmd_design.add_parser(sub)
    cmd_run.add_parser(sub)
    cmd_replay.add_parser(sub)
    cmd_doctor.add_parser(sub)
    cmd_identify.add_parser(sub)
    cmd_export.add_parser(sub)
    cmd_study.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except HilError as exc:
        print(f"hil {args.command}: {exc}", file=sys.stderr)
        return exit_code(exc)
    except KeyboardInterrupt:
        print(f"hil {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`: not an error of ours
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
