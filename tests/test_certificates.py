"""``hil run``'s kept certificates (``hil.run.certificates``): a kept P gives the solve's result to the last bit,
without cvxpy; nothing is taken from a file without the float64 check."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.config import load_config
from hil.run.certificates import certify, entry_path
from observer.design import DesignMethod, design
from observer.errors import ObserverDesignError

ROOT = Path(__file__).resolve().parent.parent
_CFG = load_config(ROOT / "configs" / "paper.yaml")
TABLE1, GAIN = _CFG.plant, _CFG.observer.gain  # Table 1 and Table 2's gain


def _same(a: object, b: object) -> None:
    assert a.gain == b.gain  # type: ignore[attr-defined]
    assert np.array_equal(a.P, b.P)  # type: ignore[attr-defined]
    assert a.certificate == b.certificate  # type: ignore[attr-defined]  # margin, λ_v, eig(P) bit for bit


@pytest.fixture(scope="module")
def solved() -> object:
    return design(TABLE1, DesignMethod.CERTIFY, gain=GAIN, rate=1000.0)


def test_a_kept_p_gives_the_solves_result(tmp_path: Path, solved: object) -> None:
    p = TABLE1
    first = certify(p, GAIN, 1000.0, tmp_path)
    path = entry_path(p, GAIN, 1000.0, tmp_path)
    assert path.is_file() and list(path.parent.iterdir()) == [path]  # no temporary file left
    _same(first, solved)
    again = certify(p, GAIN, 1000.0, tmp_path)
    _same(again, solved)
    assert again.certificate.certified and again.margin > 0


def test_a_kept_p_needs_no_solver(tmp_path: Path) -> None:
    """A second ``hil run`` start does not import cvxpy, and prints the margin the first one solved for."""
    code = ("import sys; from hil.config import load_config; from hil.run.certificates import certify; "
            "c = load_config('configs/paper.yaml'); r = certify(c.plant, c.observer.gain, 1000.0); "
            "print(repr(r.margin), 'cvxpy' in sys.modules)")
    env = {**os.environ, "HIL_CACHE_DIR": str(tmp_path)}
    runs = [subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                           check=True).stdout.split() for _ in range(2)]
    assert runs[0][1] == "True" and runs[1][1] == "False"
    assert runs[0][0] == runs[1][0]


@pytest.mark.parametrize("content", ["{not json", json.dumps({"scaled_P": [[1.0, 0.0], [0.0, 1.0]]}),
                                     json.dumps({"format": 1, "scaled_P": (-np.eye(4)).tolist(), "solver": "x",
                                                 "status": "optimal"})])
def test_a_damaged_or_wrong_p_is_solved_again(tmp_path: Path, solved: object, content: str) -> None:
    """Garbage, a P of the wrong shape, a P that proves nothing (−I): the solve's result, and the file mended."""
    p = TABLE1
    path = entry_path(p, GAIN, 1000.0, tmp_path)
    path.parent.mkdir(parents=True)
    path.write_text(content, encoding="utf-8")
    _same(certify(p, GAIN, 1000.0, tmp_path), solved)
    assert json.loads(path.read_text(encoding="utf-8"))["scaled_P"] == np.asarray(solved.scaled_P).tolist()  # type: ignore[attr-defined]


def test_an_unwritable_store_only_costs_the_solve(tmp_path: Path, solved: object) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("", encoding="utf-8")  # certificates/ cannot be made under a file
    _same(certify(TABLE1, GAIN, 1000.0, blocker), solved)


def test_the_key_is_the_exact_model_gain_and_rate(tmp_path: Path) -> None:
    p = TABLE1
    base = entry_path(p, GAIN, 1000.0, tmp_path)
    nudged = dataclasses.replace(p, k1=float(np.nextafter(p.k1, np.inf)))
    assert len({base, entry_path(nudged, GAIN, 1000.0, tmp_path), entry_path(p, GAIN, 1000.0 + 1e-9, tmp_path),
                entry_path(p, (*GAIN[:3], GAIN[3] * 1.001), 1000.0, tmp_path)}) == 4


def test_a_refused_gain_is_refused_and_not_kept(tmp_path: Path) -> None:
    with pytest.raises(ObserverDesignError, match="not certified"):
        certify(TABLE1, (-1.0, 0.0, 0.0, 0.0), 1000.0, tmp_path)
    assert not (tmp_path / "certificates").exists() or not any((tmp_path / "certificates").iterdir())
