"""A straightforward numpy version of :class:`observer.discrete.implicit.ImplicitObserver` (proposed variant).

Same algorithm, written with arrays and ``numpy.linalg.solve``. It exists as the comparison in
``bench/observer_step.py`` and as a second implementation the tests check the unrolled one against; the HIL loop
and replay use the unrolled one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from observer import model
from observer.discrete.base import Estimate
from observer.model import FloatArray
from observer.params import PlantParams

_C = np.array([1.0 / 3.0, 1.0])
_A = np.array([[5.0 / 12.0, -1.0 / 12.0], [3.0 / 4.0, 1.0 / 4.0]])


class NumpyObserver:
    """Observer (7), proposed variant, with numpy arrays (see ``implicit`` for the equations)."""

    def __init__(self, params: PlantParams, gain: Sequence[float], dt: float) -> None:
        self.name = "proposed-numpy"
        self._p = params
        self._h = float(dt)
        self._l = np.asarray(gain, dtype=float)
        self._x: FloatArray = np.zeros(4)

    def reset(self, x0: Sequence[float]) -> None:
        """Start from x0 = [θl, ωl, θm, ωm]."""
        self._x = np.asarray(x0, dtype=float).copy()

    def step(self, theta_m: float, acc_l: float, tau: float) -> Estimate:
        """One step; same semantics as the unrolled observer."""
        p, h = self._p, self._h
        x = self._x
        v = x[1] + h * acc_l
        tl = x[0] + h * v
        s = _C * h
        tl_s = x[0] + (v - 0.5 * h * acc_l) * s + 0.5 * acc_l * s * s
        wl_s = v - 0.5 * h * acc_l + acc_l * s
        z = acc_l * s
        for _ in range(8):
            tm_s = x[2] + h * (_C * x[3] + _A @ z)
            wm_s = x[3] + z
            delta = tm_s - tl_s
            g = np.array([(p.D * (wl_s[j] - wm_s[j]) - model.stiffness(p, float(delta[j]))
                           - model.psi(p, float(wm_s[j])) + tau) / p.J_m for j in range(2)])
            g_th = np.array([-model.stiffness_slope(p, float(delta[j])) / p.J_m for j in range(2)])
            g_w = np.array([-(p.D + model.friction_slope(p, float(wm_s[j]))) / p.J_m for j in range(2)])
            jac = np.eye(2) - h * _A @ (np.diag(g_th) @ (h * _A) + np.diag(g_w))
            dz = np.linalg.solve(jac, z - h * _A @ g)
            z = z - dz
            if np.sum(np.abs(dz)) <= 1e-12 * (1.0 + abs(x[3])):
                break
        tm = x[2] + h * (x[3] + _A[1] @ z)
        pred = np.array([tl, v, tm, x[3] + z[1]])
        e = (theta_m - tm) / (1.0 + h * self._l[2])
        self._x = pred + h * self._l * e
        return Estimate(float(self._x[0]), float(self._x[1] + 0.5 * h * acc_l), float(self._x[2]),
                        float(self._x[3]))
