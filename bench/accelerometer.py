"""What an accelerometer changes (issue 15): the RMSE table of every observer against the load encoder and the truth,
with y₂ from the load encoder and from the accelerometer, on Table 1 and on the soft shaft.

    .venv/bin/python bench/accelerometer.py [--duration 10] [--out DIR] [--figure docs/accelerometer.png] [--reuse]

Each row is a real ``hil run --emulate`` (lockstep: deterministic) of the named configuration, replayed with its
truth log (``hil.analysis.replay``: bit-identical to the run, then scored after 1 s); the accelerometer runs are
replayed once more with the gain of the encoder configuration (Table 2's on Table 1), to show what the noise design
buys. Prints a Markdown table (rad; the load encoder has 2^23 counts/rev, 1 count = 7.49e-7 rad); ``--figure``
draws the link-angle error against the truth of the proposed observer and the rigid baseline for every run.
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

from hil.analysis.replay import Series, replay  # noqa: E402
from hil.config import load_config  # noqa: E402

RUNS = (("Table 1", "load encoder", "paper.yaml", None),
        ("Table 1", "accelerometer", "accelerometer.yaml", "paper.yaml"),
        ("soft shaft", "load encoder", "soft_shaft.yaml", None),
        ("soft shaft", "accelerometer", "accelerometer_soft.yaml", "soft_shaft.yaml"),
        # the soft shaft's link rings at ≈ 1.5e4 rad/s² RMS in the loop: 16 g at 0.1 m (1569 rad/s²) clips most
        # samples; the same sensor at 5 mm spans 31 400 rad/s² (its noise, in rad/s², 20× larger)
        ("soft shaft", "accelerometer at r = 5 mm", "accelerometer_soft.yaml:radius=0.005 m", None))


def config_file(spec: str, out: Path) -> Path:
    """``name.yaml`` in configs/, or ``name.yaml:radius=R`` — a copy in ``out`` with the sensor's radius replaced."""
    name, _, radius = spec.partition(":radius=")
    path = ROOT / "configs" / name
    if not radius:
        return path
    text = path.read_text(encoding="utf-8").replace("radius: 0.1 m", f"radius: {radius}", 1)
    copy = out / f"{path.stem}_r{radius.split()[0]}.yaml"
    copy.write_text(text, encoding="utf-8")
    return copy


def run(config: Path, log: Path, duration: float, tries: int = 3) -> float:
    """``hil run --emulate --lockstep``; a run a loaded machine stopped (a heartbeat timeout) is made again."""
    for _ in range(tries):
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config", str(config), "--emulate",
                              "--lockstep", "--duration", f"{duration:g}", "--log", str(log), "--overwrite"],
                             cwd=ROOT, capture_output=True, text=True, check=False)
        if out.returncode == 0:
            return time.perf_counter() - t0
        print(f"{config.name}: exit {out.returncode}: {out.stderr.strip().splitlines()[-1:]}; again", file=sys.stderr)
    raise RuntimeError(f"{config.name}: no complete run in {tries} tries")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--figure", type=Path, default=None, help="PNG of the errors against the truth")
    ap.add_argument("--reuse", action="store_true", help="replay the logs already in --out instead of running again")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="accel-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    traces = []
    for plant, source, config, gain_of in RUNS:
        cfg_path = config_file(config, out)
        cfg = load_config(cfg_path)
        log = out / f"{cfg_path.stem}.mcap"
        truth = log.with_name(log.stem + ".truth.mcap")
        wall = 0.0 if args.reuse and log.exists() and truth.exists() else run(cfg_path, log, args.duration)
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
            traces.append((f"{plant}, y2 from the {source}" + ("" if g is None else f" ({gain_of}'s gain)"), res.series))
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
    if args.figure is not None:
        figure(traces, args.figure)


def figure(traces: list[tuple[str, Series]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from drivers.units import ARCSEC_PER_RAD

    fig, axes = plt.subplots(len(traces), 1, figsize=(9, 2.0 * len(traces)), sharex=True, constrained_layout=True)
    for ax, (title, s) in zip(axes, traces, strict=True):
        keep = s.t >= 1.0
        for name, colour in (("rigid", "tab:green"), ("proposed", "tab:red")):
            ax.plot(s.t[keep], (s.estimates[name][keep] - s.truth[keep]) * ARCSEC_PER_RAD, lw=0.6, color=colour,
                    label=name)
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("arcsec")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("link-angle error against the true link angle (emulator's truth log)", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    print(f"figure: {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
