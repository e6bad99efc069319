"""Cost of one observer step (the compiled kernel called from Python, and a block of steps) against numpy,
the design time of each method, and the RMSE table.

Run from the repository root::

    /work/venv/bin/python bench/observer_step.py            # step cost + design times
    /work/venv/bin/python bench/observer_step.py --table    # also the RMSE table on the stored 1 kHz run

Targets (issue 2): compiled step ≤ 1/3 of the numpy step and ≤ 10 µs; each design ≤ 2 s.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# The script directory would shadow the standard library with bench/*.py (e.g. a bench/logging.py): replace it
# by the repository root, which also makes tests.data.make_reference (the stored runs) importable.
sys.path[0] = str(ROOT)

from hil.config import load_config  # noqa: E402
from observer import model  # noqa: E402
from observer.discrete import ImplicitObserver, Observer, ObserverKind, make_observer  # noqa: E402
from observer.discrete.numpy_ref import NumpyObserver  # noqa: E402
from observer.errors import ObserverDesignError  # noqa: E402
from observer.params import PlantParams  # noqa: E402

STEPS = 20_000
REPEATS = 5


def sine_inputs(p: PlantParams, dt: float) -> list[tuple[float, float, float]]:
    """(θm_k, a_k, τ) of a rigid 1 rad, 0.5 Hz sine: τ = (J_m + J_l)·a + F_m(ω) (quasi-static, consistent)."""
    w = 2.0 * math.pi * 0.5
    out = []
    for k in range(1, STEPS + 1):
        th = [math.sin(w * (k - i) * dt) for i in range(3)]
        acc = (th[0] - 2.0 * th[1] + th[2]) / (dt * dt)
        tau = (p.J_m + p.J_l) * acc + model.friction(p, w * math.cos(w * (k - 0.5) * dt))
        out.append((th[0], acc, tau))
    return out


def step_cost(obs: Observer, inputs: list[tuple[float, float, float]], dt: float) -> tuple[float, float]:
    """Best-of-REPEATS mean µs per step over ``inputs``: (wall clock, CPU time of this process).

    On a loaded machine the CPU-time figure excludes the time the process waited for a core.
    """
    w = 2.0 * math.pi * 0.5
    best_wall = best_cpu = math.inf
    for _ in range(REPEATS):
        obs.reset([-math.sin(w * dt), w, -math.sin(w * dt), w])
        t0 = time.perf_counter()
        c0 = time.process_time()
        for th, acc, tau in inputs:
            obs.step(th, acc, tau)
        best_cpu = min(best_cpu, (time.process_time() - c0) / len(inputs) * 1e6)
        best_wall = min(best_wall, (time.perf_counter() - t0) / len(inputs) * 1e6)
    return best_wall, best_cpu


def block_cost(obs: Observer, inputs: list[tuple[float, float, float]], dt: float) -> float:
    """Best-of-REPEATS µs per step of :meth:`Observer.run` over all ``inputs`` at once (the replay path)."""
    import numpy as np

    th, acc, tau = (np.array(col) for col in zip(*inputs, strict=True))
    w = 2.0 * math.pi * 0.5
    best = math.inf
    for _ in range(REPEATS):
        obs.reset([-math.sin(w * dt), w, -math.sin(w * dt), w])
        t0 = time.perf_counter()
        obs.run(th, acc, tau)
        best = min(best, (time.perf_counter() - t0) / len(inputs) * 1e6)
    return best


def float_op_ns() -> float:
    """ns of one trivial float expression: a yardstick for how loaded the machine is during the run."""
    t0 = time.perf_counter()
    x = 1.0
    for _ in range(1_000_000):
        x = x * 0.999999 + 1e-9
    return (time.perf_counter() - t0) * 1e3


def design_times(config: Path) -> None:
    """Time ``observer.design.design`` for every DesignMethod on the configuration."""
    try:
        from observer.design import DesignMethod, design
    except ImportError as exc:
        print(f"design: observer.design not available ({exc}); design times not measured")
        return
    cfg = load_config(config)
    for method in DesignMethod:
        t0 = time.perf_counter()
        try:
            res = design(cfg.plant, method, epsilon=cfg.observer.epsilon, rate=cfg.loop.rate,
                         gain=cfg.observer.gain)
            c = res.certificate
            verdict = f"certified={c.certified}, margin {c.margin:.4g} 1/s, gain {[float(f'{g:.5g}') for g in res.gain]}"
        except ObserverDesignError as exc:
            verdict = f"ObserverDesignError: {str(exc)[:90]}"
        print(f"design {method.name:<11} {time.perf_counter() - t0:7.3f} s   {verdict}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "paper.yaml")
    ap.add_argument("--table", action="store_true", help="print the RMSE table on the stored 1 kHz run")
    args = ap.parse_args()
    cfg = load_config(args.config)
    dt = 1.0 / cfg.loop.rate
    inputs = sine_inputs(cfg.plant, dt)
    print(f"observer step, {STEPS} steps, best of {REPEATS}, {args.config.name}, dt = {dt * 1e3:g} ms; "
          f"load average {os.getloadavg()[0]:.1f}, yardstick loop {float_op_ns():.0f} ns/iteration")
    proposed = make_observer(ObserverKind.PROPOSED, cfg.plant, cfg.observer.gain, dt)
    fast = step_cost(proposed, inputs, dt)
    slow = step_cost(NumpyObserver(cfg.plant, cfg.observer.gain, dt), inputs, dt)
    iters = proposed.newton_iterations / (REPEATS * STEPS) if isinstance(proposed, ImplicitObserver) else 0.0
    print(f"{'':28}{'wall us/step':>14}{'CPU us/step':>14}")
    print(f"  proposed, compiled        {fast[0]:14.2f}{fast[1]:14.2f}   ({iters:.2f} Newton iterations/step)")
    print(f"  proposed, numpy           {slow[0]:14.2f}{slow[1]:14.2f}")
    print(f"  ratio compiled/numpy      {fast[0] / slow[0]:14.3f}{fast[1] / slow[1]:14.3f}   "
          "(target <= 0.333; <= 10 us)")
    blk = block_cost(make_observer(ObserverKind.PROPOSED, cfg.plant, cfg.observer.gain, dt), inputs, dt)
    print(f"  proposed, block (replay)  {blk:14.3f}{'':14}   ({fast[0] / blk:.0f}x fewer us than a step at a time)")
    for kind in (ObserverKind.CONVENTIONAL, ObserverKind.LUENBERGER, ObserverKind.RIGID):
        obs = make_observer(kind, cfg.plant, cfg.observer.gain, dt)
        c = step_cost(obs, inputs, dt)
        note = (f"   ({obs.newton_iterations / (REPEATS * STEPS):.2f} Newton iterations/step)"
                if isinstance(obs, ImplicitObserver) else "")
        print(f"  {kind.name.lower():<26}{c[0]:14.2f}{c[1]:14.2f}{note}")
    design_times(args.config)
    if args.table:
        from tests.data.make_reference import format_table, load, observer_table

        run = load(1000.0)
        print("link-position RMSE after the first second, stored 1 kHz run (Table 1, J_l = J_m):")
        print(format_table(observer_table(run, cfg.plant, cfg.observer.gain), run.resolution))


if __name__ == "__main__":
    main()
