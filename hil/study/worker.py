"""What a Dask worker does with one case: certify its gain, run it in process, and return its results row.

A case's failure is its result: whatever it raises, or a run that ends in a safe stop, is returned as the row's
``error`` (the study goes on); only a worker that dies leaves the row to the client (:mod:`hil.study.runner`).
"""

from __future__ import annotations

import dataclasses
import functools
import time

from hil.study.cases import Case
from hil.study.inprocess import STALL_TOLERANCE, Transport, run_lockstep
from observer.params import PlantParams

Row = dict[str, float | str | bool | None]


def rmse_columns(observers: tuple[str, ...]) -> tuple[str, ...]:
    """``<observer>_rmse_enc`` and ``<observer>_rmse_true`` [rad] for every observer."""
    return tuple(f"{n}_rmse_{m}" for n in observers for m in ("enc", "true"))


@functools.lru_cache(maxsize=256)
def certified(plant: PlantParams, rate: float, gain: tuple[float, float, float, float], epsilon: float) -> bool:
    """Whether ``gain`` passes ``hil design --method certify`` on ``plant`` at ``rate`` (a pure function: cached,
    since the cases of a study share a few models and gains)."""
    from observer.design import DesignMethod, design  # cvxpy: seconds to import, once per worker
    from observer.errors import ObserverDesignError

    try:
        design(plant, DesignMethod.CERTIFY, epsilon=epsilon, rate=rate, gain=gain)
    except ObserverDesignError:
        return False
    return True


def worker_address() -> str:
    """The Dask worker's address, or "" outside a worker."""
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return ""


def run_case(case: Case, transport: Transport = Transport.LINK) -> Row:
    """The results row of one case (see :mod:`hil.study.results` for the columns).

    ``certified``: the case's gain (``observer.gain``) passes ``certify`` on the case's model — the observers'
    (``plant.*`` keys leave it as configured: a certificate is about the observer's own assumptions, and what a
    mismatched plant does to it is what the RMSEs show) — at the case's rate. Cached: one solve per distinct model
    and gain on each worker.
    """
    t0 = time.perf_counter()
    observers = case.observed.observer.run
    row: Row = {"case": case.name, **dict(case.values)}
    row.update(dict.fromkeys(rmse_columns(observers)))
    error = ""
    cert: bool | None = None
    try:
        o = case.observed
        cert = certified(o.plant, o.loop.rate, o.observer.gain, o.observer.epsilon)
        res = run_lockstep(case.observed, case.emulated, transport)
        if res.completed and (res.held_over or res.late) and not case.emulated.emulator.faults:
            error = (f"STALLED: {res.held_over} samples held over, {res.late} TPDOs late: the worker stalled for "
                     f"more than {STALL_TOLERANCE:g} s, so the run is not the lockstep run (not scored)")
        elif res.completed:
            for n in observers:
                row[f"{n}_rmse_enc"] = res.rmse_enc[n]
                row[f"{n}_rmse_true"] = res.rmse_true[n]
        else:
            error = f"{res.reason.name}: {res.message}"
    except Exception as exc:  # anything a case raises is recorded in its row: the study goes on
        error = f"{type(exc).__name__}: {exc}"
    row.update(certified=cert, seconds=time.perf_counter() - t0, worker=worker_address(),
               error=" ".join(error.split()))  # one line in the CSV
    return row


def warm_up(case: Case) -> None:
    """Compile the numba kernels and import cvxpy on this worker (a few cycles of the case, one certificate), so
    that the first case's ``seconds`` is its own."""
    short = dataclasses.replace(case.observed, loop=dataclasses.replace(case.observed.loop, duration=0.02))
    run_lockstep(short, dataclasses.replace(short, plant=case.emulated.plant))
    certified(short.plant, short.loop.rate, short.observer.gain, short.observer.epsilon)
