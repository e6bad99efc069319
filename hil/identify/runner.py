"""Running the experiments: each one a session of ``hil run``'s own (:func:`hil.run.session.run_session`) with
the experiment's reference, feed-forward torque and envelope, logged to MCAP like any run.

``--emulate`` runs them in lockstep against the emulated rig in this process (:mod:`hil.study.inprocess`): the
same master, loop and frames, deterministic, several times faster than real time. On a real bus they run on the
clock, one after another, after the one confirmation of the command.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can

from hil.config import Config, differing_keys, emulated_plant
from hil.identify import record
from hil.identify.design import Design, ExperimentKind, design, experiment
from hil.log.runlog import config_metadata
from hil.run.loop import StopReason
from hil.run.session import SessionResult, run_session
from hil.run.signals import SignalGuard
from hil.study.inprocess import session_in_process
from observer.kinds import ObserverKind


@dataclass(frozen=True, slots=True)
class Outcome:
    kind: ExperimentKind
    log: Path
    result: SessionResult
    design: Design


def experiment_config(cfg: Config, d: Design) -> Config:
    """The configuration a session of ``d`` runs: its duration, and only the rigid observer (estimates are not
    what an experiment is for)."""
    return dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, duration=d.duration),
                               observer=dataclasses.replace(cfg.observer, run=(ObserverKind.RIGID,)))


def log_metadata(cfg: Config, kind: ExperimentKind, yaml_text: str, emulate: bool) -> dict[str, dict[str, str]]:
    emulated = emulated_plant(cfg)
    return {"config": {**config_metadata(cfg), "yaml": yaml_text, "overrides": json.dumps({})},
            record.META: record.metadata(cfg, kind),
            "observer": {"gain": ",".join(repr(g) for g in cfg.observer.gain), "run": "rigid"},
            "run": {"emulate": str(emulate), "mode": "lockstep" if emulate else "wall_clock",
                    "rate_hz": repr(cfg.loop.rate), "truth_log": "",
                    "emulated_plant_differs": ",".join(differing_keys(cfg.plant, emulated)) if emulate else ""}}


def run_experiments(cfg: Config, kinds: tuple[ExperimentKind, ...], out: Path, yaml_text: str, *,
                    bus: can.BusABC | None = None, guard: SignalGuard | None = None,
                    announce: Callable[[str], None] | None = None) -> list[Outcome]:
    """Run ``kinds`` in order, each logged to ``out/<kind>.mcap``; stop at the first that does not complete
    (its log is kept). ``bus``: a real rig's, open and confirmed; None: the emulated rig in this process."""
    outcomes: list[Outcome] = []
    for kind in kinds:
        d = design(cfg, kind)
        ecfg = experiment_config(cfg, d)
        path = out / f"{kind.label}.mcap"
        meta = log_metadata(ecfg, kind, yaml_text, bus is None)
        if announce is not None:
            announce(f"{kind.label}: {d.duration:.1f} s of rig time")
        if bus is None:
            result = session_in_process(ecfg, ecfg, path, meta, experiment=experiment(ecfg, d), overwrite=True)
        else:
            result = run_session(ecfg, bus, path, meta, guard or SignalGuard(), lockstep=False,
                                 tpdo_deadline=ecfg.loop.tpdo_deadline, overwrite=True, experiment=experiment(ecfg, d))
        outcomes.append(Outcome(kind, path, result, d))
        if result.reason is not StopReason.COMPLETED or result.log_error:
            break
    return outcomes


def rig_seconds(cfg: Config, kinds: tuple[ExperimentKind, ...]) -> float:
    """The rig time the experiments take (the loop's cycles; bring-up not counted)."""
    return math.fsum(design(cfg, k).duration for k in kinds)
