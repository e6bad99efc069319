"""Offline replay of a run log: the observers re-run from the recorded inputs through the shared pipeline.

Inputs of cycle k, as logged by the loop: the unwrapped encoder counts ``counts_m``, ``counts_l`` and the motor
torque actually sent ``tau_cmd`` [N m] (after saturation and ‰ quantisation). They go through
:class:`hil.run.pipeline.EstimationPipeline` exactly as online — ``estimate(counts_m, counts_l)`` then
``commanded(tau_cmd)`` — so with the recorded configuration every estimate is bit-identical to the logged one
(checked here, per observer, on every cycle).

The observers always run from the first cycle (their state at the start of a window depends on everything
before it); ``window`` only selects which cycles are scored. The errors are those of :func:`hil.analysis.scoring.score`:

.. math:: e_k = \\hat\\theta_{l,k} - \\theta_{l,k}, \\qquad
          \\mathrm{RMSE} = \\sqrt{\\tfrac{1}{N}\\textstyle\\sum_{k \\in W} e_k^2}

against the load encoder (the paper's metric) and, with a truth log, against the true link angle.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from drivers.units import AxisScale, counts_per_rad
from hil.analysis.scoring import TRUTH_COLUMNS_TOPIC, TRUTH_TOPIC, Scores
from hil.config import Config, EmulatorMode, parse_config, with_overrides
from hil.log.columns import BLOCK, TOPIC_COLUMNS, decode_columns
from hil.log.errors import BadLogError, LogError
from hil.log.read import ReadMode, RunLogReader
from hil.log.runlog import LOG_FORMAT
from hil.log.schemas import INTEGER_FIELDS, META_LOG, OBSERVER_SUFFIXES, TOPIC_CYCLE, TOPIC_EVENTS, EventKind
from hil.run.metrics import ErrorStats, percentiles_us
from hil.run.pipeline import EstimationPipeline, build_observers, make_lowpass
from observer.errors import ConfigError, HilError

Gain = tuple[float, float, float, float]
_NEEDED_FIELDS = ("cycle", "t", "counts_m", "counts_l", "theta_l", "tau_cmd", "late_us", "compute_us")
_FORMATS = tuple(str(f) for f in range(1, LOG_FORMAT + 1))  # 1: /hil/cycle only; 2: + /hil/columns
_MAX_SERIES = 120_000
_BATCH = 2000  # cycles replayed per batch  # samples kept per plotted series; longer logs are decimated for the plots only


@dataclass(frozen=True, slots=True)
class RecordedRun:
    """What a run log says about its run: the configuration as run, its observers and their gain."""

    config: Config
    observers: tuple[str, ...]
    gain: Gain
    fields: tuple[str, ...]
    config_overrides: str  # JSON of the rate/duration/mode given to hil run
    complete: bool  # the log was closed (footer and "summary" metadata present)
    expected_cycles: int  # from the "summary" record, else the configured duration


@dataclass(frozen=True, slots=True)
class Identity:
    """Replayed against logged estimates of one observer: cycles compared, cycles differing, max |difference|."""

    compared: int
    mismatched: int
    max_abs_diff: float

    @property
    def identical(self) -> bool:
        return self.compared > 0 and self.mismatched == 0


@dataclass
class Series:
    """Per-cycle traces for the plots (every ``stride``-th cycle): time, encoder, truth, estimates, timing."""

    stride: int
    names: tuple[str, ...]
    t: np.ndarray
    encoder: np.ndarray
    truth: np.ndarray
    estimates: dict[str, np.ndarray]

    def arrays(self) -> dict[str, np.ndarray]:
        out = {"t": self.t, "encoder": self.encoder, "truth": self.truth}
        out.update(self.estimates)
        return out


@dataclass
class ReplayResult:
    """Everything the report and the plots need."""

    log: Path
    truth_log: Path | None
    truncated: bool
    cycles: int
    duration: float  # s, t of the last cycle + Δt
    rate: float
    counts_per_rad: float
    observers: tuple[str, ...]
    gains: dict[str, Gain]
    recorded_config: bool
    window: tuple[float, float]
    scores: Scores
    identity: dict[str, Identity]
    loop: dict[str, Any]
    series: Series
    wall_s: float


def _bad(path: Path, why: str) -> BadLogError:
    return BadLogError(f"{path}: {why}")


def open_log(path: Path) -> tuple[RunLogReader, RecordedRun]:
    """Open and check a run log; every problem is a one-line :class:`BadLogError` naming the file."""
    path = Path(path)
    if path.is_file() and path.stat().st_size == 0:
        raise _bad(path, "empty file (not an MCAP log)")
    try:
        reader = RunLogReader(path)
        topics = reader.topics()
        meta = reader.metadata()
    except BadLogError:
        raise
    except LogError as exc:
        raise BadLogError(str(exc)) from None
    if TOPIC_CYCLE not in topics:
        raise _bad(path, f"no topic {TOPIC_CYCLE} (not a run log, or it ends before its first message)")
    for name in (META_LOG, "config"):
        if name not in meta:
            raise _bad(path, f"no {name!r} metadata record (not a run log?)")
    log_meta = meta[META_LOG]
    fmt = log_meta.get("format", "1")  # logs written before the key existed are format 1
    if fmt not in _FORMATS:
        raise _bad(path, f"log format {fmt!r}, this replay reads formats {', '.join(_FORMATS)}")
    fields = tuple(log_meta.get("fields", "").split(","))
    missing = [f for f in _NEEDED_FIELDS if f not in fields]
    if missing:
        raise _bad(path, f"/hil/cycle lacks the fields {', '.join(missing)}")
    cfg_meta = meta["config"]
    if "yaml" not in cfg_meta:
        raise _bad(path, "'config' metadata has no 'yaml' (the configuration as loaded)")
    try:
        cfg = parse_config(yaml.safe_load(cfg_meta["yaml"]), f"{path}:config")
        cfg = apply_recorded_overrides(cfg, cfg_meta.get("overrides", "{}"), path)
    except yaml.YAMLError:
        raise _bad(path, "'config' metadata: the yaml is not valid YAML") from None
    except ConfigError as exc:
        raise _bad(path, f"recorded configuration: {exc}") from None
    observers = tuple(o for o in log_meta.get("observers", "").split(",") if o)
    summary = meta.get("summary")
    complete = reader.complete and summary is not None
    expected = int(summary["cycles"]) if summary and "cycles" in summary else round(cfg.loop.duration * cfg.loop.rate)
    return reader, RecordedRun(cfg, observers, cfg.observer.gain, fields, cfg_meta.get("overrides", "{}"), complete,
                               expected)


def apply_recorded_overrides(cfg: Config, overrides: str, path: Path) -> Config:
    """The configuration with the rate/duration/mode the run was given on its command line (JSON)."""
    try:
        ov = json.loads(overrides)
        mode = ov.get("mode")
        return with_overrides(cfg, rate=ov.get("rate"), duration=ov.get("duration"),
                              mode=None if mode is None else EmulatorMode[str(mode).upper()])
    except (ValueError, KeyError, AttributeError):
        raise _bad(path, f"'config' metadata: overrides {overrides!r} are not valid") from None


def check_config(cfg: Config, rec: RecordedRun) -> None:
    """A replay configuration must sample at the log's rate (Δt enters every observer step)."""
    if abs(cfg.loop.rate - rec.config.loop.rate) > 1e-9 * rec.config.loop.rate:
        raise ConfigError(f"--config: loop.rate {cfg.loop.rate:g} Hz differs from the log's {rec.config.loop.rate:g} Hz")


