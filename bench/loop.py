"""Loop timing against the emulated rig in wall-clock mode, as ratios against a plain ``time.sleep`` loop
measured in the same run.

    .venv/bin/python bench/loop.py [--duration 60] [--sweep-duration 20] [--rates 1000,1250,1500,1900] [--only live]

Prints, for each waiting strategy (sleep, sleep_spin, spin) at 1 kHz: missed cycles (target ≤ 0.1 %), p99 wake
lateness and its ratio to the plain loop's (target ≤ 1/5); logging on vs off (p99 ratio, target ≤ 1.2); the live
view (``--live``, a WebSocket client subscribed to every topic) on vs off (p99 ratio, target ≤ 1.2); and the highest
rate of the sweep that keeps ≤ 0.1 % misses, against the CAN limit (≈ 1.94 kHz at 1 Mbit/s). ``--only live``
measures the live view alone (``--wait``, default spin as configured), the two runs interleaved ``--repeat`` times.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from drivers.budget import budget

ROOT = Path(__file__).resolve().parent.parent


def plain_sleep_loop(rate: float, duration: float) -> np.ndarray:
    """Lateness [ns] of a bare absolute-deadline loop that only sleeps."""
    period = round(1e9 / rate)
    n = round(duration * rate)
    late = np.empty(n, dtype=np.int64)
    t0 = time.monotonic_ns() + period
    for k in range(n):
        deadline = t0 + k * period
        now = time.monotonic_ns()
        if deadline > now:
            time.sleep((deadline - now) * 1e-9)
        late[k] = time.monotonic_ns() - deadline
    return late


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def viewer(port: int, counts: dict[str, int], stop: threading.Event) -> None:
    """A Foxglove WebSocket client subscribed to every topic, counting the messages, until the server goes.

    It runs off the loop's CPU (``loop.cpu: auto`` takes the last one), as a viewer on another machine or core
    would: on the loop's CPU this thread's decoding, not the live view, would be what delays the loop.
    """
    import os

    import websockets

    cpus = os.sched_getaffinity(0)
    if len(cpus) > 1:
        os.sched_setaffinity(0, cpus - {max(cpus)})  # this thread only (Linux: pid 0 is the calling thread)

    async def main() -> None:
        while not stop.is_set():
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
                break
            except OSError:
                await asyncio.sleep(0.05)
        else:
            return
        async with ws:
            sub = 0
            try:
                async for m in ws:
                    if isinstance(m, bytes):
                        counts["messages"] = counts.get("messages", 0) + 1
                        counts["max_sub"] = max(counts.get("max_sub", 0), struct.unpack_from("<I", m, 1)[0])
                        continue
                    d = json.loads(m)
                    if d["op"] == "advertise":
                        subs = [{"id": sub + i, "channelId": c["id"]} for i, c in enumerate(d["channels"])]
                        sub += len(subs)
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            except websockets.ConnectionClosed:
                pass

    asyncio.run(main())


def hil_run(tmp: Path, wait: str, rate: float, duration: float, log: bool, live: bool = False) -> dict:
    doc = yaml.safe_load((ROOT / "configs/paper.yaml").read_text())
    doc["loop"]["wait"] = wait
    # The TPDO window: the period less 200 us for the computation (at least half the period); the emulated
    # drive's SYNC -> TPDO time has a tail past 500 us on this VM, so the hold-over is 20 cycles. Both printed.
    period_us = 1e6 / rate
    doc["loop"]["tpdo_deadline"] = f"{max(0.5 * period_us, period_us - 200.0):.0f} us"
    doc["safety"]["tpdo_holdover"] = "20 ms"
    cfg = tmp / f"{wait}_{rate:.0f}.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    summary = tmp / f"{wait}_{rate:.0f}_{log}.json"
    cmd = [sys.executable, "-m", "hil.cli", "run", "--config", str(cfg), "--emulate", "--wall-clock",
           "--duration", str(duration), "--rate", str(rate), "--summary-json", str(summary), "--overwrite"]
    cmd += ["--log", str(tmp / f"{wait}_{rate:.0f}.mcap")] if log else ["--no-log"]
    counts: dict[str, int] = {}
    stop = threading.Event()
    client = None
    if live:
        port = free_port()
        cmd += ["--live", str(port)]
        client = threading.Thread(target=viewer, args=(port, counts, stop), daemon=True)
        client.start()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    stop.set()
    if client is not None:
        client.join(10)
    if not summary.exists():
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit {proc.returncode}"}
    out: dict = json.loads(summary.read_text())
    out["exit"] = proc.returncode
    out["live_messages"] = counts.get("messages", 0)
    return out


def live_ratio(tmp: Path, wait: str, duration: float, repeat: int, plain_p99: float) -> None:
    """--live (a viewer subscribed to everything) against the same run without it, interleaved ``repeat`` times."""
    ratios = []
    for i in range(repeat):
        off = hil_run(tmp, wait, 1000.0, duration, log=True)
        print(row(f"hil 1 kHz {wait} log", off, plain_p99), flush=True)
        on = hil_run(tmp, wait, 1000.0, duration, log=True, live=True)
        print(row(f"hil 1 kHz {wait} log+live", on, plain_p99) + f"  live messages {on.get('live_messages', 0)}",
              flush=True)
        if "error" not in on and "error" not in off:
            a, b = on["late_us"], off["late_us"]
            ratios.append(a["p99"] / b["p99"])
            print(f"  run {i + 1}: --live on/off p99 lateness ratio {ratios[-1]:.2f} (p99.9 {a['p999'] / b['p999']:.2f}, "
                  f"max {a['max'] / b['max']:.2f})")
    if ratios:
        print(f"--live on/off p99 lateness ratio ({wait}, {len(ratios)} pairs): median {float(np.median(ratios)):.2f}, "
              f"min {min(ratios):.2f}, max {max(ratios):.2f} (target <= 1.2)")


def row(name: str, s: dict, plain_p99: float) -> str:
    if "error" in s:
        return f"{name:<22} failed: {s['error']}"
    miss = 100.0 * s["missed"] / max(1, s["cycles"])
    p99 = s["late_us"]["p99"]
    held = 100.0 * s["held_over"] / max(1, s["cycles"])
    return (f"{name:<22} cycles {s['cycles']:>6}  missed {s['missed']:>4} ({miss:.3f} %)  TPDOs held over "
            f"{s['held_over']:>5} ({held:.2f} %)  late p50 {s['late_us']['p50']:6.1f}  p99 {p99:7.1f}  p99.9 "
            f"{s['late_us']['p999']:7.1f}  max {s['late_us']['max']:7.1f} us  p99/plain {p99 / plain_p99:5.3f}  "
            f"compute p99 {s['compute_us']['p99']:6.1f} us  stop {s['stop'].lower()}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--sweep-duration", type=float, default=20.0)
    ap.add_argument("--rates", default="1000,1250,1500,1900")
    ap.add_argument("--only", choices=("live",), help="measure only the live view's cost")
    ap.add_argument("--repeat", type=int, default=1, help="live on/off pairs (interleaved)")
    ap.add_argument("--wait", default="spin", choices=("sleep", "sleep_spin", "spin"), help="strategy for --only live")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        plain = plain_sleep_loop(1000.0, args.duration)
        plain_p99 = float(np.percentile(plain, 99)) * 1e-3
        print(f"plain time.sleep loop 1 kHz, {args.duration:.0f} s: late p50 {np.percentile(plain, 50) * 1e-3:.1f}  "
              f"p99 {plain_p99:.1f}  max {plain.max() * 1e-3:.1f} us  missed {(plain > 1_000_000).sum()}")
        if args.only == "live":
            live_ratio(tmp, args.wait, args.duration, args.repeat, plain_p99)
            return 0
        results = {}
        for wait in ("sleep", "sleep_spin", "spin"):
            results[wait] = hil_run(tmp, wait, 1000.0, args.duration, log=True)
            print(row(f"hil 1 kHz {wait}", results[wait], plain_p99), flush=True)
        # the strategy with the fewest misses (the first target), then the lowest p99 lateness
        best = min((w for w in results if "error" not in results[w]),
                   key=lambda w: (results[w]["missed"], results[w]["late_us"]["p99"]), default=None)
        if best is None:
            return 1
        off = hil_run(tmp, best, 1000.0, args.duration, log=False)
        print(row(f"hil 1 kHz {best} no log", off, plain_p99))
        if "error" not in off:
            on_l, off_l = results[best]["late_us"], off["late_us"]
            print(f"logging on/off lateness ratio ({best}): p99 {on_l['p99'] / off_l['p99']:.2f} (target <= 1.2), "
                  f"p99.9 {on_l['p999'] / off_l['p999']:.2f}, max {on_l['max'] / off_l['max']:.2f}")
        live_ratio(tmp, best, args.duration, args.repeat, plain_p99)
        sustained = 0.0
        for rate in (float(r) for r in args.rates.split(",")):
            s = hil_run(tmp, best, rate, args.sweep_duration, log=True)
            print(row(f"hil {rate:.0f} Hz {best}", s, plain_p99), flush=True)
            if "error" not in s and s["missed"] <= 0.001 * s["cycles"] and s["stop"] == "COMPLETED":
                sustained = max(sustained, rate)
        limit = budget(1.0, 1e6).max_rate
        print(f"highest rate with <= 0.1 % misses: {sustained:.0f} Hz; CAN limit at 1 Mbit/s {limit:.0f} Hz "
              f"(ratio {sustained / limit:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
