r"""Observer gain design: one entry point over the four methods.

=========== ==========================================================================================
method      what it solves (details in the module named)
=========== ==========================================================================================
PAPER       LMI (9) as printed with γ of (10), L = P⁻¹Cᵀ/(2ε)                  (:mod:`observer.lmi_paper`)
HINF        LMI (15) minimising κ, same γ and ε                                  (:mod:`observer.lmi_paper`)
STRUCTURED  slope-bounded vertex LMIs, Y = PL free, decay target, per-sample gain bound
                                                                                 (:mod:`observer.lmi_structured`);
            with ``noise``: minimising an H∞ bound from acceleration noise   (:mod:`observer.lmi_noise`)
CERTIFY     common Lyapunov P for a given L on the same vertex model             (:mod:`observer.lmi_structured`)
=========== ==========================================================================================

Every result carries a float64 certificate (:mod:`observer.certificate`); a solver's status alone is never
trusted. For Table 1, PAPER and HINF fail their necessary condition (min over Cv = 0, ω of |(jωI−A)v|/|v| ≈ 1.0
against γ ≈ 1.9e9) and raise :class:`ObserverDesignError` before any solve.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from observer.certificate import Certificate, DesignMethod, DesignResult
from observer.errors import ConfigError, ObserverDesignError
from observer.lipschitz import paper_gamma
from observer.lmi_noise import design_structured_noise, vertex_hinf_norms
from observer.lmi_paper import design_lipschitz, kernel_margin
from observer.lmi_structured import Scaling, certify_gain, default_scaling, design_structured
from observer.model import system_matrices
from observer.params import PlantParams

__all__ = [
    "Certificate",
    "DesignMethod",
    "DesignResult",
    "Scaling",
    "certify_gain",
    "default_scaling",
    "design",
    "design_lipschitz",
    "kernel_margin",
]


def design(params: PlantParams, method: DesignMethod, *, epsilon: float = 1e-6, rate: float = 1000.0,
           gain: Sequence[float] | None = None, noise: bool = False) -> DesignResult:
    """Design (or certify) the observer gain for the joint.

    Parameters
    ----------
    params : PlantParams
    method : DesignMethod
    epsilon : float
        ε of (8), (9), (15) (PAPER, HINF).
    rate : float
        Observer loop rate [Hz] (STRUCTURED: decay target and gain bound; CERTIFY: numerical scaling only).
    gain : sequence of 4 floats, optional
        L [1/s, 1/s², 1/s, 1/s²] to certify (CERTIFY only, required there).
    noise : bool
        STRUCTURED: minimise the H∞ bound from link-acceleration noise to the link-angle error
        (:mod:`observer.lmi_noise`); CERTIFY: also give each vertex's exact H∞ norm of that channel.

    Raises
    ------
    ObserverDesignError
        Infeasible, or not certified in float64.
    ConfigError
        CERTIFY without a 4-entry finite gain.
    """
    if method is DesignMethod.PAPER or method is DesignMethod.HINF:
        a, _, c, yd = system_matrices(params)
        return design_lipschitz(a, c, paper_gamma(params), method, epsilon=epsilon,
                                yd=yd if method is DesignMethod.HINF else None)
    if method is DesignMethod.STRUCTURED and noise:
        res, cert = design_structured_noise(params, rate=rate)
        return dataclasses.replace(res, noise_bound=cert.bound, noise_norms=cert.vertex_norms)
    if method is DesignMethod.STRUCTURED:
        return design_structured(params, rate=rate)
    if method is DesignMethod.CERTIFY:
        if gain is None:
            raise ConfigError("certify needs a gain L1,L2,L3,L4")
        values = [float(v) for v in gain]
        if len(values) != 4 or not all(math.isfinite(v) for v in values):
            raise ConfigError(f"gain must be 4 finite numbers [1/s, 1/s^2, 1/s, 1/s^2], got {list(gain)!r}")
        res = certify_gain(params, np.array(values), rate=rate)
        return dataclasses.replace(res, noise_norms=vertex_hinf_norms(params, np.array(values))) if noise else res
    raise ObserverDesignError(f"unknown design method {method!r}")