def scales(cfg: Config) -> tuple[AxisScale, AxisScale]:
    """Motor and load axis scales as the master builds them (counts → rad needs resolution, sign, offset only)."""
    d, res = cfg.drives, cfg.encoder.resolution
    return (AxisScale(res, d.motor.rated_torque, d.motor.torque_limit, d.motor.direction, d.motor.offset),
            AxisScale(res, d.load.rated_torque, d.load.torque_limit, d.load.direction, d.load.offset))


def _blocks(reader: RunLogReader, fields: Sequence[str],
            events: list[dict[str, Any]]) -> Iterator[dict[str, np.ndarray]]:
    """Every cycle of the log as column blocks (``t_ns`` and ``fields`` → array), in one pass that also collects
    /hil/events.

    Format 2 logs: the /hil/columns blocks; each follows the /hil/cycle messages it repeats, so the cycles after
    the last block (a log cut by a crash) come from /hil/cycle. Logs without /hil/columns: /hil/cycle throughout.
    """
    topics = reader.topics()
    has_columns = TOPIC_COLUMNS in topics
    # A closed log is read through its index: the blocks alone (their total is checked against the statistics).
    skip_cycles = has_columns and reader.mode is ReadMode.INDEXED
    wanted = tuple(t for t in (TOPIC_CYCLE, TOPIC_COLUMNS, TOPIC_EVENTS)
                   if t in topics and not (skip_cycles and t == TOPIC_CYCLE))
    tail: list[bytes] = []  # /hil/cycle messages not (yet) covered by a block
    rows = 0
    for tag, data in reader.tagged_data(wanted):
        if wanted[tag] == TOPIC_CYCLE:
            tail.append(data)
            if not has_columns and len(tail) >= BLOCK:
                yield _rows_block(reader.path, tail, fields)
                tail.clear()
        elif wanted[tag] == TOPIC_EVENTS:
            events.append(json.loads(data))
        else:
            try:
                block = decode_columns(data, fields)
            except ValueError as exc:
                raise _bad(reader.path, str(exc)) from None
            n = block["t_ns"].shape[0]
            if not skip_cycles and n != len(tail):
                raise _bad(reader.path, f"a {TOPIC_COLUMNS} block of {n} cycles follows {len(tail)} {TOPIC_CYCLE} "
                                        "messages")
            rows += n
            tail.clear()
            yield block
    if tail:
        yield _rows_block(reader.path, tail, fields)
    if skip_cycles:
        logged = reader.statistics().message_counts.get(TOPIC_CYCLE, 0)
        if rows != logged:
            raise _bad(reader.path, f"{TOPIC_COLUMNS} holds {rows} cycles, {TOPIC_CYCLE} {logged}")


