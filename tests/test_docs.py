"""The docs cannot drift from the code: the configuration reference holds every key of the config dataclasses, the
generated parts have their generators, and the README stays the short front door it is meant to be.

The site itself is built by ``mkdocs build --strict`` in CI (``.ci/run``): a broken link or reference fails there.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import re
import typing
from pathlib import Path
from types import ModuleType

import yaml

from hil.config import Config
from hil.config.reference import CONFIGS, NOTES, SHIPPED, reference_page, traced
from hil.run.loop import StopReason

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

# Dataclass fields that no key of their own sets, and the key of the page they come from (None: not a key of the
# file: its path, or --plant FILE).
DERIVED: dict[str, str | None] = {
    "source": None,
    "plant_file": None,
    "loop.pin": "loop.cpu",
    "log.split_time": "log.split",
    "log.split_size": "log.split",
    "drives.pdo.setup": "drives.pdo_setup",
    "emulator.faults": "emulator.faults",  # a list of specs: the page's fault table
    "drives.pdo.rpdo.objects": "drives.pdo.rpdo.objects",  # object names
    "drives.pdo.tpdo.objects": "drives.pdo.tpdo.objects",
}


def _hooks() -> ModuleType:
    spec = importlib.util.spec_from_file_location("docs_hooks", DOCS / "hooks.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _fields(cls: type, path: tuple[str, ...] = ()) -> list[str]:
    """Dotted paths of every leaf field under ``cls`` (a field whose type is a dataclass is walked into)."""
    out: list[str] = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = (*path, f.name)
        inner = [a for a in (typing.get_args(hints[f.name]) or (hints[f.name],)) if dataclasses.is_dataclass(a)]
        if ".".join(key) in DERIVED or not inner:
            out.append(".".join(key))
        else:
            for a in inner:
                out += _fields(a, key)
    return out


def test_every_config_field_is_in_the_reference() -> None:
    page = reference_page()
    keys = set(re.findall(r"^\| `([^`]+)` \|", page, flags=re.MULTILINE))
    plant_keys = {f"plant.{k}" for k in ("J_m", "J_l", "D", "k1", "k2", "theta_B", "f_v", "f_c", "mu_k", "alpha",
                                         "beta", "mgl")}
    fields = _fields(Config)
    assert len(fields) > 100  # the walk reached the nested sections
    missing = []
    for field in fields:
        if field in DERIVED:
            continue
        # a field is named as its key, or (plant, gains) sits under a section the page lists key by key
        if field not in keys and not any(k.startswith(field + ".") for k in keys):
            missing.append(field)
    assert missing == [], missing
    assert plant_keys <= keys
    for field, key in DERIVED.items():  # the keys the derived fields come from are on the page
        assert key is None or key in keys, (field, key)


def test_the_reference_reads_the_loader_not_a_list() -> None:
    # a default, a bound and a dimension as the loader applies them
    page = reference_page()
    assert "| `safety.tx_full_cycles` | integer |  | `3` | [1, 1000] |" in page
    assert "| `loop.tpdo_deadline` | quantity | time [s] | required | > 0 |" in page
    assert "one of: lockstep, wall_clock" in page
    reads = traced(CONFIGS / n for n in SHIPPED)
    assert set(NOTES) <= set(reads), set(NOTES) - set(reads)  # a note on a key the loader no longer reads


def test_every_shipped_key_is_on_the_page() -> None:
    """The other way round: each key written in a shipped configuration is a row of the reference."""
    page = reference_page()

    def walk(node: object, path: str) -> list[str]:
        if not isinstance(node, dict):
            return [path]
        return [path] + [k for key, v in node.items() for k in walk(v, f"{path}.{key}" if path else str(key))]

    for name in SHIPPED:
        data = yaml.safe_load((CONFIGS / name).read_text(encoding="utf-8"))
        for key in walk(data, ""):
            if key:
                assert (f"| `{key}` |" if "." in key else f"## `{key}`") in page, (name, key)


def test_generated_parts_have_their_generators() -> None:
    hooks = _hooks()
    used = set()
    for page in DOCS.rglob("*.md"):
        for name in re.findall(r"<!-- generated: ([a-z-]+) -->", page.read_text(encoding="utf-8")):
            assert name in hooks.GENERATORS, (page, name)
            used.add(name)
    assert used == set(hooks.GENERATORS)
    cli = hooks.cli_reference()
    for command in ("run", "replay", "design", "doctor", "identify", "export", "study"):
        assert f"## `hil {command}`" in cli
    assert "## `sim-plant`" in cli and "--fault" in cli
    codes = hooks.exit_codes()
    for reason in StopReason:
        assert f"| `{reason.name}` |" in codes
    assert "| `TX_QUEUE_FULL` | 1 |" in codes and "| `SIGTERM` | 143 |" in codes


def test_nav_pages_exist() -> None:
    nav = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))["nav"]

    def pages(node: object) -> list[str]:
        if isinstance(node, str):
            return [node]
        if isinstance(node, list):
            return [p for x in node for p in pages(x)]
        assert isinstance(node, dict)
        return [p for v in node.values() for p in pages(v)]

    listed = pages(nav)
    assert all((DOCS / p).is_file() for p in listed), [p for p in listed if not (DOCS / p).is_file()]
    assert sorted(listed) == sorted(str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md"))  # none left out


def test_the_readme_is_a_front_door() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    lines = text.splitlines()
    assert len(lines) <= 200
    commands = [line for line in lines[:8] if line.startswith("python3 -m venv")]
    assert commands == [
        "python3 -m venv .venv && .venv/bin/pip install -q -e '.[test]' && .venv/bin/hil run --config "
        "configs/paper.yaml --emulate --duration 10",
        "python3 -m venv .venv && .venv/bin/pip install -q -e '.[test]' && .venv/bin/python -m pytest -q",
    ]
    assert not re.search(r"\bissue \d+|\bbatch(es)? \d+|A/B round", text, flags=re.IGNORECASE)
    for target in re.findall(r"\]\(([^)#]+)[^)]*\)", text):  # every link of the README resolves in the repository
        assert (ROOT / target).exists(), target
    workflow = text.index("## On a real rig")
    for command in ("hil doctor", "hil identify", "hil design", "hil run", "hil replay", "hil study"):
        assert text.index(command, workflow) > workflow
    # the rig workflow by the second screen (~50 lines)
    assert lines.index("## On a real rig") < 50
