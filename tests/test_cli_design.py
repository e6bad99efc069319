"""``hil design``: text and JSON output, exit codes 0/1/2, one-line errors, and the README's main job."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.cli.design import parse_gain
from hil.cli.main import main
from observer.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
PAPER = str(ROOT / "configs" / "paper.yaml")
SOFT = str(ROOT / "configs" / "soft_shaft.yaml")


def test_readme_main_job_exits_0() -> None:
    """The README's first command, run as a separate process exactly as documented."""
    out = subprocess.run([sys.executable, "-m", "hil.cli", "design", "--config", "configs/paper.yaml", "--method",
                          "certify"], cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0, out.stderr
    assert "certified   yes" in out.stdout and "324.77" in out.stdout and "eig(A-LC)" in out.stdout
    assert "-0.935" in out.stdout  # slowest error mode of Table 2's L


def test_certify_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "--config", PAPER, "--method", "certify", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["method"] == "certify" and obj["certified"] is True and obj["margin"] > 0
    assert obj["gain"] == [324.77, 302.86, 160.21, 667.88]
    # A − LC of (6) with C = [0 0 1 0], written out here from Table 1 (k1, D, J_m) and Table 2's L
    k1, d, jm = 1.5e6, 600.0, 0.001027
    l1, l2, l3, l4 = obj["gain"]
    a_lc = np.array([[0, 1, -l1, 0], [0, 0, -l2, 0], [0, 0, -l3, 1], [k1 / jm, d / jm, -k1 / jm - l4, -d / jm]])
    want = sorted(np.linalg.eigvals(a_lc), key=lambda z: z.real)
    got = sorted((complex(re, im) for re, im in obj["eigenvalues"]), key=lambda z: z.real)
    np.testing.assert_allclose(np.array(got), np.array(want), rtol=1e-9)
    assert [round(z.real, 3) for z in got] == [-581715.823, -2318.61, -350.743, -0.935]


def test_structured_json_soft_shaft(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "--config", SOFT, "--method", "structured", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["certified"] is True and obj["margin"] > 0 and len(obj["gain"]) == 4
    assert all(re < 0 for re, _ in obj["eigenvalues"])
    assert len(obj["vertex_eigenvalues"]) == 4


def test_certify_explicit_gain_rejected_exit_1(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "--config", PAPER, "--method", "certify", "--gain", "324.77,-302.86,160.21,667.88"]) == 1
    err = capsys.readouterr().err.strip()
    assert "not certified" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("method", ["paper", "hinf"])
def test_paper_hinf_infeasible_exit_1(method: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "--config", PAPER, "--method", method]) == 1
    err = capsys.readouterr().err.strip()
    assert "infeasible" in err and "1.948e+09" in err and len(err.splitlines()) == 1


def test_paper_infeasible_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "--config", PAPER, "--method", "paper", "--json"]) == 1
    obj = json.loads(capsys.readouterr().out)
    assert obj["method"] == "paper" and obj["certified"] is False and "infeasible" in obj["reason"]


@pytest.mark.parametrize(("argv", "needle"), [
    (["--method", "certify", "--gain", "1,2,3"], "expected 4"),
    (["--method", "certify", "--gain", "1,2,x,4"], "'x' is not a number"),
    (["--method", "certify", "--gain", "1,2,inf,4"], "not finite"),
    (["--method", "structured", "--gain", "1,2,3,4"], "only used with --method certify"),
])
def test_bad_input_exit_2(argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "--config", PAPER, *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


def test_unknown_method_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["design", "--config", PAPER, "--method", "bogus"])
    assert info.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_missing_config_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["design", "--config", str(tmp_path / "none.yaml"), "--method", "certify"]) == 2
    err = capsys.readouterr().err.strip()
    assert "none.yaml" in err and len(err.splitlines()) == 1


def test_parse_gain() -> None:
    assert parse_gain(" 1, 2.5e3 ,-3,4") == (1.0, 2500.0, -3.0, 4.0)
    with pytest.raises(ConfigError, match="--gain"):
        parse_gain("1,,3,4")
