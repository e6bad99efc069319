"""``hil identify`` on the emulated rig (issue 27): parameter recovery, interval coverage, the FRF's features,
the validation fit, closure (the observers with the identified plant), Table 1's identifiability, and the time.

    .venv/bin/python bench/identify.py [--part recovery,coverage,closure,table1] [--seeds 20] [--plants 10]
                                       [--workers 2] [--out DIR]

Every case runs the experiments in lockstep against the in-process emulator, its plant set by ``emulator.plant``,
from a configuration whose ``plant:`` is a guess 30–50 % off, then the fit. Prints figures; asserts nothing (the
tests do, at a short duration).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from drivers.units import counts_per_rad  # noqa: E402
from hil.config import PLANT_KEYS, Config, emulated_plant, load_config  # noqa: E402
from hil.identify.design import ExperimentKind  # noqa: E402
from hil.identify.frf import analytic  # noqa: E402
from hil.identify.pipeline import identify  # noqa: E402
from hil.identify.record import read_records  # noqa: E402
from hil.identify.runner import rig_seconds, run_experiments  # noqa: E402
from observer.params import PlantParams  # noqa: E402

# the guess: every parameter 30-50 % off the truth, in both directions
GUESS = {"J_m": 1.4, "J_l": 0.65, "D": 1.5, "k1": 0.66, "k2": 1.5, "f_v": 1.5, "f_c": 0.67, "mu_k": 0.7,
         "alpha": 1.4, "beta": 1.4}
TARGET = {"J_m": 0.02, "J_l": 0.02, "k1": 0.02, "f_c": 0.01, "f_v": 0.05, "D": 0.10, "k2": 0.15}


def with_truth(cfg: Config, truth: PlantParams, noise: float = 0.0, seed: int = 1) -> Config:
    """``cfg`` with the emulated plant ``truth`` and a guess 30–50 % off as its ``plant:``."""
    guess = dataclasses.replace(truth, **{k: getattr(truth, k) * f for k, f in GUESS.items()})
    guess = dataclasses.replace(guess, mu_k=min(0.95, guess.mu_k))
    emu = dataclasses.replace(cfg.emulator, plant=tuple((k, float(getattr(truth, k))) for k in PLANT_KEYS),
                              torque_noise=noise, seed=seed)
    return dataclasses.replace(cfg, plant=guess, emulator=emu)


def identify_case(cfg: Config) -> dict:  # type: ignore[type-arg]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        t0 = time.perf_counter()
        outcomes = run_experiments(cfg, tuple(ExperimentKind), out, "")
        wall_exp = time.perf_counter() - t0
        if any(o.result.reason.name != "COMPLETED" for o in outcomes):
            return {"stopped": [o.result.message for o in outcomes]}
        recs = read_records(sorted(out.glob("*.mcap")), cfg)
        t1 = time.perf_counter()
        res = identify(cfg, recs)
        wall_fit = time.perf_counter() - t1
    truth = emulated_plant(cfg)
    fa, fr = analytic(truth)
    return {"truth": {k: getattr(truth, k) for k in PLANT_KEYS},
            "written": {k: [e.value, e.low, e.high, e.relative] for k, e in res.written.items()},
            "kept": res.kept, "verdicts": [(v.name, v.determined, v.reason) for v in res.verdicts],
            "identified": {k: getattr(res.identified, k) for k in PLANT_KEYS},
            "frf": {"anti": res.features.anti_resonance, "res": res.features.resonance, "j_total": res.features.j_total,
                    "true_anti": fa, "true_res": fr, "bin": float(res.frf.f[1] - res.frf.f[0]),
                    "coh_motor_min": float(res.frf.coherence_motor.min()),
                    "coh_motor_min_away": float(res.frf.coherence_motor[np.abs(res.frf.f - fa) > 0.1 * fa].min()),
                    "coh_load_min": float(res.frf.coherence_load.min()),
                    "load_coherent_to": _coherent_to(res.frf.f, res.frf.coherence_load),
                    "load_counts_there": _counts_per_line(cfg, res.frf, _coherent_to(res.frf.f, res.frf.coherence_load))},
            "validation": None if res.validation is None else [res.validation.fit_motor, res.validation.fit_load,
                                                                 res.validation.horizon],
            "rig_s": rig_seconds(cfg, tuple(ExperimentKind)), "experiments_wall_s": wall_exp, "fit_wall_s": wall_fit,
            "fit_cpu_s": res.cpu_s, "greybox_rms_counts": res.greybox.rms_counts}


def _coherent_to(f: np.ndarray, coherence: np.ndarray, level: float = 0.9) -> float:
    """The highest line up to which every line's coherence is at least ``level`` [Hz]."""
    bad = np.flatnonzero(coherence < level)
    return float(f[-1] if bad.size == 0 else f[max(bad[0] - 1, 0)])


