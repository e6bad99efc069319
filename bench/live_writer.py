"""What ``hil run --live`` costs the run log's writer process: its CPU per 1 kHz cycle with and without the live
view, a Foxglove WebSocket client (another process) subscribed to every topic. Prints both and their ratio.

    .venv/bin/python bench/live_writer.py [--cycles 5000] [--repeat 3]

The writer (``hil.log.writer.LogFile``) is fed here, in this process, what a 1 kHz loop hands it per cycle (SYNC,
two TPDO1, two RPDO1 and the cycle record, 4 observers), paced at about real time so that the server's threads
send while it runs; the CPU counted is the whole process's (the writer and the SDK's threads). This is the writer's
side only: the loop's lateness with and without --live is bench/loop.py's --only live.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from drivers.dbc import config_frames
from hil.config import load_config
from hil.log import wire
from hil.log.live import LiveOptions
from hil.log.schemas import INTEGER_FIELDS, cycle_fields
from hil.log.writer import LogFile

ROOT = Path(__file__).resolve().parent.parent
OBSERVERS = ("proposed", "conventional", "rigid", "luenberger")
CLIENT = r"""
import asyncio, json, sys, websockets
async def main(port):
    for _ in range(400):
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
            break
        except OSError:
            await asyncio.sleep(0.05)
    n = 0
    async with ws:
        try:
            async for m in ws:
                if isinstance(m, bytes):
                    n += 1
                    continue
                d = json.loads(m)
                if d["op"] == "advertise":
                    subs = [{"id": c["id"], "channelId": c["id"]} for c in d["channels"]]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    print("subscribed", flush=True)
        except websockets.ConnectionClosed:
            pass
    print(n, flush=True)
asyncio.run(main(int(sys.argv[1])))
"""


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def writer_cpu(cycles: int, live: bool) -> tuple[float, int]:
    """(CPU µs per cycle of this process, messages the client received) for ``cycles`` cycles."""
    cfg = load_config(ROOT / "configs" / "paper.yaml")
    frames = config_frames(cfg.drives, cfg.encoder.resolution)
    fields = cycle_fields(OBSERVERS)
    layout = wire.cycle_struct(fields)
    port = _port() if live else 0
    with tempfile.TemporaryDirectory() as d:
        header = {"path": os.path.join(d, "x.mcap"), "overwrite": True, "observers": list(OBSERVERS),
                  "fields": list(fields), "t0_ns": 0, "clock_offset_ns": time.time_ns() - time.monotonic_ns(),
                  "can_channel": "emulated", "frames": [f.to_dict() for f in frames],
                  "live": LiveOptions.at_rate(port, 1000.0, 100.0).to_dict() if live else None,
                  "chunk_size": 65536, "flush_interval": 0.5, "queue_size": 1, "library": "bench", "metadata": {}}
        log = LogFile(header)
        client = None
        if live:
            client = subprocess.Popen([sys.executable, "-c", CLIENT, str(port)], stdout=subprocess.PIPE, text=True)
            assert client.stdout is not None and client.stdout.readline().strip() == "subscribed"
        values = [1 if f in INTEGER_FIELDS else 0.123456789 for f in fields]
        cpu0 = time.process_time()
        for k in range(cycles):
            t = k * 1_000_000
            log.add(wire.Kind.FRAME, wire.make_frame(t, 0.0, 0x080, 0, b"", False)[wire.HEAD.size:])
            for i, (cob, n, rx) in enumerate(((0x181, 8, True), (0x182, 8, True), (0x201, 4, False), (0x202, 4, False))):
                log.add(wire.Kind.FRAME, wire.make_frame(t + i + 1, 1.0, cob, n, bytes(range(n)), rx)[wire.HEAD.size:])
            values[0] = k
            log.add(wire.Kind.CYCLE, wire.make_cycle(layout, t + 5, values)[wire.HEAD.size:])
            if k % 10 == 9:
                time.sleep(0.005)  # about real time: the server's threads work meanwhile
        log.finish({"cycles": 0, "frames": 0, "events": 0, "t_ns": cycles * 1_000_000})
        cpu = time.process_time() - cpu0
        received = int(client.communicate(timeout=60)[0].split()[-1]) if client is not None else 0
    return cpu / cycles * 1e6, received


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    for _ in range(args.repeat):
        off, _n = writer_cpu(args.cycles, live=False)
        on, received = writer_cpu(args.cycles, live=True)
        print(f"writer CPU per cycle: without --live {off:6.1f} us, with --live (client subscribed to every topic, "
              f"{received} messages) {on:6.1f} us, ratio {on / off:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
