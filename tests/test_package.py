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