def _counts_per_line(cfg: Config, fr, f: float) -> float:  # type: ignore[no-untyped-def]
    """The load encoder's response to one line of the multisine at ``f`` [counts]."""
    i = int(np.argmin(np.abs(fr.f - f)))
    per_line = cfg.identify.frf.amplitude * math.sqrt(2.0 / fr.f.shape[0])
    return float(abs(fr.load[i]) * per_line * counts_per_rad(cfg.encoder.resolution))


def plants() -> dict[str, PlantParams]:
    soft = load_config(ROOT / "configs" / "soft_shaft.yaml").plant
    p300 = dataclasses.replace(soft, k1=2900.0, D=0.05)  # resonance sqrt(k1 (1/J_m + 1/J_l))/2pi = 299 Hz
    return {"soft_shaft": soft, "resonance_300Hz": p300}


def _err(case: dict, key: str) -> str:  # type: ignore[type-arg]
    if key in case["written"]:
        return f"{100 * (case['written'][key][0] / case['truth'][key] - 1):+.3f}"
    return "kept"


def recovery(workers: int) -> list[dict]:  # type: ignore[type-arg]
    base = load_config(ROOT / "configs" / "soft_shaft.yaml")
    jobs = []
    for name, p in plants().items():
        for s in (0.5, 1.0, 1.5):
            jobs.append((f"{name} friction x{s:g}", with_truth(base, dataclasses.replace(p, f_c=p.f_c * s,
                                                                                        f_v=p.f_v * s))))
    with ProcessPoolExecutor(workers) as ex:
        cases = list(ex.map(identify_case, [c for _n, c in jobs]))
    keys = ("J_m", "J_l", "k1", "f_c", "f_v", "D", "k2", "mu_k", "alpha", "beta", "theta_B")
    print("\n## Recovery (error in %, 'kept': not written, kept at the configured guess)\n")
    print("| case | " + " | ".join(keys) + " | validation fit m / l % | fit CPU s |")
    print("|---|" + "---|" * (len(keys) + 2))
    for (n, _c), case in zip(jobs, cases, strict=True):
        if "stopped" in case:
            print(f"| {n} | stopped: {case['stopped']} |")
            continue
        v = case["validation"]
        print(f"| {n} | " + " | ".join(_err(case, k) for k in keys)
              + f" | {v[0]:.2f} / {v[1]:.2f} ({1e3 * v[2]:.0f} ms) | {case['fit_cpu_s']:.1f} |")
    print("\ntargets: " + ", ".join(f"{k} {100 * t:g} %" for k, t in TARGET.items()))
    print("\n## FRF features (Hz), coherence\n")
    print("| case | anti-resonance (true) | resonance (true) | max(2 %, bin) met | coherence motor min / beyond ±10 % of "
          "the anti-resonance | load min | load >= 0.9 up to (its response there) |")
    print("|---|---|---|---|---|---|---|")
    for (n, _c), case in zip(jobs, cases, strict=True):
        if "stopped" in case:
            continue
        f = case["frf"]
        ok = [x is not None and abs(x - t) <= max(0.02 * t, f["bin"]) for x, t in ((f["anti"], f["true_anti"]),
                                                                                   (f["res"], f["true_res"]))]
        print(f"| {n} | {f['anti'] or float('nan'):.2f} ({f['true_anti']:.2f}) | {f['res'] or float('nan'):.2f} "
              f"({f['true_res']:.2f}) | {'/'.join('yes' if o else 'no' for o in ok)} | {f['coh_motor_min']:.3f} / "
              f"{f['coh_motor_min_away']:.3f} | {f['coh_load_min']:.3f} | {f['load_coherent_to']:g} Hz "
              f"({f['load_counts_there']:.2f} counts a line) |")
    c0 = next(c for c in cases if "stopped" not in c)
    print(f"\ntime: {c0['rig_s']:.1f} s of rig time; experiments {c0['experiments_wall_s']:.1f} s wall (lockstep in "
          f"process); fit {c0['fit_wall_s']:.1f} s wall, {c0['fit_cpu_s']:.1f} s CPU "
          f"(all cases: fit CPU {min(c['fit_cpu_s'] for c in cases if 'stopped' not in c):.1f}–"
          f"{max(c['fit_cpu_s'] for c in cases if 'stopped' not in c):.1f} s)")
    return cases


