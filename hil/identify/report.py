"""What ``hil identify`` writes: ``identified.yaml`` (a ``plant:`` section, units, intervals as comments),
``report.json`` (every number), ``report.md`` with its plots. Each file is written whole to a temporary name and
renamed, so a failure leaves no half-written file; ``identified.yaml`` only when the fit converged."""

from __future__ import annotations

import datetime
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from drivers.units import SI_UNITS
from hil.config import PLANT_KEYS
from hil.identify.frf import analytic
from hil.identify.pipeline import HORIZON_EFOLDS, VALIDATION_SEGMENT, Identification
from observer.params import PlantParams


def _atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def identified_yaml(res: Identification, source: str, logs: list[str]) -> str:
    """The ``plant:`` section of the keys the records determined (``--plant`` merges it over a config)."""
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    lines = [f"# hil identify: {source}, {stamp}", f"# from: {', '.join(logs)}",
             "# Merge over a configuration with --plant (hil run, hil design, hil replay). Only what the records",
             "# determined is here; the rest stays as the configuration says (see report.md).", "plant:"]
    for key in PLANT_KEYS:
        e = res.written.get(key)
        if e is None:
            continue
        dim = PLANT_KEYS[key][0]
        unit = "" if dim == "dimensionless" else f" {SI_UNITS[dim]}"
        value = f"{e.value!r}{unit}"
        lines.append(f"  {key}: {value:<28s} # 95 %: [{e.low:.6g}, {e.high:.6g}] (±{100 * e.relative:.2g} %)")
    if res.kept:
        lines.append("# kept at the configured value (not determined by these records):")
        for key, why in res.kept.items():
            lines.append(f"#   {key}: {why}")
    return "\n".join(lines) + "\n"


def _p(p: PlantParams) -> dict[str, float]:
    return {k: float(getattr(p, k)) for k in PLANT_KEYS}


def report_json(res: Identification, extra: dict[str, Any]) -> dict[str, Any]:
    fr, ft, gb, ff = res.frf, res.features, res.greybox, res.friction
    out: dict[str, Any] = {
        "prior": _p(res.prior), "identified": _p(res.identified),
        "written": {k: {"value": e.value, "se": e.se, "low": e.low, "high": e.high, "relative_95": e.relative}
                    for k, e in res.written.items()},
        "kept": res.kept,
        "verdicts": [{"parameter": v.name, "determined": v.determined, "reason": v.reason} for v in res.verdicts],
        "friction": {"speed_rad_s": ff.map.speed.tolist(), "torque_nm": ff.map.torque.tolist(),
                     "se_nm": ff.map.se.tolist(), "ripple_rad_s": ff.map.ripple.tolist(),
                     "vibrating": ff.map.vibrating.tolist(), "residual_nm": ff.residuals.tolist(),
                     "rms_nm": ff.rms, "converged": ff.converged, "starts": ff.starts},
        "frf": {"lines_hz": fr.f.tolist(), "periods": fr.periods, "periods_left_out": list(fr.dropped),
                "coherence_motor_min": float(fr.coherence_motor.min()),
                "coherence_load_min": float(fr.coherence_load.min()),
                "j_total": ft.j_total, "damping_nms": ft.damping, "anti_resonance_hz": ft.anti_resonance,
                "resonance_hz": ft.resonance, "nyquist_hz": ft.nyquist, "j_m": ft.j_m, "j_l": ft.j_l, "k1": ft.k1,
                "identified_model_hz": dict(zip(("anti_resonance", "resonance"), analytic(res.identified),
                                                strict=True))},
        "greybox": {"free": list(gb.free), "rms_counts": gb.rms_counts, "segments": gb.segments,
                    "samples": gb.samples, "starts": gb.starts, "converged": gb.converged, "message": gb.message,
                    "cpu_s": gb.cpu_s},
        "validation": None if res.validation is None else {
            "fit_percent_motor": res.validation.fit_motor, "fit_percent_load": res.validation.fit_load,
            "configured_fit_percent_motor": res.validation.prior_fit_motor,
            "configured_fit_percent_load": res.validation.prior_fit_load,
            "horizon_s": res.validation.horizon, "divergence_per_s": res.validation.divergence},
        "cpu_s": res.cpu_s,
    }
    out.update(extra)
    return out


