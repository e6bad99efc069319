"""``hil design``: design or certify the observer gain for a configuration.

``hil design --config FILE --method paper|hinf|structured|certify [--gain L1,L2,L3,L4] [--noise] [--json]``

Prints the gain (SI: 1/s, 1/s², 1/s, 1/s²), the certificate margin and eig(A − LC), or the infeasibility reason.
``--noise``: structured minimises the H∞ bound γ from link-acceleration noise to the link-angle error and prints
it, certify prints each vertex's exact H∞ norm of that channel, hinf the noise its κ is for; with
``sensors.accelerometer`` configured, the noise at the observers' input σ_ā and the bound γσ_ā on the RMS of the
link-angle error it causes.
Exit 0 certified, 1 infeasible / not certified, 2 bad input (config or ``--gain``).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from drivers.units import parse_number
from hil.cli.commands import help_of
from hil.config import load_config, with_plant_file
from hil.config.sensors import observer_noise_std
from observer.design import DesignMethod, DesignResult, design
from observer.errors import ConfigError, ObserverDesignError
from observer.model import system_matrices
from observer.params import PlantParams

_UNITS = ("1/s", "1/s^2", "1/s", "1/s^2")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``design`` on the ``hil`` sub-command parser."""
    p = sub.add_parser("design", help=help_of("design"),
                       description=__doc__)
    p.add_argument("--config", required=True, help="YAML configuration file")
    p.add_argument("--plant", metavar="FILE",
                   help="merge FILE's plant: over the configuration's (e.g. hil identify's identified.yaml)")
    p.add_argument("--method", required=True, choices=[m.name.lower() for m in DesignMethod])
    p.add_argument("--gain", default=None, help="L1,L2,L3,L4 in SI units (certify; default: the config's gain)")
    p.add_argument("--noise", action="store_true",
                   help="structured: minimise the H-infinity bound from acceleration noise to the link angle; "
                        "certify/hinf: report it, with the configured accelerometer's noise")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def parse_gain(text: str) -> tuple[float, float, float, float]:
    """``"324.77,302.86,160.21,667.88"`` → 4 finite floats, else a one-line :class:`ConfigError`."""
    parts = [s.strip() for s in text.split(",")]
    if len(parts) != 4:
        raise ConfigError(f"--gain: expected 4 comma-separated numbers L1,L2,L3,L4, got {len(parts)} in {text!r}")
    out = []
    for i, s in enumerate(parts):
        try:
            out.append(parse_number(s))
        except ValueError as exc:
            raise ConfigError(f"--gain: entry {i + 1} {exc}") from None
    return (out[0], out[1], out[2], out[3])


def _nominal_eigs(p: PlantParams, gain: tuple[float, ...]) -> list[complex]:
    a, _, c, _ = system_matrices(p)
    ev = np.linalg.eigvals(a - np.asarray(gain).reshape(-1, 1) @ c)
    return sorted((complex(z) for z in ev), key=lambda z: z.real)


def _fmt(z: complex) -> str:
    return f"{z.real:.6g}" if z.imag == 0 else f"{z.real:.6g}{z.imag:+.6g}j"


def _report(res: DesignResult, eigs: list[complex]) -> str:
    cert = res.certificate
    lines = [
        f"method      {res.method.name.lower()}",
        "gain L      " + ", ".join(f"{g:.6g} {u}" for g, u in zip(res.gain, _UNITS, strict=True)),
        f"solver      {res.solver} (status {res.status}; not trusted, checked in float64)",
        f"certified   {'yes' if cert.certified else 'no'}",
        f"margin      {cert.margin:.6g}" + (" 1/s (certified decay rate)" if res.kappa is None else ""),
        "eig(A-LC)   " + ", ".join(_fmt(z) for z in eigs) + "  1/s",
    ]
    if res.kappa is not None:
        lines.append(f"kappa       {res.kappa:.6g}")
    if len(cert.closed_loop_eigenvalues) > 1:
        for i, ev in enumerate(cert.closed_loop_eigenvalues):
            lines.append(f"vertex {i + 1}    " + ", ".join(_fmt(z) for z in ev) + "  1/s")
    return "\n".join(lines)


def _noise_lines(res: DesignResult, sigma: float | None) -> list[str]:
    lines = []
    if sigma is not None:
        lines.append(f"noise       sigma_a = {sigma:.6g} rad/s^2 per sample at the observers' input "
                     "(sensors.accelerometer, its low-pass inverted)")
    if res.noise_bound is not None:
        lines.append(f"noise bound gamma = {res.noise_bound:.6g} s^2 (link-angle error per link-acceleration noise, "
                     "RMS gain, every slope vertex; certified in float64)")
        if sigma is not None:
            lines.append(f"            RMS link-angle error from that noise <= gamma*sigma_a = "
                         f"{res.noise_bound * sigma:.4g} rad")
    if res.noise_norms:
        lines.append("vertex H-infinity norms (exact) " + ", ".join(f"{v:.4g}" for v in res.noise_norms) + " s^2")
    if res.kappa is not None and sigma is not None:
        lines.append(f"            kappa*sigma_a = {res.kappa * sigma:.4g} (LMI (15), paper coordinates)")
    return lines


def run(args: argparse.Namespace) -> int:
    method = DesignMethod[str(args.method).upper()]
    gain: tuple[float, float, float, float] | None = None
    if args.gain is not None:
        if method is not DesignMethod.CERTIFY:
            raise ConfigError("--gain: only used with --method certify")
        gain = parse_gain(args.gain)
    cfg = load_config(args.config)
    if args.plant is not None:
        cfg = with_plant_file(cfg, args.plant)
    if method is DesignMethod.CERTIFY and gain is None:
        gain = cfg.observer.gain
    acc = cfg.sensors.accelerometer
    sigma = observer_noise_std(acc, cfg.loop.rate)[1] if args.noise and acc is not None else None
    if args.noise and method is DesignMethod.PAPER:
        raise ConfigError("--noise: not with --method paper (LMI (9) has no noise channel; hinf is (15))")
    try:
        res = design(cfg.plant, method, epsilon=cfg.observer.epsilon, rate=cfg.loop.rate, gain=gain,
                     noise=args.noise)
    except ObserverDesignError as exc:
        if sigma is not None:
            exc.args = (f"{exc} (the configured accelerometer's noise: sigma_a = {sigma:.4g} rad/s^2 per sample)",)
        if not args.json:
            raise
        print(json.dumps({"method": method.name.lower(), "gain": list(gain) if gain else None,
                          "certified": False, "margin": None, "eigenvalues": None, "reason": str(exc)}))
        print(f"hil design: {exc}", file=sys.stderr)
        return 1
    eigs = _nominal_eigs(cfg.plant, res.gain)
    if args.json:
        cert = res.certificate
        print(json.dumps({
            "method": method.name.lower(),
            "gain": list(res.gain),
            "certified": cert.certified,
            "margin": cert.margin,
            "eigenvalues": [[z.real, z.imag] for z in eigs],
            "vertex_eigenvalues": [[[z.real, z.imag] for z in ev] for ev in cert.closed_loop_eigenvalues],
            "solver": res.solver,
            "status": res.status,
            "decay_rate": res.decay_rate,
            "kappa": res.kappa,
            "noise_bound": res.noise_bound,
            "noise_vertex_norms": list(res.noise_norms),
            "noise_sigma": sigma,
            "config": args.config,
        }))
    else:
        print("\n".join([_report(res, eigs), *(_noise_lines(res, sigma) if args.noise else [])]))
    return 0 if res.certificate.certified else 1
