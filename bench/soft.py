"""The soft joint (issue 28): every observer against the truth in a 10 s lockstep and a 10 s wall-clock run of
``configs/accelerometer_soft.yaml`` (and ``soft_shaft.yaml``, y2 from the encoder), the share of cycles at the torque
limit, the compiled step of the new observers, and with ``--study`` the Monte Carlo of ``configs/study_soft.yaml``.

    .venv/bin/python bench/soft.py [--duration 10] [--study] [--out DIR]

Prints figures; asserts nothing (the tests do).
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.config import load_config  # noqa: E402
from hil.run.pipeline import build_observers  # noqa: E402

OBSERVERS = ("proposed", "conventional", "rigid", "luenberger", "integrated", "link")


def run(config: str, duration: float, out: Path, mode: str) -> dict:  # type: ignore[type-arg]
    summary = out / f"{Path(config).stem}-{mode}.json"
    cmd = [sys.executable, "-m", "hil.cli", "run", "--config", str(ROOT / config), "--emulate", f"--{mode}",
           "--duration", str(duration), "--log", str(out / f"{Path(config).stem}-{mode}.mcap"), "--overwrite",
           "--summary-json", str(summary)]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    return json.loads(summary.read_text())  # type: ignore[no-any-return]


def table(s: dict) -> dict[str, float]:  # type: ignore[type-arg]
    truth = s["errors"].get("vs_true_link_angle", {})
    return {n: truth[n]["rmse_rad"] for n in OBSERVERS if n in truth}


def step_cost(config: str, n: int = 200_000) -> dict[str, float]:
    cfg = load_config(ROOT / config)
    out = {}
    for obs in build_observers(cfg, ["integrated", "link"]):
        obs.reset((0.0, 0.0, 0.0, 0.0))
        for i in range(1000):
            obs.step(1e-4 * i, 0.5, 0.1)
        t0 = time.perf_counter()
        for i in range(n):
            obs.step(1e-6 * i, 0.5, 0.1)
        out[obs.name] = (time.perf_counter() - t0) / n * 1e6
    return out


def study(out: Path) -> None:
    dest = out / "study_soft"
    subprocess.run([sys.executable, "-m", "hil.cli", "study", "--config", str(ROOT / "configs/accelerometer_soft.yaml"),
                    "--spec", str(ROOT / "configs/study_soft.yaml"), "--out", str(dest)], cwd=ROOT, check=True,
                   capture_output=True)
    rows = list(csv.DictReader((dest / "results.csv").open()))
    for src in ("accelerometer", "second_difference"):
        mc = [r for r in rows if r["case"].startswith("mc") and r["observer.acceleration"] == src]
        grid = [r for r in rows if r["case"].startswith("grid") and r["observer.acceleration"] == src]
        print(f"\nstudy_soft, y2 = {src}: matched model and {len(mc)} drawn plants (RMSE vs truth after 1 s, rad)")
        print("| observer | matched | median | worst | rigid/this, median | rigid/this, worst case |")
        print("|---|---|---|---|---|---|")
        for o in OBSERVERS:
            e = [float(r[f"{o}_rmse_true"]) for r in mc]
            ratio = [float(r["rigid_rmse_true"]) / float(r[f"{o}_rmse_true"]) for r in mc]
            print(f"| {o} | {float(grid[0][f'{o}_rmse_true']):.3g} | {statistics.median(e):.3g} | {max(e):.3g} | "
                  f"{statistics.median(ratio):.3g} | {min(ratio):.3g} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--study", action="store_true", help="also run configs/study_soft.yaml (about a minute)")
    ap.add_argument("--out", type=Path, default=None, help="keep the logs here (default: a temporary directory)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        for config in ("configs/accelerometer_soft.yaml", "configs/soft_shaft.yaml"):
            lock = run(config, args.duration, out, "lockstep")
            wall = run(config, args.duration, out, "wall-clock")
            tl, tw = table(lock), table(wall)
            print(f"\n{config}, {args.duration:g} s; torque at its limit: lockstep {100 * lock['at_limit_share']:.1f} %"
                  f", wall-clock {100 * wall['at_limit_share']:.1f} % of cycles; wall-clock {wall['stop']}, "
                  f"missed {wall['missed']}")
            print("| observer | lockstep vs truth [rad] | rigid/this | wall-clock vs truth [rad] | wall/lockstep |")
            print("|---|---|---|---|---|")
            for n in tl:
                w = tw.get(n, float("nan"))
                print(f"| {n} | {tl[n]:.3e} | {tl['rigid'] / tl[n]:.3g} | {w:.3e} | {w / tl[n]:.2f} |")
        for config, path in (("configs/accelerometer_soft.yaml", "accelerometer"),
                             ("configs/soft_shaft.yaml", "encoder")):
            cost = step_cost(config)
            print(f"compiled step ({path} path), one call from Python: "
                  + ", ".join(f"{n} {us:.2f} us" for n, us in cost.items()))
        if args.study:
            study(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
