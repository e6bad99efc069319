"""Configuration loader: the shipped configs load in SI; every bad input is one ConfigError naming file and key."""

from __future__ import annotations

import contextlib
import math
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.config import AccelFilter, CpuPin, TrajectoryKind, WaitStrategy, load_config, parse_config
from observer.errors import ConfigError

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def paper_doc() -> dict:
    return yaml.safe_load((CONFIGS / "paper.yaml").read_text())


def test_paper_config_in_si() -> None:
    c = load_config(CONFIGS / "paper.yaml")
    assert c.plant.D == 600.0 and c.plant.k1 == 1.5e6 and c.plant.k2 == 9.85e11
    assert c.plant.theta_B == pytest.approx(2 / 60 * math.pi / 180, rel=1e-15)  # 2 arcmin
    assert c.plant.theta_B == pytest.approx(5.8178e-4, rel=1e-4)
    assert c.plant.J_l == c.plant.J_m == 0.001027
    assert c.observer.gain == (324.77, 302.86, 160.21, 667.88)
    assert c.observer.epsilon == 1e-6
    assert c.observer.acceleration is AccelFilter.SECOND_DIFFERENCE
    assert c.encoder.resolution == 1 << 23
    assert c.loop.rate == 1000.0 and c.loop.tpdo_deadline == pytest.approx(5e-4)
    assert c.loop.wait is WaitStrategy.SPIN
    assert c.controller.trajectory.kind is TrajectoryKind.SINE
    assert c.controller.trajectory.amplitudes == (1.0,) and c.controller.trajectory.frequencies == (0.5,)
    assert c.controller.ki == 50.0 and c.controller.kd == 0.5
    assert c.drives.heartbeat == pytest.approx(0.1) and c.drives.watchdog_cycles == 5
    assert c.bus.interface == "udp_multicast" and c.bus.bitrate == 1e6


@pytest.mark.parametrize("name", ["paper.yaml", "soft_shaft.yaml", "rig.yaml"])
def test_shipped_configs_load(name: str) -> None:
    c = load_config(CONFIGS / name)
    assert c.source.endswith(name)


def set_key(doc: dict, dotted: str, value: object) -> dict:
    parts = dotted.split(".")
    node = doc
    for p in parts[:-1]:
        node = node[p]
    if value is DELETE:
        del node[parts[-1]]
    else:
        node[parts[-1]] = value
    return doc


DELETE = object()

BAD = [
    ("plant.J_m", "-0.001 kg*m^2", "plant.J_m", "must be > 0"),
    ("plant.J_l", "0 kg*m^2", "plant.J_l", "must be > 0"),
    ("plant.k1", "-5 N*m/rad", "plant.k1", "must be > 0"),
    ("plant.mu_k", 1.0, "plant.mu_k", "(0, 1)"),
    ("plant.mu_k", 0.0, "plant.mu_k", "(0, 1)"),
    ("plant.theta_B", "2 furlongs", "plant.theta_B", "unknown unit 'furlongs'"),
    ("plant.theta_B", "2 N*m", "plant.theta_B", "expected a angle"),
    ("plant.theta_B", 2, "plant.theta_B", "with a unit"),
    ("plant.D", DELETE, "plant.D", "missing key"),
    ("plant.Jm", "1 kg*m^2", "plant.Jm", "did you mean 'J_m'"),
    ("encoder.resolution", 0, "encoder.resolution", "must be in"),
    ("observer.gain", [1, 2, 3], "observer.gain", "expected 4 entries"),
    ("observer.gain", ["1 1/s", "x 1/s^2", "1 1/s", "1 1/s^2"], "observer.gain[1]", "not a number"),
    ("observer.run", ["proposed", "magic"], "observer.run", "unknown observer 'magic'"),
    ("loop.wait", "nap", "loop.wait", "unknown value 'nap'"),
    ("loop.tpdo_deadline", "2 ms", "loop.tpdo_deadline", "inside the loop period"),
    ("drives.motor.node_id", 128, "drives.motor.node_id", "[1, 127]"),
    ("drives.load.node_id", 1, "drives.load.node_id", "duplicates"),
    ("bus.interface", "pcan", "bus.interface", "unsupported interface"),
    ("controller.trajectory.kind", "spiral", "controller.trajectory.kind", "unknown value"),
    ("drives.pdo_setup", "maybe", "drives.pdo_setup", "unknown value 'maybe' (one of: configure, verify)"),
    ("drives.pdo", {"tpdo": {"number": 5}}, "drives.pdo.tpdo.number", "must be in [1, 4]"),
    ("drives.pdo", {"tpdo": {"objects": ["statusword", "position_actual"]}}, "drives.pdo.tpdo.objects",
     "must include torque_actual"),
    ("drives.pdo", {"rpdo": {"objects": ["controlword"]}}, "drives.pdo.rpdo.objects",
     "must be controlword and target_torque (in either order)"),
    ("drives.pdo", {"tpdo": {"objects": ["statusword", "position_actual", "torque_actual", "velocity_actual"]}},
     "drives.pdo.tpdo.objects", "12 bytes do not fit a CAN frame"),
    ("drives.pdo", {"tpdo": {"objects": ["statusword", "speed"]}}, "drives.pdo.tpdo.objects", "unknown object 'speed'"),
    ("drives.pdo", {"tpdo": {"objects": ["statusword", "statusword"]}}, "drives.pdo.tpdo.objects", "twice"),
    ("drives.pdo", {"rpdo": {"numbr": 2}}, "drives.pdo.rpdo.numbr", "unknown key"),
    ("drives.pdo", {"tdpo": {}}, "drives.pdo.tdpo", "unknown key (did you mean 'tpdo'?)"),
    ("emulator.drive_profile", "vendor_x", "emulator.drive_profile", "(one of: project, cia402_default)"),
]


