"""The ``hil`` command line: ``hil design``, ``hil run``, ``hil replay``, ``hil doctor``, ``hil identify``, ``hil export``,
``hil study``.

Exit codes: 0 ok, 1 run-time fault or infeasible design, 2 bad input. Errors are one line, no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from hil.cli.commands import COMMANDS
from hil.cli.exitcodes import exit_code
from hil.log.dist import dist_version
from observer.errors import HilError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole parser; with ``only``, the arguments of that command alone (the others by name and help: their
    modules are not imported)."""
    parser = _Parser(prog="hil", description=__doc__)
    parser.add_argument("--version", action="version", version=f"hil {dist_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module, help_text) in COMMANDS.items():
        if only is None or name == only:
            importlib.import_module(module).add_parser(sub)
        else:
            sub.add_parser(name, help=help_text)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else list(argv)
    command = next((w for w in words if not w.startswith("-")), None)  # the top level has options only before it
    parser = build_parser(only=command if command in COMMANDS else "")
    args = parser.parse_args(words)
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