def _batches(blocks: Iterator[dict[str, np.ndarray]], rows: int = _BATCH) -> Iterator[dict[str, np.ndarray]]:
    """Consecutive blocks joined into batches of at least ``rows`` cycles (fewer, larger numpy and kernel calls)."""
    parts: list[dict[str, np.ndarray]] = []
    n = 0
    for b in blocks:
        parts.append(b)
        n += b["t_ns"].shape[0]
        if n >= rows:
            yield parts[0] if len(parts) == 1 else {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
            parts, n = [], 0
    if parts:
        yield parts[0] if len(parts) == 1 else {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _rows_block(path: Path, rows: Sequence[bytes], fields: Sequence[str]) -> dict[str, np.ndarray]:
    """/hil/cycle messages (JSON) as a column block; null → NaN."""
    try:
        docs = [json.loads(r) for r in rows]
        out: dict[str, np.ndarray] = {"t_ns": np.array([d["t_ns"] for d in docs], dtype=np.int64)}
        for f in fields:
            if f in INTEGER_FIELDS:
                out[f] = np.array([d[f] for d in docs], dtype=np.int64)
            else:
                out[f] = np.array([math.nan if d[f] is None else d[f] for d in docs], dtype=np.float64)
    except (ValueError, KeyError, TypeError) as exc:
        raise _bad(path, f"{TOPIC_CYCLE}: a message does not match the fields of the log ({exc})") from None
    return out


def open_truth(path: Path) -> RunLogReader:
    """Open and check the emulator's truth log (a :class:`BadLogError` naming it otherwise)."""
    try:
        reader = RunLogReader(path)
        if TRUTH_TOPIC not in reader.topics():
            raise BadLogError(f"truth log {path}: no topic {TRUTH_TOPIC}")
    except BadLogError:
        raise
    except LogError as exc:
        raise BadLogError(f"truth log: {exc}") from None
    return reader


class TruthColumns:
    """θl of the truth log by SYNC index, read in batches as the replay asks for increasing cycles (streamed).

    Truth record i is SYNC i and cycle k was sampled at SYNC k (see :class:`hil.analysis.scoring.TruthAligner`, the
    record-at-a-time version). The records come from the truth log's column blocks, or, in a log without them,
    ``batch`` JSON records at a time through one ``json.loads``.
    """

    __slots__ = ("_base", "_done", "_it", "_theta", "matched")

    def __init__(self, reader: RunLogReader, batch: int = 4096) -> None:
        self._it = _truth_batches(reader, batch)
        self._base = 0  # SYNC index of self._theta[0]
        self._theta = np.empty(0)
        self._done = False
        self.matched = 0

    def theta_l(self, cycles: np.ndarray) -> np.ndarray:
        """θl at SYNC ``cycles`` (increasing, and not below an earlier call's); NaN past the log's end."""
        if cycles.size == 0:
            return np.empty(0)
        while not self._done and cycles[-1] >= self._base + self._theta.shape[0]:
            more = next(self._it, None)
            if more is None:
                self._done = True
                break
            keep = max(0, min(int(cycles[0]) - self._base, self._theta.shape[0]))  # drop what is behind
            self._theta = np.concatenate((self._theta[keep:], more))
            self._base += keep
        idx = cycles - self._base
        ok = (idx >= 0) & (idx < self._theta.shape[0])
        out = np.full(cycles.shape[0], math.nan)
        out[ok] = self._theta[idx[ok]]
        self.matched += int(np.count_nonzero(ok))
        return out


def _truth_batches(reader: RunLogReader, batch: int) -> Iterator[np.ndarray]:
    """θl of the truth records in order, as arrays: the /plant/truth_columns blocks where the log has them (each
    follows the records it repeats), the JSON records (``batch`` a decode) for the rest."""
    try:
        known = reader.topics()
        # a finished log with columns: the blocks alone (their total checked against the statistics below)
        blocks_only = TRUTH_COLUMNS_TOPIC in known and reader.mode is ReadMode.INDEXED
        topics = tuple(t for t in (TRUTH_TOPIC, TRUTH_COLUMNS_TOPIC)
                       if t in known and not (blocks_only and t == TRUTH_TOPIC))
        part: list[bytes] = []
        rows = 0
        for tag, data in reader.tagged_data(topics):
            if topics[tag] == TRUTH_TOPIC:
                part.append(data)
                if len(part) >= batch and len(topics) == 1:
                    yield _theta_l(part)
                    part = []
                continue
            try:
                block = decode_columns(data, ("theta_l",))
            except ValueError as exc:
                raise BadLogError(f"truth log: {exc}") from None
            n = block["theta_l"].shape[0]
            if not blocks_only and n != len(part):
                raise BadLogError(f"truth log: a {TRUTH_COLUMNS_TOPIC} block of {n} records follows {len(part)} "
                                  f"{TRUTH_TOPIC} records")
            part = []
            rows += n
            yield block["theta_l"]
        if part:
            yield _theta_l(part)
        if blocks_only and rows != (logged := reader.statistics().message_counts.get(TRUTH_TOPIC, 0)):
            raise BadLogError(f"truth log: {TRUTH_COLUMNS_TOPIC} holds {rows} records, {TRUTH_TOPIC} {logged}")
    except BadLogError:
        raise
    except LogError as exc:
        raise BadLogError(f"truth log: {exc}") from None


def _theta_l(records: list[bytes]) -> np.ndarray:
    try:
        return np.array([r["theta_l"] for r in json.loads(b"[" + b",".join(records) + b"]")], dtype=np.float64)
    except (ValueError, KeyError, TypeError) as exc:
        raise BadLogError(f"truth log: a {TRUTH_TOPIC} record is not what the emulator writes ({exc})") from None


def replay(log: Path, *, config: Config | None = None, observers: Sequence[str] | None = None,
           gains: Mapping[str, Gain] | None = None, truth: Path | None = None,
           window: tuple[float, float | None] = (1.0, None),
           progress: Callable[[float, float, float], None] | None = None) -> ReplayResult:
    """Re-run the observers over ``log`` and score them in ``window`` (observers always run from the start).

    Parameters
    ----------
    log : Path
    config : Config, optional
        Default: the recorded configuration (bit-identical estimates).
    observers : names, optional
        Default: the configuration's ``observer.run``.
    gains : name → (L1, L2, L3, L4), optional
        Gains replacing the configured one for these observers.
    truth : Path, optional
        The emulator's truth log (aligned by cycle index).
    window : (from, to) [s]
        Scored interval; ``to`` None: to the end.
    progress : callable(t, duration, wall_s), optional
        Called about twice a second.
    """
    t_start = time.perf_counter()
    reader, rec = open_log(log)
    cfg = config if config is not None else rec.config
    check_config(cfg, rec)
    names = tuple(observers) if observers is not None else tuple(cfg.observer.run)
    gains = dict(gains or {})
    for n in gains:
        if n not in names:
            raise ConfigError(f"--gain: observer {n!r} is not replayed (replayed: {', '.join(names)})")
    obs = build_observers(cfg, names, gains)
    used = {n: tuple(gains.get(n, cfg.observer.gain)) for n in names}
    dt = 1.0 / cfg.loop.rate
    sm, sl = scales(cfg)
    pipeline = EstimationPipeline(obs, sm, sl, dt, make_lowpass(cfg))
    t_from, t_to = window[0], (math.inf if window[1] is None else window[1])
    if not t_to > t_from:
        raise ConfigError(f"--from/--to: empty window [{t_from}, {t_to}] s")

    logged = [(names.index(n), n) for n in names if f"{n}_{OBSERVER_SUFFIXES[0]}" in rec.fields]
    mismatch = {n: 0 for _i, n in logged}
    max_diff = {n: 0.0 for _i, n in logged}
    stride = max(1, -(-rec.expected_cycles // _MAX_SERIES))
    traces: dict[str, list[np.ndarray]] = {n: [] for n in ("t", "encoder", "truth", "late", "compute", *names)}
    period_us = 1e6 * dt
    missed = 0
    truth_path = truth
    aligner = TruthColumns(open_truth(truth_path)) if truth_path is not None else None
    total = Scores(names, {n: ErrorStats() for n in names}, {n: ErrorStats() for n in names} if aligner else {})
    events: list[dict[str, Any]] = []
    k = 0  # cycles replayed
    last_t = 0.0
    next_progress = time.perf_counter() + 0.5
    expected_s = rec.expected_cycles * dt
    try:
        needed = (*_NEEDED_FIELDS, *(f"{n}_{sfx}" for _i, n in logged for sfx in OBSERVER_SUFFIXES))
        for b in _batches(_blocks(reader, needed, events)):
            n = b["t_ns"].shape[0]
            _tm, _tl, est = pipeline.estimate_block(b["counts_m"], b["counts_l"], b["tau_cmd"])
            t = b["t"]
            last_t = float(t[-1])
            for i, name in logged:
                _compare(est[i], b, name, mismatch, max_diff)
            true_l = np.full(n, math.nan)
            if aligner is not None:
                true_l = aligner.theta_l(b["cycle"])
                total.truth_cycles += int(np.count_nonzero(~np.isnan(true_l)))
            traces["late"].append(b["late_us"])
            traces["compute"].append(b["compute_us"])
            missed += int(np.count_nonzero(b["late_us"] > period_us))
            enc = b["theta_l"]
            pick = slice((-k) % stride, n, stride)
            traces["t"].append(t[pick])
            traces["encoder"].append(enc[pick])
            traces["truth"].append(true_l[pick])
            for name, e in zip(names, est, strict=True):
                traces[name].append(e[pick, 0])
            scored = (t >= t_from) & (t <= t_to)
            if scored.any():
                have_truth = scored & ~np.isnan(true_l)
                for name, e in zip(names, est, strict=True):
                    total.vs_encoder[name].add_array(e[scored, 0] - enc[scored])
                    if aligner is not None:
                        total.vs_truth[name].add_array(e[have_truth, 0] - true_l[have_truth])
            k += n
            if progress is not None and time.perf_counter() >= next_progress:
                next_progress += 0.5
                progress(last_t, expected_s, time.perf_counter() - t_start)
    except BadLogError:
        raise
    except LogError as exc:
        raise BadLogError(str(exc)) from None
    if k == 0:
        raise _bad(Path(log), f"no {TOPIC_CYCLE} messages to replay")
    # As score(): an observer with no scored cycle (the window past the log's end) has no error entry.
    total.vs_encoder = {n: st for n, st in total.vs_encoder.items() if st.n}
    total.vs_truth = {n: st for n, st in total.vs_truth.items() if st.n}
    tr = {name: np.concatenate(parts) for name, parts in traces.items()}
    series = Series(stride, names, tr["t"], tr["encoder"], tr["truth"], {n: tr[n] for n in names})
    late, compute = tr["late"], tr["compute"]
    late_a = late * 1e3  # µs → ns for percentiles_us
    comp_a = compute * 1e3
    ends = [e for e in events if e.get("code") in (EventKind.STOP, EventKind.SAFE_STOP)]
    loop = {"cycles": k, "missed": missed, "overrun_events": sum(e.get("code") == EventKind.OVERRUN for e in events),
            "end": ends[-1]["message"] if ends else "no stop event (the log ends early)",
            "safe_stop": bool(ends) and ends[-1]["code"] == EventKind.SAFE_STOP,
            "late_us": percentiles_us(late_a), "compute_us": percentiles_us(comp_a),
            "late_us_series": late, "compute_us_series": compute}
    return ReplayResult(Path(log), truth_path, not rec.complete, k, last_t + dt, cfg.loop.rate,
                        counts_per_rad(cfg.encoder.resolution), names,
                        {name: (g[0], g[1], g[2], g[3]) for name, g in used.items()},
                        config is None and not gains and observers is None,
                        (t_from, min(t_to, last_t)), total,
                        {name: Identity(k, mismatch[name], max_diff[name]) for _i, name in logged}, loop, series,
                        time.perf_counter() - t_start)


def _compare(est: np.ndarray, block: Mapping[str, np.ndarray], name: str, mismatch: dict[str, int],
             max_diff: dict[str, float]) -> None:
    """Count the cycles of a block whose replayed estimate (n, 4) differs in any bit from the logged one."""
    logged = np.stack([block[f"{name}_{s}"] for s in OBSERVER_SUFFIXES], axis=1)
    same = (est == logged) | (np.isnan(est) & np.isnan(logged))
    bad = ~same.all(axis=1)
    count = int(np.count_nonzero(bad))
    if count:
        mismatch[name] += count
        d = np.abs(est[bad] - logged[bad])
        d = d[~np.isnan(d)]
        if d.size and not d.max() <= max_diff[name]:
            max_diff[name] = float(d.max())


def progress_line(t: float, duration: float, wall: float) -> None:
    """One updating stderr line: replayed seconds, of how many, speed as a multiple of real time."""
    speed = t / wall if wall > 0 else 0.0
    sys.stderr.write(f"\rhil replay: {t:7.1f} / {duration:.1f} s  ({speed:.0f}x real time)")
    sys.stderr.flush()


__all__ = ["HilError", "Identity", "RecordedRun", "ReplayResult", "Series", "apply_recorded_overrides", "check_config",
           "open_log", "open_truth", "progress_line", "replay", "scales"]
