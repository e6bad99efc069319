"""The configured gain's certificate at the start of ``hil run``, with the Lyapunov P found before kept on disk.

``hil run`` certifies ``observer.gain`` on the configured model before every run (``hil design --method
certify``; the result goes into the run log's ``observer`` metadata). The search for P is the costly part:
importing cvxpy and solving took 0.6 s of a run's 3 s start-up here. Checking a P is cheap and needs no solver:
the same float64 eigenvalue certificate (:func:`observer.lmi_structured.check_certificate`) that decides on
every solver's answer. So the P of each certified (model, gain, rate) is kept in a small JSON file, and a later
run checks it instead of solving again: the same P, the same float64 check, hence the same result to the last
bit. A P that does not pass (a damaged file, or one written by a different version of the vertex model) is
solved for again and replaced; nothing is ever taken from the file without that check.

The files live in ``$HIL_CACHE_DIR``, else ``$XDG_CACHE_HOME/elastic-joint-hil``, else
``~/.cache/elastic-joint-hil``, under ``certificates/``. A directory that cannot be read or written only costs
the solve.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from dataclasses import astuple
from pathlib import Path

import numpy as np

from observer.certificate import DesignResult
from observer.lmi_structured import check_certificate
from observer.params import PlantParams

FORMAT = 1  # of the files; part of the key, so a new layout never reads an old file


def cache_dir() -> Path:
    """Where the kept certificates go (see the module docstring)."""
    explicit = os.environ.get("HIL_CACHE_DIR")
    if explicit:
        return Path(explicit)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "elastic-joint-hil"


def entry_path(plant: PlantParams, gain: tuple[float, ...], rate: float, root: Path | None = None) -> Path:
    """The file of one (model, gain, rate): named by a hash of their exact float values (``repr``)."""
    key = json.dumps({"format": FORMAT, "plant": [repr(float(v)) for v in astuple(plant)],
                      "gain": [repr(float(g)) for g in gain], "rate": repr(float(rate))})
    name = hashlib.sha256(key.encode()).hexdigest()[:32]
    return (cache_dir() if root is None else root) / "certificates" / f"{name}.json"


def certify(plant: PlantParams, gain: tuple[float, ...], rate: float, root: Path | None = None) -> DesignResult:
    """``design(plant, DesignMethod.CERTIFY, gain=gain, rate=rate)``, from a kept P when one passes the check.

    Raises
    ------
    ObserverDesignError
        The gain is not certified (as :func:`observer.design.design`; a refusal is not kept).
    """
    path = entry_path(plant, gain, rate, root)
    kept = _read(path)
    if kept is not None:
        pt, solver, status = kept
        res = check_certificate(plant, np.asarray(gain, dtype=np.float64), pt, rate=rate, solver=solver,
                                status=status)
        if res is not None:
            return res
    from observer.design import DesignMethod, design  # cvxpy: only when there is a P to find

    res = design(plant, DesignMethod.CERTIFY, rate=rate, gain=gain)
    if res.scaled_P is not None:
        _write(path, res.scaled_P, res.solver, res.status)
    return res


def _read(path: Path) -> tuple[np.ndarray, str, str] | None:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        pt = np.array([[float(v) for v in row] for row in doc["scaled_P"]], dtype=np.float64)
        return pt, str(doc["solver"]), str(doc["status"])
    except (OSError, ValueError, KeyError, TypeError):  # absent or damaged: solve again
        return None


def _write(path: Path, pt: np.ndarray, solver: str, status: str) -> None:
    """Atomically (a temporary file renamed over it): a run started meanwhile reads the old file or the new one."""
    doc = {"format": FORMAT, "scaled_P": [[float(v) for v in row] for row in np.asarray(pt)], "solver": solver,
           "status": status}
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".", suffix=".tmp")
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(doc, fh)  # floats as repr: read back exactly
        os.replace(tmp, path)
        tmp = None
    except OSError:  # a read-only home, a full disk: the next run solves again
        pass
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
