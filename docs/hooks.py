"""MkDocs hook: the reference pages' generated parts, made from the code at build time so that they cannot drift.

A page holds a marker ``<!-- generated: NAME -->`` where the part goes:

- ``config-reference``: every configuration key the loader reads (:mod:`hil.config.reference`);
- ``fault-kinds``: the fault grammar's kinds and keys (:data:`hil.config.faults.KEYS`);
- ``cli-reference``: the ``--help`` of ``hil``, each of its commands, and ``sim-plant`` (their argparse parsers);
- ``benches``: every ``bench/`` script's docstring;
- ``exit-codes``: ``hil run``'s stop reasons with their exit codes (:data:`hil.cli.exitcodes.EXIT_CODES`), each
  described by the comment beside it in :class:`hil.run.loop.StopReason`.

A marker no generator knows is an error (the strict build fails).
"""

from __future__ import annotations

import argparse
import inspect
import os
import re
from collections.abc import Callable
from typing import Any

_MARKER = re.compile(r"<!-- generated: (?P<name>[a-z-]+) -->")
_WIDTH = "100"  # argparse wraps --help to $COLUMNS


def _help(parser: argparse.ArgumentParser) -> str:
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = _WIDTH
    try:
        return parser.format_help()
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:  # argparse keeps its sub-commands only here
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def cli_reference() -> str:
    from hil.cli.main import build_parser
    from sim_plant.cli import build_parser as sim_parser

    out: list[str] = []

    def block(title: str, parser: argparse.ArgumentParser) -> None:
        out.extend([f"## `{title}`", "", "```text", _help(parser).rstrip(), "```", ""])
        for name, sub in _subparsers(parser).items():
            block(f"{title} {name}", sub)

    block("hil", build_parser())
    block("sim-plant", sim_parser())
    return "\n".join(out)


def exit_codes() -> str:
    from hil.cli.exitcodes import EXIT_CODES
    from hil.run.reasons import StopReason

    said = dict(re.findall(r"^\s+([A-Z_]+) = \d+\s+# (.+)$", inspect.getsource(StopReason), re.MULTILINE))
    out = ["| stop reason | exit code | what stopped the run |", "|---|---|---|"]
    for reason in StopReason:
        if reason not in EXIT_CODES or reason.name not in said:
            raise ValueError(f"StopReason.{reason.name}: no exit code or no comment to describe it")
        out.append(f"| `{reason.name}` | {EXIT_CODES[reason]} | {said[reason.name]} |")
    return "\n".join(out) + "\n"


def _config() -> str:
    from hil.config.reference import reference_page

    return reference_page()


def _faults() -> str:
    from hil.config.reference import fault_table

    return fault_table()


def benches() -> str:
    """Each ``bench/*.py`` with its module docstring (what it prints and how to call it)."""
    import ast
    from pathlib import Path

    out: list[str] = []
    for path in sorted((Path(__file__).resolve().parents[1] / "bench").glob("*.py")):
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")))
        if not doc:
            raise ValueError(f"{path}: a bench script says what it measures in its docstring")
        out += [f"## `bench/{path.name}`", "", doc, ""]
    return "\n".join(out)


GENERATORS: dict[str, Callable[[], str]] = {"config-reference": _config, "fault-kinds": _faults,
                                            "cli-reference": cli_reference, "exit-codes": exit_codes,
                                            "benches": benches}


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    def fill(m: re.Match[str]) -> str:
        name = m["name"]
        if name not in GENERATORS:
            raise ValueError(f"{page.file.src_path}: unknown generated part {name!r}")
        return GENERATORS[name]()

    return _MARKER.sub(fill, markdown)
