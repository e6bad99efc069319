"""An experiment's record: its run log read back into the arrays the fits use, and the check that a log
(``--from``) belongs to the configuration at hand.

The loop logs at each cycle k the encoders at the SYNC instant t_k and the torque it commanded (``tau_cmd``, as
sent: rounded to the drive's per-mille). A CiA 402 drive in cyclic synchronous torque applies a command from the
next SYNC on, so the torque over [t_k, t_{k+1}) is the command of cycle k − 1 (0 before the loop's first).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.config import Config
from hil.identify.design import ExperimentKind
from hil.log.columns_read import CYCLES, column_blocks
from hil.log.errors import BadLogError, LogError
from hil.log.parts import open_run
from observer.errors import ConfigError

META = "identify"  # the metadata record of an experiment's log
FIELDS = ("cycle", "theta_m", "theta_l", "tau_cmd", "gap")


@dataclass(frozen=True, slots=True)
class Record:
    """One experiment's samples, on consecutive cycles from the first logged one.

    Attributes
    ----------
    theta_m, theta_l : (N,) float arrays
        Encoder angles at t_k [rad].
    tau : (N,) float array
        Motor torque applied over [t_k, t_{k+1}) [N m].
    valid : (N,) bool array
        A fresh sample of both encoders (no gap, no missing cycle).
    """

    kind: ExperimentKind
    source: str
    dt: float
    first_cycle: int
    theta_m: np.ndarray
    theta_l: np.ndarray
    tau: np.ndarray
    valid: np.ndarray
    resolution: int

    @property
    def quantum(self) -> float:
        """One encoder count [rad]."""
        return 2 * np.pi / self.resolution


def fingerprint(cfg: Config) -> dict[str, object]:
    """What must agree between a configuration and the logs it fits (``--from``): the rate, the encoders, the
    drives' scaling and the experiments themselves. The plant is not in it (that is what is being identified), nor
    the fit's options."""
    d = cfg.drives
    return {"loop.rate": cfg.loop.rate, "encoder.resolution": cfg.encoder.resolution,
            "drives.motor": [d.motor.node_id, d.motor.rated_torque, d.motor.direction],
            "drives.load": [d.load.node_id, d.load.rated_torque, d.load.direction],
            **{f"identify.{k}": v for k, v in _flat(dataclasses.asdict(cfg.identify)).items()
               if not k.startswith("fit.")}}  # the fit's options do not change what was recorded


def _flat(d: dict[str, object], prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def metadata(cfg: Config, kind: ExperimentKind) -> dict[str, str]:
    return {"experiment": kind.label, "fingerprint": json.dumps(fingerprint(cfg), sort_keys=True)}


def read_record(path: Path, cfg: Config) -> Record:
    """The record of the experiment log ``path``; a :class:`BadLogError` for what is not one, a
    :class:`ConfigError` naming the first key that differs for a log of another configuration or rate."""
    try:
        reader = open_run(path)
        meta = reader.metadata()
    except LogError as exc:
        raise BadLogError(str(exc)) from None
    if META not in meta or "experiment" not in meta[META]:
        raise BadLogError(f"{path}: not a log of hil identify (no {META!r} metadata record)")
    try:
        kind = ExperimentKind[meta[META]["experiment"].upper()]
        theirs = json.loads(meta[META].get("fingerprint", "{}"))
    except (KeyError, ValueError):
        raise BadLogError(f"{path}: {META!r} metadata: unknown experiment or fingerprint") from None
    ours = fingerprint(cfg)
    for key in ours:
        if json.dumps(theirs.get(key)) != json.dumps(ours[key]):
            raise ConfigError(f"--from {path}: recorded with {key} = {theirs.get(key)!r}, the configuration has "
                              f"{ours[key]!r}")
    fields = reader.fields()
    missing = [f for f in FIELDS if f not in fields]
    if missing:
        raise BadLogError(f"{path}: /hil/cycle lacks {', '.join(missing)} (both encoders and the torque are needed)")
    blocks = list(column_blocks(reader, CYCLES, FIELDS))
    if not blocks or sum(b["cycle"].shape[0] for b in blocks) < 2:
        raise BadLogError(f"{path}: fewer than 2 cycles")
    cols = {k: np.concatenate([b[k] for b in blocks]) for k in FIELDS}
    return _assemble(kind, str(path), cfg, cols)


def _assemble(kind: ExperimentKind, source: str, cfg: Config, cols: dict[str, np.ndarray]) -> Record:
    cycle = cols["cycle"].astype(np.int64)
    c0 = int(cycle[0])
    n = int(cycle[-1]) - c0 + 1
    idx = cycle - c0
    theta_m = np.full(n, np.nan)
    theta_l = np.full(n, np.nan)
    cmd = np.zeros(n)  # the loop commanded 0 in a cycle it did not log (its first answers not yet in)
    valid = np.zeros(n, dtype=bool)
    theta_m[idx], theta_l[idx], cmd[idx] = cols["theta_m"], cols["theta_l"], cols["tau_cmd"]
    valid[idx] = (cols["gap"] == 0) & np.isfinite(cols["theta_m"]) & np.isfinite(cols["theta_l"])
    tau = np.concatenate([[0.0], cmd[:-1]])
    if not valid.any():
        raise BadLogError(f"{source}: no cycle with both encoders")
    return Record(kind, source, 1.0 / cfg.loop.rate, c0, theta_m, theta_l, tau, valid, cfg.encoder.resolution)


def read_records(paths: list[Path], cfg: Config) -> dict[ExperimentKind, Record]:
    """The records of ``--from`` logs, one per experiment (two logs of one experiment: refused)."""
    out: dict[ExperimentKind, Record] = {}
    for path in paths:
        if not path.exists():
            raise ConfigError(f"--from: {path}: no such file")
        rec = read_record(path, cfg)
        if rec.kind in out:
            raise ConfigError(f"--from: {path} and {out[rec.kind].source} are both {rec.kind.label} experiments")
        out[rec.kind] = rec
    return out
