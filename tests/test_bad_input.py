"""Bad input through the command line: one line naming the key, file or value, exit code 2, no traceback,
nothing left behind. Plus the security properties: YAML safe_load only, no listening socket, multicast TTL 0 and
a port of its own per run. (The loader's own cases and a hypothesis test over random YAML are in test_config.py.)
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from drivers.bus import open_bus
from hil.cli.main import main
from hil.config import load_config
from hil.run.emulate import free_udp_port

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"


def cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    """``hil ARGV`` in this process: (exit code, stderr). argparse errors exit through SystemExit."""
    try:
        code = main(list(argv))
    except SystemExit as exc:
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    return code, err


def edited(tmp: Path, change: str, old: str | None = None, new: str = "") -> Path:
    text = PAPER.read_text(encoding="utf-8")
    if old is not None:
        assert old in text, old
        text = text.replace(old, new, 1)
    else:
        text = change
    p = tmp / "bad.yaml"
    p.write_text(text, encoding="utf-8")
    return p


def run_bad(capsys: pytest.CaptureFixture[str], tmp: Path, config: Path, *extra: str) -> str:
    log = tmp / "out.mcap"
    code, err = cli(capsys, "run", "--config", str(config), "--emulate", "--lockstep", "--duration", "0.1",
                    "--log", str(log), *extra)
    assert code == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert not log.exists() and not (tmp / "out.truth.mcap").exists()  # nothing half-written
    return lines[0]


CONFIG_CASES = [
    ("not yaml", None, "plant: [1, 2\n  - :", ["bad.yaml"]),
    ("not a mapping", None, "- a\n- b\n", ["bad.yaml", "mapping"]),
    ("unknown key", "  J_m: 0.001027 kg*m^2", "  J_mm: 0.001027 kg*m^2", ["J_mm", "did you mean 'J_m'"]),
    ("missing key", "  D: 600 N*m*s/rad\n", "", ["plant", "D"]),
    ("wrong type", "  rate: 1000 Hz", "  rate: fast", ["loop.rate"]),
    ("missing unit", "  J_m: 0.001027 kg*m^2", "  J_m: 0.001027", ["plant.J_m"]),
    ("wrong unit", "  J_m: 0.001027 kg*m^2", "  J_m: 0.001027 N*m", ["plant.J_m"]),
    ("negative inertia", "  J_m: 0.001027 kg*m^2", "  J_m: -0.001027 kg*m^2", ["plant.J_m"]),
    ("mu_k outside (0, 1)", "  mu_k: 0.5", "  mu_k: 1.5", ["mu_k"]),
    ("zero resolution", "  resolution: 8388608 counts/rev", "  resolution: 0 counts/rev", ["resolution"]),
    ("node ID 0", "motor: {node_id: 1,", "motor: {node_id: 0,", ["node_id"]),
    ("node ID 128", "motor: {node_id: 1,", "motor: {node_id: 128,", ["node_id"]),
    ("duplicate node IDs", "load:  {node_id: 2,", "load:  {node_id: 1,", ["node"]),
]


@pytest.mark.parametrize(("case", "old", "new", "words"), CONFIG_CASES, ids=[c[0] for c in CONFIG_CASES])
def test_bad_config_on_the_command_line(capsys: pytest.CaptureFixture[str], tmp_path: Path, case: str,
                                        old: str | None, new: str, words: list[str]) -> None:
    path = edited(tmp_path, new, old, new) if old is not None else edited(tmp_path, new)
    line = run_bad(capsys, tmp_path, path)
    for w in words:
        assert w in line, (case, line)


def test_rate_the_bus_cannot_carry(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    line = run_bad(capsys, tmp_path, PAPER, "--rate", "3000")
    assert line == ("hil run: bus budget exceeded: 515 bits/cycle x 3000 Hz = 1545000 bit/s = 154.5 % of 1e+06 bit/s "
                    "(100 % at 1942 Hz)"), line


@pytest.mark.parametrize("argv", [["run", "--config", str(PAPER), "--bogus"], ["run"], ["nope"]])
def test_unknown_option_or_command(capsys: pytest.CaptureFixture[str], argv: list[str]) -> None:
    code, err = cli(capsys, *argv)
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) <= 3


def test_missing_config_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    line = run_bad(capsys, tmp_path, tmp_path / "nope.yaml")
    assert "nope.yaml" in line


def test_unwritable_log_path(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, err = cli(capsys, "run", "--config", str(PAPER), "--emulate", "--log", str(tmp_path / "no" / "x.mcap"))
    assert code == 2 and "--log" in err and str(tmp_path / "no") in err and "Traceback" not in err
    assert not (tmp_path / "no").exists()


def test_existing_log_is_refused_without_overwrite(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    log = tmp_path / "out.mcap"
    log.write_bytes(b"precious")
    code, err = cli(capsys, "run", "--config", str(PAPER), "--emulate", "--log", str(log))
    assert code == 2 and "exists" in err and "--overwrite" in err
    assert log.read_bytes() == b"precious"


def test_fault_spec_without_emulate_and_bad_fault(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    line = run_bad(capsys, tmp_path, PAPER, "--fault", "explode:node=1")
    assert "explode" in line
    code, err = cli(capsys, "run", "--config", str(PAPER), "--fault", "drop_tpdo:node=1",
                    "--log", str(tmp_path / "y.mcap"))
    assert code == 2 and "--emulate" in err


@pytest.mark.parametrize("gain", ["1,2,3", "1,2,3,4,5", "1,x,3,4", "", "nan,1,2,3"])
def test_bad_gain_for_design(capsys: pytest.CaptureFixture[str], gain: str) -> None:
    code, err = cli(capsys, "design", "--config", str(PAPER), "--method", "certify", "--gain", gain)
    assert code == 2 and "--gain" in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1


def test_a_real_process_prints_one_line_and_exits_2(tmp_path: Path) -> None:
    bad = edited(tmp_path, "", "  J_m: 0.001027 kg*m^2", "  J_mm: 0.001027 kg*m^2")
    p = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(bad), "--emulate", "--log",
                        str(tmp_path / "z.mcap")], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "J_mm" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "z.mcap").exists()


# ---- security -------------------------------------------------------------------------------------------------


def test_yaml_is_loaded_with_safe_load_only(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    p = tmp_path / "evil.yaml"
    p.write_text(f"plant: !!python/object/apply:os.system ['touch {marker}']\n", encoding="utf-8")
    with pytest.raises(Exception) as info:
        load_config(p)
    assert type(info.value).__name__ == "ConfigError"
    assert not marker.exists()
    with pytest.raises(yaml.constructor.ConstructorError):  # what safe_load does with it
        yaml.safe_load(p.read_text())


def _socket_inodes() -> set[str]:
    out = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(target[8:-1])
    return out


def _listening_tcp(inodes: set[str]) -> list[str]:
    rows = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not Path(table).exists():
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # state LISTEN, owned by this process
                rows.append(line)
    return rows


def test_udp_multicast_bus_ttl_zero_own_port_and_no_listening_socket() -> None:
    cfg = load_config(PAPER)
    before = _socket_inodes()
    port_a, port_b = free_udp_port(), free_udp_port()
    bus_a = open_bus(cfg.bus, port_a)
    bus_b = open_bus(cfg.bus, port_b)
    try:
        for bus, port in ((bus_a, port_a), (bus_b, port_b)):
            sock: socket.socket = bus._multicast._socket  # type: ignore[attr-defined]  # python-can's socket
            assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0
            assert sock.getsockname()[1] == port and sock.type == socket.SOCK_DGRAM
        assert port_a != port_b
        new = _socket_inodes() - before
        assert new and not _listening_tcp(new)  # datagram sockets only: nothing listens for connections
        assert not _listening_tcp(_socket_inodes())
    finally:
        bus_a.shutdown()
        bus_b.shutdown()
