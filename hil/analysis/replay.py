"""Offline replay of a run log: the observers re-run from the recorded inputs through the shared pipeline.

Inputs of cycle k, as logged by the loop: the unwrapped encoder counts ``counts_m``, ``counts_l`` and the motor
torque actually sent ``tau_cmd`` [N m] (after saturation and ‰ quantisation). They go through
:class:`hil.run.pipeline.EstimationPipeline` exactly as online — ``estimate(counts_m, counts_l)`` then
``commanded(tau_cmd)``, on the logged sample intervals ``h`` and gap marks ``gap`` — so with the recorded
configuration every estimate is bit-identical to the logged one
(checked here, per observer, on every cycle).

The observers always run from the first cycle (their state at the start of a window depends on everything
before it); ``window`` only selects which cycles are scored. The errors are those of :func:`hil.analysis.scoring.score`:

.. math:: e_k = \\hat\\theta_{l,k} - \\theta_{l,k}, \\qquad
          \\mathrm{RMSE} = \\sqrt{\\tfrac{1}{N}\\textstyle\\sum_{k \\in W} e_k^2}

against the load encoder (the paper's metric) and, with a truth log, against the true link angle.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from drivers.units import AxisScale, counts_per_rad
from hil.analysis.scoring import Scores
from hil.config import Config, EmulatorMode, PlantSource, merged_plant, parse_config, with_overrides
from hil.log.ahead import read_ahead
from hil.log.columns_read import CYCLES, TruthByCycle, batches, column_blocks, open_truth
from hil.log.errors import BadLogError, LogError
from hil.log.parts import Reader, open_run
from hil.log.read import event_kind
from hil.log.runlog import LOG_FORMAT
from hil.log.schemas import META_LOG, OBSERVER_SUFFIXES, TOPIC_CYCLE, TOPIC_EVENTS, EventKind
from hil.run.accelerometer import describe_source, make_sensor_input
from hil.run.metrics import percentiles_us
from hil.run.pipeline import EstimationPipeline, build_observers, make_lowpass
from observer.errors import ConfigError, HilError

Gain = tuple[float, float, float, float]
_NEEDED_FIELDS = ("cycle", "t", "counts_m", "counts_l", "theta_l", "tau_cmd", "late_us", "compute_us")
_INSTANT_FIELDS = ("h", "gap")  # logged since issue 17; a log without them ran on uniform instants, without gaps
_FORMATS = tuple(str(f) for f in range(1, LOG_FORMAT + 1))  # 1: /hil/cycle only; 2: + /hil/columns; 3: epoch clock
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


@dataclass(frozen=True, slots=True)
class LoopReport:
    """The loop as the log recorded it: cycles, missed deadlines, how it ended, timing percentiles and series."""

    cycles: int
    missed: int  # cycles woken later than one period
    overrun_events: int  # the loop's OVERRUN events: SYNCs sent so late that the schedule moved on (hil.run.loop)
    end: str  # the message of the last stop event
    safe_stop: bool
    late_us: dict[str, float]  # p50 / p99 / p999 / max [µs]
    compute_us: dict[str, float]
    late_us_series: np.ndarray  # every cycle's wake lateness [µs]
    compute_us_series: np.ndarray

    def as_json(self) -> dict[str, Any]:
        """The report's ``loop`` entry (without the series)."""
        return {"cycles": self.cycles, "missed": self.missed, "overrun_events": self.overrun_events, "end": self.end,
                "safe_stop": self.safe_stop, "late_us": self.late_us, "compute_us": self.compute_us}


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
    loop: LoopReport
    series: Series
    wall_s: float
    lockstep: bool = False  # the run was lockstep: its wake lateness is zero by construction
    acceleration: str = ""  # where y₂ came from (hil.run.accelerometer.describe_source)


def _bad(path: Path, why: str) -> BadLogError:
    return BadLogError(f"{path}: {why}")