def report_md(res: Identification, rep: dict[str, Any], plots: list[Path]) -> str:
    lines = ["# hil identify", ""]
    lines += ["## Parameters", "", "| key | configured | identified | 95 % interval | written |", "|---|---|---|---|---|"]
    for key in PLANT_KEYS:
        prior = getattr(res.prior, key)
        e = res.written.get(key)
        if e is not None:
            lines.append(f"| {key} | {prior:.6g} | {e.value:.6g} | [{e.low:.6g}, {e.high:.6g}] (±{100 * e.relative:.2g} %) "
                         "| yes |")
        elif key in res.kept:
            lines.append(f"| {key} | {prior:.6g} | — | — | no: {res.kept[key]} |")
    lines += ["", "## Identifiability", ""]
    for v in res.verdicts:
        lines.append(f"- **{v.name}**: {'determined' if v.determined else 'NOT determined'} — {v.reason}")
    ff = res.friction
    lines += ["", "## Friction map", "",
              f"{ff.map.speed.shape[0]} plateaus, {int(ff.map.vibrating.sum())} left out (the motor's speed vibrated: "
              f"ripple above the limit); fit RMS {ff.rms:.3g} N m over the others, {ff.starts} starts.", ""]
    ft = res.features
    a_id, r_id = analytic(res.identified)
    lines += ["## Frequency response", "",
              f"{res.frf.periods} periods averaged"
              + (f" ({len(res.frf.dropped)} left out: the motor's speed left the drift's side of zero)"
                 if res.frf.dropped else "")
              + f", {res.frf.f.shape[0]} lines {res.frf.f[0]:g}–{res.frf.f[-1]:g} Hz; "
              f"minimum coherence motor {res.frf.coherence_motor.min():.3f}, load {res.frf.coherence_load.min():.3f}.",
              f"Mass line J_m + J_l = {ft.j_total:.5g} kg m^2."]
    if ft.anti_resonance is not None:
        lines.append(f"From the FRF: anti-resonance {ft.anti_resonance:.4g} Hz, resonance {ft.resonance:.4g} Hz "
                     f"(the identified model: {a_id:.4g} Hz and {r_id:.4g} Hz).")
    else:
        lines.append(f"No resonance below Nyquist ({ft.nyquist:g} Hz); the identified model's is at {r_id:.4g} Hz.")
    gb = res.greybox
    lines += ["", "## Grey-box fit", "",
              f"Free: {', '.join(gb.free)}; {gb.segments} segments, {gb.samples} samples; residual {gb.rms_counts:.3g} "
              f"counts RMS; {gb.starts} starts; {gb.cpu_s:.1f} s CPU ({gb.message})."]
    if res.validation is not None:
        val = res.validation
        lines += ["", "## Validation record (no fit saw it)", "",
                  f"Fit (NRMSE): motor position {val.fit_motor:.2f} %, load position {val.fit_load:.2f} % with the "
                  f"identified model; {val.prior_fit_motor:.2f} % and {val.prior_fit_load:.2f} % with the configured "
                  f"one. Simulated under the recorded torques in segments of {1e3 * val.horizon:.0f} ms from their "
                  "measured starts"
                  + (f" ({HORIZON_EFOLDS:g}/λ: past the Stribeck peak the open loop diverges at λ = {val.divergence:.3g}/s)."
                     if val.divergence > 0 and val.horizon < VALIDATION_SEGMENT else ".")]
    d = rep.get("design", {})
    lines += ["", "## Observer design on the identified model (hil design --method structured)", ""]
    if d.get("certified"):
        lines.append("Certified: gain L = " + ", ".join(f"{g:.6g}" for g in d["gain"]) + f" (margin {d['margin']:.4g}).")
    else:
        lines.append(f"Not certified: {d.get('reason', 'no design')}")
    lines += ["", *[f"![{p.stem}]({p.name})" for p in plots], ""]
    return "\n".join(lines)


