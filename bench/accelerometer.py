"""What an accelerometer changes (issue 15): the RMSE table of every observer against the load encoder and the truth,
with y₂ from the load encoder and from the accelerometer, on Table 1 and on the soft shaft.

    .venv/bin/python bench/accelerometer.py [--duration 10] [--out DIR]

Each row is a real ``hil run --emulate`` (lockstep: deterministic) of the named configuration, replayed with its
truth log (``hil.analysis.replay``: bit-identical to the run, then scored after 1 s); the accelerometer runs are
replayed once more with the gain of the encoder configuration (Table 2's on Table 1), to show what the noise design
buys. Prints a Markdown table (rad; the load encoder has 2^23 counts/rev, 1 count = 7.49e-7 rad).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[0] = str(ROOT)  # bench/*.py must not shadow the standard library

from hil.analysis.replay import replay  # noqa: E402
from hil.config import load_config  # noqa: E402

RUNS = (("Table 1", "load encoder", "paper.yaml", None),
        ("Table 1", "accelerometer", "accelerometer.yaml", "paper.yaml"),
        ("soft shaft", "load encoder", "soft_shaft.yaml", None),
        ("soft shaft", "accelerometer", "accelerometer_soft.yaml", "soft_shaft.yaml"))


def run(config: Path, log: Path, duration: float) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(config), "--emulate", "--lockstep",
                    "--duration", f"{duration:g}", "--log", str(log), "--overwrite"], cwd=ROOT, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="accel-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for plant, source, config, gain_of in RUNS:
        cfg_path = ROOT / "configs" / config
        cfg = load_config(cfg_path)
        log = out / f"{Path(config).stem}.mcap"
        wall = run(cfg_path, log, args.duration)
        truth = log.with_name(log.stem + ".truth.mcap")
        variants = [("as configured", None)]
        if gain_of is not None:
            other = load_config(ROOT / "configs" / gain_of).observer.gain
            if tuple(other) != tuple(cfg.observer.gain):
                variants.append((f"{gain_of}'s gain", other))
        for label, g in variants:
            gains = None if g is None else {n: tuple(g) for n in cfg.observer.run if n != "rigid"}
            res = replay(log, gains=gains, truth=truth)  # type: ignore[arg-type]
            gain = cfg.observer.gain if g is None else g
            ident = all(i.identical for i in res.identity.values()) if g is None else None
            for name in res.observers:
                enc, tru = res.scores.vs_encoder[name], res.scores.vs_truth[name]
                rows.append((plant, source, f"{label} [{', '.join(f'{x:.4g}' for x in gain)}]", name,
                             enc.rmse, tru.rmse, ident))
        print(f"{config}: {args.duration:g} s run in {wall:.0f} s wall", file=sys.stderr)
    print("| plant | y2 from | gain L | observer | RMSE vs load encoder [rad] | RMSE vs truth [rad] | replay "
          "bit-identical |")
    print("|---|---|---|---|---|---|---|")
    for plant, source, gain, name, enc_rmse, tru_rmse, ident in rows:
        bit = "" if ident is None else ("yes" if ident else "NO")
        print(f"| {plant} | {source} | {gain} | {name} | {enc_rmse:.3e} | {tru_rmse:.3e} | {bit} |")
    print(f"\nlogs: {out}", file=sys.stderr)


if __name__ == "__main__":
    main()
