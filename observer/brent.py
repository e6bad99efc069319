r"""The minimum of a scalar function on an interval: Brent's method (golden section with parabolic steps).

This is scipy's ``minimize_scalar(method="bounded")`` (``scipy.optimize._optimize._minimize_scalar_bounded``,
after Forsythe, Malcolm and Moler's FMIN), operation for operation, so that it returns the same float. It is here
because :func:`observer.lipschitz.slope_bounds` runs at every ``hil run`` start, and importing scipy.optimize
(with scipy.sparse, scipy.spatial, scipy.linalg …) took 0.25–0.4 s of that start for this one call.

Each step either fits a parabola through the three best points and moves to its vertex, when that lies inside
the bracket [a, b] and moves less than half the step before last, or takes a golden-section step

.. math:: x = x_f + \tfrac{3-\sqrt5}{2}\,(b - x_f) \quad\text{or}\quad x = x_f + \tfrac{3-\sqrt5}{2}\,(a - x_f)

into the larger part of the bracket, never closer than ``tol1`` to the best point; it stops when
:math:`|x_f - m| \le 2\,\mathrm{tol1} - (b-a)/2`, with :math:`m = (a+b)/2` and
:math:`\mathrm{tol1} = \sqrt{2.2\cdot10^{-16}}\,|x_f| + x_{atol}/3`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

_SQRT_EPS = math.sqrt(2.2e-16)
_GOLDEN = 0.5 * (3.0 - math.sqrt(5.0))


def _sign_or_one(x: float) -> float:
    """np.sign(x) + (x == 0): ±1, and 1 for 0."""
    return (1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0) + (x == 0.0)


def bounded_minimum(f: Callable[[float], float], lo: float, hi: float, xatol: float = 1e-5,
                    maxiter: int = 500) -> float:
    """The ``x`` in [lo, hi] that Brent's method finds for the minimum of ``f`` (see the module docstring);
    ``scipy.optimize.minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": xatol}).x``."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ValueError(f"bounded_minimum: need finite lo <= hi, got [{lo}, {hi}]")
    a, b = lo, hi
    fulc = a + _GOLDEN * (b - a)
    nfc = xf = fulc
    rat = e = 0.0
    fx = f(xf)
    num = 1
    ffulc = fnfc = fx
    xm = 0.5 * (a + b)
    tol1 = _SQRT_EPS * abs(xf) + xatol / 3.0
    tol2 = 2.0 * tol1
    while abs(xf - xm) > (tol2 - 0.5 * (b - a)):
        golden = True
        if abs(e) > tol1:  # a parabola through the three best points
            golden = False
            r = (xf - nfc) * (fx - ffulc)
            q = (xf - fulc) * (fx - fnfc)
            p = (xf - fulc) * q - (xf - nfc) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r = e
            e = rat
            if abs(p) < abs(0.5 * q * r) and p > q * (a - xf) and p < q * (b - xf):
                rat = (p + 0.0) / q
                x = xf + rat
                if (x - a) < tol2 or (b - x) < tol2:
                    rat = tol1 * _sign_or_one(xm - xf)
            else:
                golden = True
        if golden:
            e = a - xf if xf >= xm else b - xf
            rat = _GOLDEN * e
        x = xf + _sign_or_one(rat) * max(abs(rat), tol1)
        fu = f(x)
        num += 1
        if fu <= fx:
            if x >= xf:
                a = xf
            else:
                b = xf
            fulc, ffulc = nfc, fnfc
            nfc, fnfc = xf, fx
            xf, fx = x, fu
        else:
            if x < xf:
                a = x
            else:
                b = x
            if fu <= fnfc or nfc == xf:
                fulc, ffulc = nfc, fnfc
                nfc, fnfc = x, fu
            elif fu <= ffulc or fulc == xf or fulc == nfc:  # noqa: SIM109 - ==, as scipy (NaN is not NaN)
                fulc, ffulc = x, fu
        xm = 0.5 * (a + b)
        tol1 = _SQRT_EPS * abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        if num >= maxiter:
            break
    return xf