@pytest.mark.parametrize(("key", "value", "named", "why"), BAD)
def test_bad_values_are_one_line_errors(key: str, value: object, named: str, why: str) -> None:
    doc = paper_doc()
    if key == "plant.Jm":
        doc["plant"]["Jm"] = value
    else:
        set_key(doc, key, value)
    with pytest.raises(ConfigError) as info:
        parse_config(doc, "x.yaml")
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"x.yaml: {named}: "), msg
    assert why in msg, msg


def test_not_yaml_and_not_mapping(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant: [1, 2\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: not valid YAML at line"):
        load_config(bad)
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: <top>: expected a mapping"):
        load_config(bad)
    with pytest.raises(ConfigError, match=r"missing\.yaml: cannot read"):
        load_config(tmp_path / "missing.yaml")


def test_frozen() -> None:
    c = load_config(CONFIGS / "paper.yaml")
    with pytest.raises(AttributeError):
        c.plant.D = 1.0  # type: ignore[misc]


yaml_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=20,
)


@settings(max_examples=200, deadline=None)
@given(doc=yaml_values)
def test_random_documents_never_escape_config_error(doc: object) -> None:
    with contextlib.suppress(ConfigError):
        parse_config(doc, "r.yaml")


@settings(max_examples=200, deadline=None)
@given(section=st.sampled_from(["plant", "loop", "drives", "observer", "encoder"]), key=st.text(min_size=1, max_size=6),
       value=yaml_values)
def test_random_mutations_of_paper_config(section: str, key: str, value: object) -> None:
    doc = paper_doc()
    doc[section][key] = value
    try:
        c = parse_config(doc, "m.yaml")
    except ConfigError as exc:
        assert "\n" not in str(exc)
    else:
        assert c.plant.J_m > 0


@pytest.mark.parametrize(("value", "pin", "cpu"), [("auto", CpuPin.AUTO, 0), ("none", CpuPin.NONE, 0), (1, CpuPin.CPU, 1)])
def test_loop_cpu(value: object, pin: CpuPin, cpu: int) -> None:
    doc = yaml.safe_load(PAPER.read_text())
    doc["loop"]["cpu"] = value
    c = parse_config(doc, "x.yaml")
    assert (c.loop.pin, c.loop.cpu) == (pin, cpu)


@pytest.mark.parametrize("value", [-1, "fast", 1.5, True])
def test_loop_cpu_rejects(value: object) -> None:
    doc = yaml.safe_load(PAPER.read_text())
    doc["loop"]["cpu"] = value
    with pytest.raises(ConfigError, match=r"^x.yaml: loop.cpu: expected auto, none or a CPU number"):
        parse_config(doc, "x.yaml")


PAPER = CONFIGS / "paper.yaml"
PIN = """
import json, os, sys
from hil.config import load_config, with_overrides
from hil.timing import pin_loop
from observer.errors import ConfigError
import dataclasses
cfg = load_config(sys.argv[1])
cpu = sys.argv[2]
loop = cfg.loop if cpu == "auto" else dataclasses.replace(cfg.loop, pin=type(cfg.loop.pin).CPU, cpu=int(cpu))
try:
    helpers = pin_loop(loop)
except ConfigError as exc:
    print(json.dumps({"error": str(exc)})); sys.exit(0)
print(json.dumps({"mine": sorted(os.sched_getaffinity(0)), "helpers": sorted(helpers) if helpers else None}))
"""


def test_pin_loop_takes_one_cpu_and_leaves_the_others_to_the_helpers() -> None:
    import json
    import os
    import subprocess
    import sys

    allowed = sorted(os.sched_getaffinity(0))
    out = json.loads(subprocess.run([sys.executable, "-c", PIN, str(PAPER), "auto"], capture_output=True, text=True,
                                    check=True, cwd=PAPER.parent.parent).stdout)
    if len(allowed) >= 2:
        assert out == {"mine": [allowed[-1]], "helpers": allowed[:-1]}
    else:
        assert out == {"mine": allowed, "helpers": None}
    bad = json.loads(subprocess.run([sys.executable, "-c", PIN, str(PAPER), "4096"], capture_output=True, text=True,
                                    check=True, cwd=PAPER.parent.parent).stdout)
    assert bad["error"].startswith("loop.cpu: CPU 4096 is not available to this process")


def test_the_typed_domain_of_the_config() -> None:
    """Observers, bus interface and fault specs come out of the loader as enums and FaultSpec records."""
    from drivers.settings import BusInterface
    from hil.config.faults import FaultKind, FaultSpec
    from observer.discrete import ObserverKind

    doc = paper_doc()
    doc["emulator"]["faults"] = ["drop_tpdo:node=1,at=2.0,count=5"]
    c = parse_config(doc, "t.yaml")
    assert c.observer.run == tuple(ObserverKind(n) for n in doc["observer"]["run"])
    assert all(type(k) is ObserverKind for k in c.observer.run)
    assert c.bus.interface is BusInterface.UDP_MULTICAST
    assert c.emulator.faults == (FaultSpec(FaultKind.DROP_TPDO, 1, 2.0, 5, text="drop_tpdo:node=1,at=2.0,count=5"),)
    doc["emulator"]["faults"] = ["drop_tpdo:node=1", "warp:node=1"]
    with pytest.raises(ConfigError, match=r"t\.yaml: emulator\.faults\[1\]: fault 'warp:node=1': unknown kind"):
        parse_config(doc, "t.yaml")
    doc["emulator"]["faults"] = []
    doc["bus"]["interface"] = "pcan"
    with pytest.raises(ConfigError, match=r"bus\.interface: unsupported interface 'pcan' \(virtual, udp_multicast"):
        parse_config(doc, "t.yaml")


def test_pdo_keys_parse_into_the_cyclic_layout() -> None:
    """A TPDO3 with torque first and the velocity too, an RPDO2 with the torque first: the layouts follow."""
    from drivers.pdo import cyclic_layout
    from drivers.settings import PdoSetup

    doc = paper_doc()
    doc["drives"]["pdo_setup"] = "verify"
    doc["drives"]["pdo"] = {"rpdo": {"number": 2, "objects": ["target_torque", "controlword"]},
                            "tpdo": {"number": 3, "objects": ["torque_actual", "statusword", "position_actual"]}}
    cfg = parse_config(doc, "x.yaml")
    assert cfg.drives.pdo.setup is PdoSetup.VERIFY
    layout = cyclic_layout(cfg.drives.pdo, 2)
    assert (layout.tpdo_cob, layout.rpdo_cob, layout.tpdo_size) == (0x382, 0x302, 8)
    assert layout.unpack(bytes.fromhex("f4 01 37 02 fe ff ff ff")) == (0x0237, -2, 500)
    assert layout.pack_rpdo(0x000F, -500) == bytes.fromhex("0c fe 0f 00")
    default = parse_config(paper_doc(), "x.yaml").drives.pdo
    assert cyclic_layout(default, 1).pack_rpdo(0x000F, 500) == bytes.fromhex("0f 00 f4 01")


@pytest.mark.parametrize(("reply", "latency", "why"), [
    ("0 us", "0 us", "must be > 0"),
    ("500 us", "0 us", "must lie after drives.sample_latency .* and inside loop.tpdo_deadline \\(500 us\\)"),
    ("250 us", "300 us", "must lie after drives.sample_latency \\(300 us"),
    ("1 m", "0 us", "expected a time"),
])
def test_emulator_reply_time_rejects(reply: str, latency: str, why: str) -> None:
    """An emulated drive answers after it has sampled and inside the master's window: one line naming the key."""
    doc = yaml.safe_load(PAPER.read_text())
    doc["emulator"]["reply_time"] = reply
    doc["drives"]["sample_latency"] = latency
    with pytest.raises(ConfigError, match=f"^x.yaml: emulator.reply_time: .*{why}") as err:
        parse_config(doc, "x.yaml")
    assert "\n" not in str(err.value)


def test_emulator_reply_time_default_and_value() -> None:
    doc = yaml.safe_load(PAPER.read_text())
    assert parse_config(doc, "x.yaml").emulator.reply_time == 250e-6
    doc["emulator"]["reply_time"] = "0.4 ms"
    assert parse_config(doc, "x.yaml").emulator.reply_time == pytest.approx(400e-6)
    del doc["emulator"]["reply_time"]
    assert parse_config(doc, "x.yaml").emulator.reply_time == 250e-6


def test_a_load_torque_trapezoid_ramps_in_torque_units() -> None:
    """A trapezoid of torque ramps in N*m/s and N*m/s^2 (one of angle in rad/s, rad/s^2); the other is refused."""
    doc = paper_doc()
    doc["controller"]["load_torque"] = {"kind": "trapezoid", "distance": "1 N*m", "v_max": "2 N*m/s",
                                        "a_max": "10 N*m/s^2", "dwell": "0.5 s"}
    t = parse_config(doc, "x.yaml").controller.load_torque
    assert (t.kind, t.distance, t.v_max, t.a_max, t.dwell) == (TrajectoryKind.TRAPEZOID, 1.0, 2.0, 10.0, 0.5)
    doc["controller"]["load_torque"]["v_max"] = "2 rad/s"
    with pytest.raises(ConfigError, match=r"^x.yaml: controller.load_torque.v_max: unit of '2 rad/s' is a speed, "
                                          r"expected a torque_rate$"):
        parse_config(doc, "x.yaml")
