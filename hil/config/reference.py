"""The configuration reference, generated from the loader itself: every key it reads, with its unit's dimension,
its default and the bounds it checks (the docs site's page, ``docs/reference/config.md``).

The keys are not listed by hand: the shipped configurations are parsed with a trace
(:class:`hil.config.section.KeyRead` for every read), so the page cannot drift from the loader. A key's
description is the comment written beside it in the first shipped configuration that has one.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from pathlib import Path

from drivers.units import SI_UNITS
from hil.config.faults import BUS_KINDS, KEYS, FaultKind
from hil.config.loader import parse_config, read_yaml
from hil.config.section import KeyRead, ValueKind

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
# the run configurations (the study specs are another format)
SHIPPED = ("paper.yaml", "rig.yaml", "accelerometer.yaml", "soft_shaft.yaml", "accelerometer_soft.yaml")
# the descriptions: the comments of the reference configurations (the others comment on their own tuning)
DESCRIBED = ("paper.yaml", "rig.yaml", "accelerometer.yaml")


# What a key does, where the configurations' comments do not say it (a key here that the loader does not
# read fails tests/test_docs.py)
NOTES: dict[str, str] = {
    'drives.pdo_setup': (
        '`configure`: bring-up writes `drives.pdo` by SDO and disables every other PDO; `verify`: only '
        'checks it (a fixed mapping)'
    ),
    'drives.pdo.rpdo.number': (
        'which RPDO (1–4) carries the command; its COB-ID 0x200/0x300/0x400/0x500 + node'
    ),
    'drives.pdo.rpdo.objects': (
        'exactly these two, in either order (u16, i16 ‰ of the rated torque)'
    ),
    'drives.pdo.tpdo.number': (
        'which TPDO (1–4) carries the feedback; COB-ID 0x180/0x280/0x380/0x480 + node'
    ),
    'drives.pdo.tpdo.objects': (
        'at least these (u16, i32 counts, i16 ‰), in any order, at most 8 bytes; may add '
        '`velocity_actual` (i32), `modes_display` (i8), `max_torque` (u16) … (ignored by the loop, costs '
        'bus time)'
    ),
    'emulator.mode': (
        "the emulator's clock only (`hil run --emulate`, `sim-plant`): `lockstep` waits for each SYNC, "
        "`wall_clock` keeps the bus's time. Without `--emulate`, `hil run` runs on the clock whatever it "
        'says, unless both drives are a `sim-plant` that reports lockstep (object 0x2F00, asked only of a '
        "node with the emulator's identity); `--lockstep` against any other far end is refused (exit 2)"
    ),
    'safety.tx_full_cycles': (
        'cycles in a row whose SYNC or RPDO a full transmit queue (`ENOBUFS`, retried within the cycle) '
        'kept back before the safe stop `TX_QUEUE_FULL`'
    ),
    'emulator.drive_profile': (
        '`project`: the emulated drives as the master expects them; `cia402_default`: factory defaults '
        'and the quirks above'
    ),
    'emulator.plant': (
        "a partial `plant:` section (units as there): the emulated rig's own values; the observers keep "
        '`plant:` (the summary and the MCAP metadata name the keys that differ)'
    ),
    'emulator.torque_noise': (
        "standard deviation of a white disturbance on each enabled drive's applied torque, drawn per "
        'period (seeded by `emulator.seed`)'
    ),
    'identify.window': (
        'how far either way the motor may move from where an experiment starts (beyond: safe stop '
        '`ENVELOPE`)'
    ),
    'identify.torque_limit': (
        "the experiments' torque limit (a demand that reaches it: safe stop `ENVELOPE`); its default is "
        "`controller.torque_limit` (the default column shows paper.yaml's)"
    ),
    'identify.friction': (
        "the friction map's plateaus and their PD loop"
    ),
    'identify.frf': (
        'the multisine (RMS `amplitude`, period 1/`resolution`), the legs it rides on, their loop'
    ),
    'identify.validation': (
        'the record no fit reads'
    ),
    'identify.fit': (
        "the grey-box fit's segments, least-squares starts, and the widest relative 95 % interval a "
        'written parameter may have'
    ),
}

_LINE = re.compile(r"^(?P<indent> *)(?P<key>[A-Za-z_][A-Za-z0-9_]*):(?P<rest>[^#]*)(#\s?(?P<comment>.*))?$")


# One of each reference shape beyond the shipped configurations' sines, so that the trace reads every kind's keys
# (they are parsed like any config: an example the loader refused would fail the docs build).
EXAMPLE_SHAPES: dict[str, dict[str, object]] = {
    "multisine": {"kind": "multisine", "amplitudes": ["0.5 {u}", "0.2 {u}"], "frequencies": ["0.5 Hz", "2 Hz"]},
    "steps": {"kind": "steps", "levels": ["0 {u}", "0.5 {u}"], "dwell": "1 s", "transition": "100 ms"},
    "trapezoid": {"kind": "trapezoid", "distance": "1 {u}", "v_max": "2 {u}/s", "a_max": "10 {u}/s^2",
                  "dwell": "500 ms"},
}


def _shaped(shape: dict[str, object], unit: str) -> dict[str, object]:
    def fill(v: object) -> object:
        return [fill(x) for x in v] if isinstance(v, list) else v.format(u=unit) if isinstance(v, str) else v
    return {k: fill(v) for k, v in shape.items()}


def traced(paths: Iterable[Path]) -> dict[str, KeyRead]:
    """Every key the loader reads when it parses ``paths``, and the first of them with each of
    :data:`EXAMPLE_SHAPES` as trajectory and load torque (the union; the first read of a key wins)."""
    out: dict[str, KeyRead] = {}
    docs: list[tuple[str, object]] = []
    for path in paths:
        data = read_yaml(path)
        docs.append((str(path), data))
        if len(docs) == 1 and isinstance(data, dict):
            for name, shape in EXAMPLE_SHAPES.items():
                ctl = {**data["controller"], "trajectory": _shaped(shape, "rad"),
                       "load_torque": _shaped(shape, "N*m")}
                docs.append((f"{path} with a {name} trajectory", {**data, "controller": ctl}))
    for source, data in docs:
        trace: dict[str, KeyRead] = {}
        parse_config(data, source, trace)
        for key, read in trace.items():
            out.setdefault(key, read)
    return out


def comments(paths: Iterable[Path]) -> dict[str, str]:
    """The comment beside each key of block-style YAML, by dotted key (the first file that has one wins)."""
    out: dict[str, str] = {}
    for path in paths:
        stack: list[tuple[int, str]] = []
        for line in path.read_text(encoding="utf-8").splitlines():
            m = _LINE.match(line)
            if m is None:
                continue
            indent = len(m["indent"])
            while stack and stack[-1][0] >= indent:
                stack.pop()
            stack.append((indent, m["key"]))
            if m["comment"]:
                out.setdefault(".".join(k for _, k in stack), m["comment"].strip())
    return out


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _default(read: KeyRead) -> str:
    if read.default is None:
        return "required" if read.kind is not ValueKind.MAPPING else "required section"
    if read.kind is ValueKind.MAPPING:
        return "optional section"
    return f"`{read.default}`" if read.default != [] else "`[]`"


def render(reads: Mapping[str, KeyRead], notes: Mapping[str, str]) -> str:
    """Markdown: one table per top-level section, a row per key (key, kind, unit, default, bounds, description)."""
    sections: dict[str, list[KeyRead]] = {}
    for key in sorted(reads, key=lambda k: (k.split(".")[0] != "plant", k)):
        sections.setdefault(key.split(".")[0], []).append(reads[key])
    out: list[str] = []
    for top, rows in sections.items():
        out += [f"## `{top}`", "", "| key | kind | unit (SI) | default | bounds | what it is |", "|---|---|---|---|---|---|"]
        for r in rows:
            if r.key == top:
                continue
            unit = f"{r.dim} [{SI_UNITS.get(r.dim, '?')}]" if r.dim is not None else ""
            out.append(f"| `{r.key}` | {r.kind.value} | {_cell(unit)} | {_cell(_default(r))} | {_cell(r.bounds)} | "
                       f"{_cell(notes.get(r.key, ''))} |")
        out.append("")
    return "\n".join(out)


def fault_table() -> str:
    """Markdown: every fault kind of ``emulator.faults`` / ``--fault`` with the keys its parser accepts."""
    out = ["| kind | keys | whose |", "|---|---|---|"]
    for kind in FaultKind:
        keys = sorted(KEYS[kind] | ({"at"} if kind in BUS_KINDS else {"node", "at"}))
        out.append(f"| `{kind.name.lower()}` | {', '.join(f'`{k}`' for k in keys)} | "
                   f"{'the bus' if kind in BUS_KINDS else 'a drive'} |")
    return "\n".join(out) + "\n"


def reference_page(configs: Path = CONFIGS) -> str:
    """The page's generated part, from the shipped configurations."""
    return render(traced(configs / n for n in SHIPPED), {**comments(configs / n for n in DESCRIBED), **NOTES})