def open_log(path: Path) -> tuple[Reader, RecordedRun]:
    """Open and check a run log — a file, or a split run's parts named by one of them, their directory or a glob
    (:func:`hil.log.parts.open_run`); every problem is a one-line :class:`BadLogError` naming the file."""
    path = Path(path)
    if path.is_file() and path.stat().st_size == 0:
        raise _bad(path, "empty file (not an MCAP log)")
    try:
        reader = open_run(path)
        path = reader.path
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
    expected = (int(summary["cycles"]) if summary and "cycles" in summary else round(cfg.loop.duration * cfg.loop.rate)
                if math.isfinite(cfg.loop.duration)  # else an unbounded run cut short: ≥ 300 B a cycle in its files
                else sum(p.stat().st_size for p in getattr(reader, "paths", (reader.path,))) // 300)
    return reader, RecordedRun(cfg, observers, cfg.observer.gain, fields, cfg_meta.get("overrides", "{}"), complete,
                               expected)


def apply_recorded_overrides(cfg: Config, overrides: str, path: Path) -> Config:
    """The configuration with the rate/duration/mode the run was given on its command line (JSON)."""
    try:
        ov = json.loads(overrides)
        mode = ov.get("mode")
        cfg = with_overrides(cfg, rate=ov.get("rate"), duration=ov.get("duration"),
                             mode=None if mode is None else EmulatorMode[str(mode).upper()])
        if ov.get("plant"):  # hil run --plant: the model the observers carried
            keys = tuple((str(k), float(v)) for k, v in ov["plant"].items())
            cfg = dataclasses.replace(cfg, plant=merged_plant(cfg.plant, keys),
                                      plant_file=PlantSource(str(ov.get("plant_file", "")), keys))
        return cfg
    except (ValueError, KeyError, AttributeError, TypeError):
        raise _bad(path, f"'config' metadata: overrides {overrides!r} are not valid") from None


def check_config(cfg: Config, rec: RecordedRun) -> None:
    """A replay configuration must sample at the log's rate (Δt enters every observer step)."""
    if abs(cfg.loop.rate - rec.config.loop.rate) > 1e-9 * rec.config.loop.rate:
        raise ConfigError(f"--config: loop.rate {cfg.loop.rate:g} Hz differs from the log's {rec.config.loop.rate:g} Hz")


def scales(cfg: Config) -> tuple[AxisScale, AxisScale]:
    """Motor and load axis scales as the master builds them (counts → rad needs resolution, sign, offset only)."""
    return (AxisScale.of_drive(cfg.encoder.resolution, cfg.drives.motor),
            AxisScale.of_drive(cfg.encoder.resolution, cfg.drives.load))


def replay(log: Path, *, config: Config | None = None, observers: Sequence[str] | None = None,
           gains: Mapping[str, Gain] | None = None, truth: Path | None = None,
           window: tuple[float, float | None] = (1.0, None),
           progress: Callable[[float, float, float], None] | None = None,
           opened: tuple[Reader, RecordedRun] | None = None, truth_reader: Reader | None = None) -> ReplayResult:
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
    opened, truth_reader : optional
        What :func:`open_log` and :func:`open_truth` returned for ``log`` and ``truth`` (the caller checked them
        already): the summary of a long log takes seconds to parse.
    """
    t_start = time.perf_counter()
    reader, rec = open_log(log) if opened is None else opened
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
    sensor = make_sensor_input(cfg)
    if sensor is not None and "counts_a" not in rec.fields:
        raise ConfigError("observer.acceleration: accelerometer, but the log has no accelerometer counts (counts_a): "
                          "it was run on the load encoder")
    pipeline = EstimationPipeline(obs, sm, sl, dt, make_lowpass(cfg), sensor)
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
    aligner = (TruthByCycle(truth_reader if truth_reader is not None else open_truth(truth_path))
               if truth_path is not None else None)
    total = Scores.empty(names, aligner is not None)
    side: dict[str, list[bytes]] = {TOPIC_EVENTS: []}
    k = 0  # cycles replayed
    last_t = 0.0
    next_progress = time.perf_counter() + 0.5
    expected_s = rec.expected_cycles * dt
    try:
        instants = all(f in rec.fields for f in _INSTANT_FIELDS)
        needed = (*_NEEDED_FIELDS, *(_INSTANT_FIELDS if instants else ()), *(("counts_a",) if sensor is not None else ()),
                  *(f"{n}_{sfx}" for _i, n in logged for sfx in OBSERVER_SUFFIXES))
        # read and decoded by a forked child while this process estimates and scores (hil.log.ahead)
        for b in read_ahead(lambda: batches(column_blocks(reader, CYCLES, needed, side=side), _BATCH),
                            ("t_ns", *needed), str(log), side):
            n = b["t_ns"].shape[0]
            _tm, _tl, est = pipeline.estimate_block(b["counts_m"], b["counts_l"], b["tau_cmd"],
                                                    b["h"] if instants else None, b["gap"] if instants else None,
                                                    b.get("counts_a"))
            t = b["t"]
            last_t = float(t[-1])
            for i, name in logged:
                _compare(est[i], b, name, mismatch, max_diff)
            true_l = aligner.theta_l(b["cycle"]) if aligner is not None else np.full(n, math.nan)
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
            total.add_block(t, enc, [e[:, 0] for e in est], true_l if aligner is not None else None, (t_from, t_to),
                            b["gap"] if instants else None)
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
    try:
        events = [json.loads(e) for e in side[TOPIC_EVENTS]]
    except ValueError:
        raise _bad(Path(log), f"{TOPIC_EVENTS}: a message is not JSON") from None
    kinds = [event_kind(e) for e in events]
    ends = [(kind, e) for kind, e in zip(kinds, events, strict=True) if kind in (EventKind.STOP, EventKind.SAFE_STOP)]
    loop = LoopReport(k, missed, kinds.count(EventKind.OVERRUN),
                      ends[-1][1]["message"] if ends else "no stop event (the log ends early)",
                      bool(ends) and ends[-1][0] is EventKind.SAFE_STOP,
                      percentiles_us(late_a), percentiles_us(comp_a), late, compute)
    return ReplayResult(Path(log), truth_path, not rec.complete, k, last_t + dt, cfg.loop.rate,
                        counts_per_rad(cfg.encoder.resolution), names,
                        {name: (g[0], g[1], g[2], g[3]) for name, g in used.items()},
                        config is None and not gains and observers is None,
                        (t_from, min(t_to, last_t)), total,
                        {name: Identity(k, mismatch[name], max_diff[name]) for _i, name in logged}, loop, series,
                        time.perf_counter() - t_start, rec.config.emulator.mode is EmulatorMode.LOCKSTEP,
                        describe_source(cfg))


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


__all__ = ["HilError", "Identity", "LoopReport", "RecordedRun", "ReplayResult", "Series", "apply_recorded_overrides",
           "check_config", "open_log", "open_truth", "progress_line", "replay", "scales"]
