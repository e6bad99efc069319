"""The layer rules of pyproject.toml's import-linter contracts hold (the same check `lint-imports` runs in CI)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_linter_contracts_are_kept() -> None:
    lint = Path(sys.executable).with_name("lint-imports")
    p = subprocess.run([str(lint), "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-2000:]
    assert "0 broken" in p.stdout and "6 kept" in p.stdout, p.stdout[-2000:]


def test_a_forbidden_import_breaks_a_contract(tmp_path: Path) -> None:
    """The contracts can fail: a copy of the tree in which drivers imports hil is refused, and so is one in which a
    second hil module (besides hil.study.inprocess, the one exception) imports the emulator."""
    import shutil

    for pkg in ("hil", "drivers", "observer", "sim_plant"):
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    for module, line in (("drivers/bus.py", "import hil.config"), ("hil/study/report.py", "import sim_plant.emulator")):
        path = tmp_path / module
        path.write_text(path.read_text(encoding="utf-8") + f"\n{line}  # noqa: E402,F401\n", encoding="utf-8")
    lint = Path(sys.executable).with_name("lint-imports")
    p = subprocess.run([str(lint), "--no-cache"], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                       env={"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"})
    assert p.returncode != 0
    assert "drivers never import hil or sim_plant BROKEN" in p.stdout, p.stdout[-2000:]
    assert "hil starts the emulator, never imports it BROKEN" in p.stdout, p.stdout[-2000:]
    assert "hil.study.report -> sim_plant.emulator" in p.stdout, p.stdout[-2000:]
