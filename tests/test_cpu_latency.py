"""loop.cpu_latency: the PM QoS request held for a wall-clock run (hil.timing.CpuLatencyRequest) and its key."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from hil.config import load_config, parse_config
from hil.timing import PM_QOS_DEVICE, CpuLatencyRequest
from observer.errors import ConfigError

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def _doc() -> dict:
    return yaml.safe_load((CONFIGS / "paper.yaml").read_text())


def test_the_request_writes_the_bound_in_microseconds_and_ends_on_close(tmp_path: Path) -> None:
    dev = tmp_path / "qos"
    dev.write_bytes(b"")
    with CpuLatencyRequest(25e-6, str(dev)) as req:
        assert req.held and not req.refused
        assert int.from_bytes(dev.read_bytes(), sys.byteorder, signed=True) == 25
        fd = req._fd
        assert fd is not None
    assert not req.held
    with pytest.raises(OSError):
        os.fstat(fd)  # closed: the kernel ends the request with the file
    req.close()  # twice is fine


def test_no_bound_asks_nothing(tmp_path: Path) -> None:
    with CpuLatencyRequest(None, str(tmp_path / "absent")) as req:
        assert not req.held and not req.refused


def test_a_refused_request_says_why_and_the_run_goes_on(tmp_path: Path) -> None:
    dev = tmp_path / "no" / "cpu_dma_latency"
    with CpuLatencyRequest(0.0, str(dev)) as req:
        assert not req.held
        assert req.refused.startswith(f"loop.cpu_latency: {dev}: ")
        assert "No such file" in req.refused


def test_the_kernel_holds_the_request_while_the_file_is_open() -> None:
    """Reading /dev/cpu_dma_latency gives the bound in force (the least of all requests): 0 while ours is held.
    Without the permission (not root) the request is refused with the reason, never raised."""
    with CpuLatencyRequest(0.0) as req:
        if req.held:
            with open(PM_QOS_DEVICE, "rb") as f:
                assert int.from_bytes(f.read(4), sys.byteorder, signed=True) == 0
        else:
            assert req.refused.startswith(f"loop.cpu_latency: {PM_QOS_DEVICE}: ")


def test_the_key_in_si() -> None:
    assert load_config(CONFIGS / "paper.yaml").loop.cpu_latency is None  # the emulated rig: see docs/guide/running.md
    assert load_config(CONFIGS / "rig.yaml").loop.cpu_latency == 0.0
    doc = _doc()
    doc["loop"]["cpu_latency"] = "50 us"
    assert parse_config(doc, "x.yaml").loop.cpu_latency == pytest.approx(5e-5)
    doc["loop"]["cpu_latency"] = "none"
    assert parse_config(doc, "x.yaml").loop.cpu_latency is None
    del doc["loop"]["cpu_latency"]
    assert parse_config(doc, "x.yaml").loop.cpu_latency is None


@pytest.mark.parametrize(("value", "why"), [("5 ms", "longer than the idle states"), ("3 rad", "expected a time"),
                                            ("-1 us", "must be >= 0"), ("fast", "")])
def test_bad_values_name_the_key(value: str, why: str) -> None:
    doc = _doc()
    doc["loop"]["cpu_latency"] = value
    with pytest.raises(ConfigError, match=r"x\.yaml: loop\.cpu_latency") as err:
        parse_config(doc, "x.yaml")
    assert why in str(err.value)


def test_rt_priority_is_set_or_its_refusal_said_never_raised() -> None:
    """loop.rt_priority in a child process (this one keeps its scheduling): SCHED_FIFO at that priority with
    SCHED_RESET_ON_FORK, or — where the kernel refuses (not root) — a message and normal scheduling."""
    code = (
        "import os, dataclasses\n"
        "from pathlib import Path\n"
        "from hil.config import load_config\n"
        "from hil.timing import realtime_loop\n"
        "cfg = load_config(Path('configs/paper.yaml'))\n"
        "assert realtime_loop(cfg.loop) == ''\n"  # rt_priority 0: nothing asked
        "assert os.sched_getscheduler(0) == os.SCHED_OTHER\n"
        "msg = realtime_loop(dataclasses.replace(cfg.loop, rt_priority=7))\n"
        "policy = os.sched_getscheduler(0)\n"
        "print(repr(msg), policy & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO, os.sched_getparam(0).sched_priority)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=CONFIGS.parent, capture_output=True, text=True,
                         check=True, timeout=120).stdout.split()
    if out[0] == "''":
        assert out[1:] == ["True", "7"]
    else:
        assert out[0].startswith("'loop.rt_priority: SCHED_FIFO 7 refused (") and out[1:] == ["False", "0"]