def coverage(seeds: int, workers: int, noise: float) -> None:
    base = load_config(ROOT / "configs" / "soft_shaft.yaml")
    truth = base.plant
    cfgs = [with_truth(base, truth, noise=noise, seed=s) for s in range(1, seeds + 1)]
    with ProcessPoolExecutor(workers) as ex:
        cases = list(ex.map(identify_case, cfgs))
    print(f"\n## Coverage: {seeds} seeds, emulator.torque_noise {noise:g} N m, 2^23 counts/rev\n")
    print("| parameter | written in | 95 % interval contains the truth | median |error| % | median ±interval % |")
    print("|---|---|---|---|---|")
    for k in ("J_m", "J_l", "k1", "D", "k2", "f_c", "f_v", "mu_k", "alpha", "beta"):
        got = [c["written"][k] for c in cases if "written" in c and k in c["written"]]
        hits = sum(lo <= getattr(truth, k) <= hi for _v, lo, hi, _r in got)
        errs = [abs(v / getattr(truth, k) - 1) * 100 for v, *_ in got]
        rels = [r * 100 for *_x, r in got]
        print(f"| {k} | {len(got)}/{seeds} | {hits}/{len(got)} | {statistics.median(errs) if errs else math.nan:.3g} | "
              f"{statistics.median(rels) if rels else math.nan:.3g} |")


def closure_case(args: tuple[Config, PlantParams]) -> dict:  # type: ignore[type-arg]
    from hil.study.inprocess import run_lockstep

    cfg, truth = args
    case = identify_case(cfg)
    if "stopped" in case:
        return case
    ident = dataclasses.replace(truth, **{k: v for k, v in case["identified"].items()})
    emulated = cfg
    out = {}
    nominal = load_config(ROOT / "configs" / "accelerometer_soft.yaml").plant
    for label, model in (("identified", ident), ("true", truth), ("nominal", nominal)):
        r = run_lockstep(dataclasses.replace(cfg, plant=model), emulated)
        out[label] = r.rmse_true
    case["closure"] = out
    return case


def closure(n: int, workers: int) -> None:
    base = load_config(ROOT / "configs" / "accelerometer_soft.yaml")
    rng = np.random.default_rng(27)
    jobs = []
    for _ in range(n):
        f = rng.uniform(0.5, 1.5, 2)
        k = rng.uniform(0.8, 1.2, 2)
        p = base.plant
        truth = dataclasses.replace(p, f_c=p.f_c * f[0], f_v=p.f_v * f[1], k1=p.k1 * k[0], J_l=p.J_l * k[1])
        cfg = with_truth(base, truth)
        cfg = dataclasses.replace(cfg, plant=p)  # the configured plant is the nominal one (the study's model)
        jobs.append((cfg, truth))
    with ProcessPoolExecutor(workers) as ex:
        cases = list(ex.map(closure_case, jobs))
    print(f"\n## Closure: {n} plants, f_c, f_v x U(0.5, 1.5), k1, J_l x U(0.8, 1.2); accelerometer_soft.yaml, 10 s "
          "lockstep, RMSE against the true link angle [rad]\n")
    print("| plant | link identified | link true | ratio | proposed identified | proposed nominal | nominal/identified |")
    print("|---|---|---|---|---|---|---|")
    ratios, gains = [], []
    for i, c in enumerate(cases):
        if "closure" not in c:
            print(f"| {i} | stopped |")
            continue
        cl = c["closure"]
        r = cl["identified"]["link"] / cl["true"]["link"]
        g = cl["nominal"]["proposed"] / cl["identified"]["proposed"]
        ratios.append(r)
        gains.append(g)
        print(f"| {i} | {cl['identified']['link']:.3e} | {cl['true']['link']:.3e} | {r:.3f} | "
              f"{cl['identified']['proposed']:.3e} | {cl['nominal']['proposed']:.3e} | {g:.1f} |")
    if ratios:
        print(f"\nlink identified/true: max {max(ratios):.3f}, median {statistics.median(ratios):.3f} (target <= 1.5); "
              f"proposed nominal/identified: median {statistics.median(gains):.1f} (target >= 3)")


def table1() -> None:
    base = load_config(ROOT / "configs" / "paper.yaml")
    case = identify_case(with_truth(base, base.plant))
    print("\n## Table 1 (configs/paper.yaml's plant), identifiability\n")
    for name, ok, why in case["verdicts"]:
        print(f"- {name}: {'determined' if ok else 'NOT determined'} — {why}")
    print("\nwritten: " + ", ".join(f"{k} {_err(case, k)} %" for k in case["written"]))
    print("kept: " + ", ".join(case["kept"]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--part", default="recovery,coverage,closure,table1")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--plants", type=int, default=10)
    ap.add_argument("--noise", type=float, default=0.02, help="emulator.torque_noise of the coverage seeds [N m]")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    parts = args.part.split(",")
    t0 = time.perf_counter()
    if "recovery" in parts:
        recovery(args.workers)
    if "coverage" in parts:
        coverage(args.seeds, args.workers, args.noise)
    if "closure" in parts:
        closure(args.plants, args.workers)
    if "table1" in parts:
        table1()
    print(f"\nbench/identify.py: {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