def write_plots(res: Identification, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil.identify.frf import model_response
    from hil.identify.friction import friction_curve

    paths = []
    ff = res.friction
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    w = np.linspace(ff.map.speed.min(), ff.map.speed.max(), 2001)
    use = ~ff.map.vibrating
    ax.plot(ff.map.speed[use], ff.map.torque[use], "o", label="plateaus")
    ax.plot(ff.map.speed[~use], ff.map.torque[~use], "x", color="tab:red", label="left out (vibrating)")
    ax.plot(w, friction_curve(res.identified, w), "-", color="black", lw=1, label="fit")
    ax.set(ylabel="friction torque [N m]", title="Friction map")
    ax.set_xscale("symlog", linthresh=max(1e-3, float(np.abs(ff.map.speed).min())))
    ax.legend()
    ax2.plot(ff.map.speed, ff.residuals, "o")
    ax2.set(xlabel="motor speed [rad/s]", ylabel="residual [N m]")
    for a in (ax, ax2):
        a.grid(True, alpha=0.3)
    paths.append(out / "friction.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fr = res.frf
    hm, hl = model_response(res.identified, res.features.damping, fr.f, fr.dt)
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for h, m, name in ((fr.motor, hm, "motor"), (fr.load, hl, "load")):
        axes[0].loglog(fr.f, np.abs(h), label=f"τm → θ{name[0]} measured")
        axes[0].loglog(fr.f, np.abs(m), "--", label=f"τm → θ{name[0]} identified")
        axes[1].semilogx(fr.f, np.degrees(np.unwrap(np.angle(h))), label=f"θ{name[0]} measured")
        axes[1].semilogx(fr.f, np.degrees(np.unwrap(np.angle(m))), "--", label=f"θ{name[0]} identified")
    axes[2].semilogx(fr.f, fr.coherence_motor, label="motor")
    axes[2].semilogx(fr.f, fr.coherence_load, label="load")
    axes[0].set(ylabel="|H| [rad/(N m)]", title="Frequency response (the friction map's fit taken out)")
    axes[1].set(ylabel="phase [deg]")
    axes[2].set(xlabel="frequency [Hz]", ylabel="coherence γ²", ylim=(0, 1.05))
    for a in axes:
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    paths.append(out / "frf.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    if res.validation is not None:
        v = res.validation
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        for a, y, s, name, f in ((axes[0], v.theta_m, v.sim_m, "motor", v.fit_motor),
                                 (axes[1], v.theta_l, v.sim_l, "load", v.fit_load)):
            a.plot(v.t, y, lw=1.5, label="measured")
            a.plot(v.t, s, "--", lw=1, label=f"simulated (fit {f:.1f} %)")
            a.set(ylabel=f"{name} position [rad]")
            a.grid(True, alpha=0.3)
            a.legend()
        axes[0].set(title="Validation record: measured against the identified model")
        axes[1].set(xlabel="time [s]")
        paths.append(out / "validation.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def write(res: Identification, out: Path, source: str, logs: list[str], extra: dict[str, Any]) -> list[Path]:
    """Write every output into ``out``; returns the paths written."""
    plots = write_plots(res, out)
    rep = report_json(res, extra)
    _atomic(out / "report.json", json.dumps(rep, indent=1, default=_plain))
    _atomic(out / "report.md", report_md(res, rep, plots))
    _atomic(out / "identified.yaml", identified_yaml(res, source, logs))
    return [out / "identified.yaml", out / "report.md", out / "report.json", *plots]


def _plain(obj: object) -> object:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return str(obj)
