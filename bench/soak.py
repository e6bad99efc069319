"""Soak: long runs of ``hil run --emulate`` — memory, per-window timing maxima and log growth against run time.

    .venv/bin/python bench/soak.py [--minutes 30] [--wall-minutes 5] [--split "10 min"] [--keep DIR] [--stock]

Runs ``configs/paper.yaml`` in lockstep for ``--minutes`` simulated minutes (as fast as the machine allows), then
in wall-clock mode for ``--wall-minutes`` real minutes, each with split logs. While a run goes on it samples, at
every simulated minute (hil's progress line), the resident set size of hil, of the emulator and of the two log
writer processes (``/proc/PID/status`` VmRSS), and the bytes of logs on disk; and after the loop ends, hil's largest
RSS while it builds the summary. Afterwards it reads the run log (streamed, part after part) for the largest
compute time and wake lateness of every one-minute window.

Prints per minute: RSS of each process, log MB, window maxima; then the figures the targets are about: RSS growth
per simulated hour after the first minute (least squares over the samples; target < 5 MB/h for hil), the ratio of
the largest window maxima in the second half of the run to those of the first half (target: no growth, ≈ 1), and
log bytes per second of run.

A loaded machine stalls processes for up to a second, which the stock configuration rightly treats as a lost drive
(heartbeat timeout 350 ms) or lost TPDOs (hold-over 5 ms). The soak is about memory and trends, not about those
safety limits, so unless ``--stock`` is given it runs a copy of the configuration with a 5 s heartbeat timeout and
a hold-over of 1 s (printed at the start).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import select
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil.log.columns import TOPIC_COLUMNS, decode_columns
from hil.log.parts import open_run
from hil.log.split import part_path

ROOT = Path(__file__).resolve().parent.parent
_PROGRESS = re.compile(rb"hil run:\s+([0-9.]+)(?: / [0-9.]+ s| s \(until Ctrl-C\))\s+cycles (\d+)\s+missed (\d+)")


@dataclass
class Sample:
    t_sim: float  # s of run
    wall: float  # s since start
    rss: dict[str, float]  # MB per process role
    log_bytes: int
    missed: int


@dataclass
class Soak:
    samples: list[Sample] = field(default_factory=list)
    summary_rss: float = 0.0  # MB: hil's largest RSS after the loop ended (the summary)
    stdout: str = ""
    code: int = 0
    wall: float = 0.0


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def _children(pid: int) -> list[int]:
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _roles(hil: int) -> dict[str, int]:
    """hil, its emulator, the run-log writer (hil's child) and the truth writer (the emulator's child)."""
    out = {"hil": hil}
    for c in _children(hil):
        cmd = _cmdline(c)
        if "sim_plant" in cmd:
            out["emulator"] = c
            for g in _children(c):
                if "truthproc" in _cmdline(g):
                    out["truth writer"] = g
        elif "hil.log.writer" in cmd:
            out["log writer"] = c
    return out


def _log_bytes(directory: Path) -> int:
    total = 0
    for p in directory.glob("*.mcap"):
        with contextlib.suppress(OSError):  # removed meanwhile
            total += p.stat().st_size
    return total


TOLERANT = (("heartbeat_timeout", "5 s"), ("tpdo_holdover", "1 s"))  # key → value in the soak's copy


def config(directory: Path, stock: bool) -> Path:
    """configs/paper.yaml, or (not ``stock``) a copy tolerant of a loaded machine (:data:`TOLERANT`)."""
    paper = ROOT / "configs" / "paper.yaml"
    if stock:
        return paper
    text = paper.read_text()
    for key, value in TOLERANT:
        text, n = re.subn(rf"^(\s*{key}:\s*)\S+ \S+", rf"\g<1>{value}", text, count=1, flags=re.M)  # "<n> <unit>"
        assert n == 1, key
    out = directory / "soak.yaml"
    out.write_text(text)
    return out


def soak(directory: Path, mode: str, seconds: float, split: str, cfg: Path) -> Soak:
    log = directory / f"{mode}.mcap"
    cmd = [sys.executable, "-m", "hil.cli", "run", "--config", str(cfg), "--emulate",
           f"--{mode}", "--duration", repr(seconds), "--split", split, "--log", str(log)]
    out = tempfile.TemporaryFile()  # noqa: SIM115 - hil's stdout (the summary), closed below
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=subprocess.PIPE)
    assert proc.stderr is not None
    res = Soak()
    roles: dict[str, int] = {}
    buf = b""
    next_minute = 0.0
    loop_over = False
    fd = proc.stderr.fileno()
    while True:
        ready, _w, _x = select.select([fd], [], [], 0.1)
        if ready:
            data = os.read(fd, 65536)
            if not data:
                break
            buf += data
            lines = re.split(rb"[\r\n]", buf)
            buf = lines.pop()
            for line in lines:
                m = _PROGRESS.search(line)
                if m is None:
                    if line.strip() and not line.startswith(b"hil run: bring-up"):
                        sys.stderr.write(line.decode(errors="replace") + "\n")
                    continue
                t_sim, missed = float(m.group(1)), int(m.group(3))
                if len(roles) < 4:
                    roles = _roles(proc.pid)
                if t_sim >= next_minute:
                    next_minute += 60.0
                    s = Sample(t_sim, time.monotonic() - t0, {r: _rss_mb(p) for r, p in roles.items()},
                               _log_bytes(directory), missed)
                    res.samples.append(s)
                    sys.stderr.write(f"  {mode} {t_sim / 60:5.1f} min  wall {s.wall / 60:5.1f} min  "
                                     + "  ".join(f"{r} {v:6.1f} MB" for r, v in s.rss.items())
                                     + f"  logs {s.log_bytes / 1e6:8.1f} MB  missed {missed}\n")
                if t_sim >= seconds - 1.0:
                    loop_over = True
        if loop_over and proc.poll() is None:  # past the last progress line: shutdown and summary
            res.summary_rss = max(res.summary_rss, _rss_mb(proc.pid))
    res.code = proc.wait()
    res.wall = time.monotonic() - t0
    out.seek(0)
    res.stdout = out.read().decode(errors="replace")
    out.close()
    return res


def window_maxima(log: Path, window: float = 60.0) -> list[tuple[float, float, int]]:
    """(max compute [us], max lateness [us], cycles) of every ``window`` of the run, from the log's columns."""
    reader = open_run(part_path(log, 1))
    comp: dict[int, float] = {}
    late: dict[int, float] = {}
    count: dict[int, int] = {}
    for data in reader.message_data(TOPIC_COLUMNS):
        b = decode_columns(data, ("t", "late_us", "compute_us"))
        w = (b["t"] // window).astype(np.int64)
        for i in np.unique(w):
            sel = w == i
            comp[int(i)] = max(comp.get(int(i), 0.0), float(b["compute_us"][sel].max()))
            late[int(i)] = max(late.get(int(i), 0.0), float(b["late_us"][sel].max()))
            count[int(i)] = count.get(int(i), 0) + int(sel.sum())
    return [(comp[i], late[i], count[i]) for i in sorted(comp)]


def report(name: str, res: Soak, windows: list[tuple[float, float, int]], directory: Path, seconds: float) -> None:
    print(f"\n{name}: exit {res.code}, {seconds / 60:.1f} simulated min in {res.wall / 60:.1f} wall min")
    for line in res.stdout.splitlines()[:3]:
        print(f"  | {line}")
    print("  window  compute max [us]  lateness max [us]  cycles")
    for i, (c, lt, n) in enumerate(windows):
        print(f"  {i:5d}   {c:14.1f}  {lt:16.1f}  {n:7d}")
    later = [s for s in res.samples if s.t_sim >= 60.0]
    if len(later) >= 2:
        t_h = np.array([s.t_sim for s in later]) / 3600.0
        for role in later[0].rss:
            y = np.array([s.rss.get(role, np.nan) for s in later])
            ok = ~np.isnan(y)
            slope = np.polyfit(t_h[ok], y[ok], 1)[0] if ok.sum() >= 2 else float("nan")
            print(f"  RSS {role:<13} {y[ok][0]:7.1f} MB at 1 min → {y[ok][-1]:7.1f} MB at {t_h[ok][-1] * 60:.0f} min: "
                  f"{slope:+7.2f} MB per simulated hour")
    else:
        print("  (too short for an RSS trend: needs samples past the first minute)")
    if res.summary_rss:
        print(f"  RSS hil during shutdown and summary: at most {res.summary_rss:.1f} MB")
    if len(windows) >= 2:
        half = len(windows) // 2
        first, second = windows[:half], windows[half:]
        for k, what in ((0, "compute"), (1, "lateness")):
            a, b = max(w[k] for w in first), max(w[k] for w in second)
            print(f"  largest {what} per window: first half {a:.1f} us, second half {b:.1f} us, ratio "
                  f"{b / a if a > 0 else float('nan'):.2f}")
    total = _log_bytes(directory)
    print(f"  logs {total / 1e6:.1f} MB in {len(list(directory.glob('*.mcap')))} files: "
          f"{total / seconds / 1e3:.0f} kB per second of run")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--minutes", type=float, default=30.0, help="simulated minutes in lockstep (0: none)")
    ap.add_argument("--wall-minutes", type=float, default=5.0, help="real minutes in wall-clock mode (0: none)")
    ap.add_argument("--split", default="10 min", help="log.split of the runs")
    ap.add_argument("--keep", type=Path, help="keep the logs in this directory (default: a temporary one)")
    ap.add_argument("--stock", action="store_true", help="configs/paper.yaml as it is (see the module docstring)")
    args = ap.parse_args()
    load = os.getloadavg()
    print(f"bench/soak.py: configs/paper.yaml at 1 kHz, split {args.split}, {os.cpu_count()} CPUs, "
          f"load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}"
          + ("" if args.stock else "; " + ", ".join(f"{k}: {v}" for k, v in TOLERANT) + " (not --stock)"))
    with tempfile.TemporaryDirectory() as tmp:
        base = args.keep or Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        cfg = config(base, args.stock)
        for mode, minutes in (("lockstep", args.minutes), ("wall-clock", args.wall_minutes)):
            if minutes <= 0:
                continue
            d = base / mode
            d.mkdir(parents=True, exist_ok=True)
            res = soak(d, mode, minutes * 60.0, args.split, cfg)
            report(mode, res, window_maxima(d / f"{mode}.mcap"), d, minutes * 60.0)
    load = os.getloadavg()
    print(f"load average at the end {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")


if __name__ == "__main__":
    main()
