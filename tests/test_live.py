"""``hil run --live``: a Foxglove WebSocket client subscribes and receives /hil/cycle while a lockstep run goes on.

The client is ``websockets`` speaking the Foxglove WebSocket protocol (subprotocol ``foxglove.sdk.v1``): it reads
the server's ``serverInfo`` and ``advertise``, subscribes to /hil/cycle, and decodes the binary message frames
(opcode 1, subscription id u32, log time u64, JSON). The server must listen on 127.0.0.1 only, in the run log's
writer process (not hil's), on a port of this test's own.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import websockets

from hil.log.read import RunLogReader

ROOT = Path(__file__).resolve().parent.parent
RATE, LIVE_RATE = 1000.0, 100.0


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def listener_pids(port: int) -> list[tuple[int, str]]:
    """(pid, command line) of the processes holding the TCP socket that listens on ``port``, and its address."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as fh:
            for row in fh.readlines()[1:]:
                f = row.split()
                if f[3] == "0A" and int(f[1].split(":")[1], 16) == port:  # LISTEN
                    inodes.add((f[9], f[1].split(":")[0]))
    out = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            fds = [os.readlink(f"/proc/{pid}/fd/{fd}") for fd in os.listdir(f"/proc/{pid}/fd")]
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        for inode, addr in inodes:
            if f"socket:[{inode}]" in fds:
                out.append((int(pid), f"{addr} {cmd}"))
    return out


async def watch(port: int, proc: subprocess.Popen[bytes], want: int) -> tuple[list[tuple[int, dict]], list]:  # type: ignore[type-arg]
    """Connect (retrying while the run starts), subscribe to /hil/cycle, collect ``want`` messages while it runs."""
    end = time.monotonic() + 90
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=5)
            break
        except OSError:
            if time.monotonic() > end or proc.poll() is not None:
                raise
            await asyncio.sleep(0.1)
    async with ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        channels: dict[str, dict] = {}  # type: ignore[type-arg]
        while "/hil/cycle" not in channels:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 30))
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": channels["/hil/cycle"]["id"]}]}))
        got: list[tuple[int, dict]] = []  # type: ignore[type-arg]
        running: list[bool] = []
        while len(got) < want:
            data = await asyncio.wait_for(ws.recv(), 30)
            if isinstance(data, bytes):
                op, sub, log_time = struct.unpack_from("<BIQ", data)
                assert (op, sub) == (1, 1)
                got.append((log_time, json.loads(data[13:])))
                running.append(proc.poll() is None)
        return got, [channels, running, listener_pids(port)]


def test_live_view_serves_cycles_during_a_lockstep_run(tmp_path: Path) -> None:
    port = free_tcp_port()
    log = tmp_path / "live.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", "--config", str(ROOT / "configs/paper.yaml"),
                             "--emulate", "--lockstep", "--duration", "4", "--rate", str(RATE), "--log", str(log),
                             "--live", str(port), "--live-rate", str(LIVE_RATE)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        got, (channels, running, holders) = asyncio.run(watch(port, proc, 20))
        _out, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err.decode()
    assert all(running)  # every message came while the run went on
    assert {"/hil/cycle", "/hil/events", "/can/decoded/TPDO1_motor"} <= set(channels)
    assert channels["/hil/events"]["schemaName"] == "foxglove.Log"
    ks = [d["cycle"] for _t, d in got]
    assert ks == sorted(ks) and len(set(ks)) == len(ks)
    assert all(k % round(RATE / LIVE_RATE) == 0 for k in ks)  # decimated to the live rate
    # the same messages as the log's, at the same log_time
    logged = {c["cycle"]: c for c in RunLogReader(log).cycles()}
    offset = RunLogReader(log).clock_offset_ns()
    assert offset is not None
    for log_time, d in got:
        assert log_time == d["t_ns"] + offset and d == {k: logged[d["cycle"]][k] for k in d}
    # served from the run log's writer process, on the loopback interface only
    assert holders and all(addr in ("0100007F", "00000000000000000000000001000000") and "hil.log.writer" in cmd
                           and pid != proc.pid for pid, (addr, cmd) in
                           ((p, c.split(" ", 1)) for p, c in holders)), holders


def test_live_port_in_use_is_bad_input_and_leaves_no_log(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        log = tmp_path / "x.mcap"
        proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(ROOT / "configs/paper.yaml"),
                               "--emulate", "--lockstep", "--duration", "0.1", "--log", str(log), "--live", str(port)],
                              cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"hil run: --live: cannot serve on 127.0.0.1:{port}: Address already in use"
    assert not log.exists()


@pytest.mark.parametrize(("args", "message"), [(["--live", "0"], "--live: port must be in [1, 65535]"),
                                               (["--live", "--no-log"], "--live: served by the run log's writer"),
                                               (["--live", "--live-rate", "0"], "--live-rate: must be > 0 Hz")])
def test_live_bad_arguments(args: list[str], message: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(ROOT / "configs/paper.yaml"),
                           "--emulate", *args], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
