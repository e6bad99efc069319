"""What every package has: ``--version`` from the package metadata, a licence named in pyproject.toml, a changelog
that starts at the current version."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from importlib.metadata import version
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_version_comes_from_the_metadata() -> None:
    want = version("elastic-joint-hil")
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert want == meta["version"]
    for module, prog in (("hil.cli", "hil"), ("sim_plant.cli", "sim-plant")):
        out = subprocess.run([sys.executable, "-m", module, "--version"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0 and out.stdout.strip() == f"{prog} {want}", out


def test_licence_and_changelog() -> None:
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert meta["license"] == "MIT" and (ROOT / "LICENSE").read_text(encoding="utf-8").startswith("MIT License")
    changelog = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    assert f"## [{meta['version']}]" in changelog


def test_help_and_version_import_no_command() -> None:
    """``hil --help`` and ``hil --version`` import none of what the commands run (numba, cvxpy, matplotlib …);
    ``hil run --help`` imports run's module only, and the top level lists every command with its help."""
    probe = ("import contextlib, io, sys\nimport hil.cli.main as m\nout = io.StringIO()\n"
             "with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):\n    m.main(sys.argv[1:])\n"
             "heavy = ('numpy', 'cvxpy', 'matplotlib', 'numba', 'can', 'dask', 'scipy', 'hil.cli.design', "
             "'hil.cli.study', 'hil.cli.replay')\nprint(sorted(k for k in heavy if k in sys.modules))\n"
             "print(out.getvalue())")
    from hil.cli.commands import COMMANDS

    for argv, loaded in ((["--help"], "[]"), (["--version"], "[]")):
        out = subprocess.run([sys.executable, "-c", probe, *argv], capture_output=True, text=True, timeout=60)
        first, _, rest = out.stdout.partition("\n")
        assert out.returncode == 0 and first == loaded, out
        if argv == ["--help"]:
            for name, (_module, help_text) in COMMANDS.items():
                assert name in rest and help_text in " ".join(rest.split()), name
    out = subprocess.run([sys.executable, "-c", probe, "run", "--help"], capture_output=True, text=True, timeout=60)
    first, _, rest = out.stdout.partition("\n")
    assert "'hil.cli.design'" not in first and "'hil.cli.study'" not in first and "--emulate" in rest, out
