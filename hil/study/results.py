"""The results of a study on disk: ``DIR/results.csv`` streamed one row per finished case, ``DIR/study.json`` (what
the study is, to resume it), ``DIR/results.parquet`` at the end when pyarrow is installed.

Columns: ``case``, every varied key (SI value; a choice or a gain name as written; empty in the rows of the other
kind), ``<observer>_rmse_enc`` and ``<observer>_rmse_true`` [rad] for every observer, ``certified``, ``seconds``
(the case's wall time on its worker), ``worker`` (the Dask worker's address), ``error`` (empty: completed).
Numbers are written with ``repr`` (they read back bit for bit); a row is one ``write`` and a flush, so an
interrupted study leaves whole rows (a torn last line, from a kill mid-write, is dropped on resume).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, TextIO

from hil.study.worker import Row, rmse_columns
from observer.errors import ConfigError

RESULTS, STUDY, PARQUET = "results.csv", "study.json", "results.parquet"
TAIL = ("certified", "seconds", "worker", "error")
TEXT = frozenset({"case", "worker", "error"})


def columns(keys: Sequence[str], observers: tuple[str, ...]) -> tuple[str, ...]:
    return ("case", *keys, *rmse_columns(observers), *TAIL)


def identity(config_text: str, spec_text: str, cases: Sequence[str], cols: Sequence[str]) -> dict[str, Any]:
    """What ``study.json`` says: the inputs' digests, the case names and the columns (``--resume`` compares)."""
    return {"config_sha256": hashlib.sha256(config_text.encode()).hexdigest(),
            "spec_sha256": hashlib.sha256(spec_text.encode()).hexdigest(),
            "cases": list(cases), "columns": list(cols)}


def format_value(v: object) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def parse_value(column: str, text: str) -> float | str | bool | None:
    """A CSV cell back: numbers as floats (exactly), ``certified`` as a bool, an empty cell as None ("" in a text
    column)."""
    if column in TEXT:
        return text
    if text == "":
        return None
    if column == "certified":
        return text == "true"
    try:
        return float(text)
    except ValueError:
        return text


class ResultsFile:
    """``DIR/results.csv`` open for appending; a context manager. :meth:`add` writes one whole row and flushes."""

    def __init__(self, out: Path, cols: Sequence[str]) -> None:
        self.path = out / RESULTS
        self.columns = tuple(cols)
        new = not self.path.exists()
        self._f: TextIO = open(self.path, "a", encoding="utf-8", newline="")  # noqa: SIM115 - closed in close()
        if new:
            self._write(self.columns)

    def _write(self, cells: Iterable[str]) -> None:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(cells)
        self._f.write(buf.getvalue())
        self._f.flush()

    def add(self, row: Row) -> None:
        unknown = set(row) - set(self.columns)
        if unknown:
            raise ValueError(f"results row with unknown columns {sorted(unknown)}")
        self._write(format_value(row.get(c)) for c in self.columns)

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> ResultsFile:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def read_results(path: Path) -> tuple[tuple[str, ...], list[Row]]:
    """The columns and rows of a results.csv (a torn last line is left out)."""
    text = path.read_text(encoding="utf-8")
    if text and not text.endswith("\n"):
        text = text[:text.rfind("\n") + 1]
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        return (), []
    header = tuple(rows[0])
    return header, [{c: parse_value(c, v) for c, v in zip(header, r, strict=True)} for r in rows[1:]
                    if len(r) == len(header)]


def prepare(out: Path, ident: dict[str, Any], resume: bool) -> set[str]:
    """Check ``out`` (nothing is written yet): a new study needs a new or empty directory; ``resume`` needs the same
    study there. Returns the cases already done (resume); a torn last line is cut off the file.
    """
    study, results = out / STUDY, out / RESULTS
    if not resume:
        if results.exists() or study.exists():
            raise ConfigError(f"--out: {out} holds a study already (--resume completes it, or choose another DIR)")
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out: {out} is not a directory")
        return set()
    try:
        before = json.loads(study.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise ConfigError(f"--resume: {study} is missing or unreadable (no study to resume in {out})") from None
    for key, what in (("config_sha256", "configuration"), ("spec_sha256", "spec"), ("cases", "cases"),
                      ("columns", "columns")):
        if before.get(key) != ident[key]:
            raise ConfigError(f"--resume: the {what} changed since the study in {out} began")
    if not results.exists():
        return set()
    raw = results.read_bytes()
    if raw and not raw.endswith(b"\n"):
        with open(results, "r+b") as f:
            f.truncate(raw.rfind(b"\n") + 1)
    header, rows = read_results(results)
    if header and header != tuple(ident["columns"]):
        raise ConfigError(f"--resume: {results} has other columns than the study")
    return {str(r["case"]) for r in rows}


def begin(out: Path, ident: dict[str, Any]) -> None:
    """Create ``out`` and its ``study.json`` (a new study, once its cluster is up)."""
    out.mkdir(parents=True, exist_ok=True)
    if not (out / STUDY).exists():
        (out / STUDY).write_text(json.dumps(ident, indent=1) + "\n", encoding="utf-8")


def write_parquet(out: Path) -> Path | None:
    """``results.parquet`` from ``results.csv`` (numbers float64, ``certified`` bool), if pyarrow is installed."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    header, rows = read_results(out / RESULTS)
    data: dict[str, list[Any]] = {c: [r[c] for r in rows] for c in header}
    arrays = {}
    for c, vals in data.items():
        present = [v for v in vals if v is not None]
        if c == "certified":
            arrays[c] = pa.array(vals, type=pa.bool_())
        elif present and all(isinstance(v, float) for v in present):
            arrays[c] = pa.array(vals, type=pa.float64())
        else:
            arrays[c] = pa.array([None if v is None else str(v) for v in vals], type=pa.string())
    path = out / PARQUET
    pq.write_table(pa.table(arrays), path)
    return path
