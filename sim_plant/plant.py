r"""The emulator's plant: equation (1) with friction (2) and stiffness (3), integrated with error control.

The physics is that of :func:`observer.model.plant_rhs` (the load motor's torque on the link side, optional gravity),
built from the same friction, stiffness and gravity functions as the observer, but on plain floats (at four states
numpy's per-call overhead costs ten times the arithmetic).

Integrator
----------
Table 1 is very stiff (eigenvalues ≈ {0, 0, −2.5e3, −5.8e5} s⁻¹) and the friction slope reaches α·f_c = 7.5 N·m·s/rad
at zero speed, so :meth:`Plant.advance` uses RODAS4 (Hairer & Wanner, *Solving ODEs II*, §IV.7): a 6-stage
Rosenbrock method of order 4, L-stable and stiffly accurate, with an embedded order-3 solution for error control.
With constant torques over the period the system is autonomous, :math:`\dot x = f(x)`, and one step of size h from
:math:`x_0` with the exact Jacobian :math:`J = \partial f/\partial x\,(x_0)` is

.. math::
    \Big(\frac{I}{\gamma h} - J\Big) u_i = f\Big(x_0 + \sum_{j<i} a_{ij} u_j\Big) + \frac{1}{h}\sum_{j<i} c_{ij} u_j,
    \qquad i = 1..6,

:math:`x_1 = x_0 + \sum_{j\le 4} a_{5j} u_j + u_5 + u_6` (stages 5 and 6 are evaluated at the embedded and the final
solution), and the local error estimate is :math:`u_6`. The error is measured per component — both angles, both
speeds, and the shaft deflection δ = θm − θl, which is ~1e-7 rad on Table 1 and must not drown in the angles' error —
against absolute tolerances (:class:`Tolerance`); sub-steps adapt with
:math:`h \leftarrow h\,\min(5, \max(0.2, 0.9\,\mathrm{err}^{-1/4}))` and always end exactly on the period boundary.

Rows 1 and 3 of J are ``[0, 1, 0, 0]`` and ``[0, 0, 0, 1]``, so :math:`(I - \gamma h J)\,u = s` reduces to a 2×2
system in :math:`(u_2, u_4)` with :math:`u_1 = s_1 + \gamma h u_2`, :math:`u_3 = s_3 + \gamma h u_4`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from observer.errors import PlantError
from observer.model import friction, friction_slope, gravity, gravity_slope, stiffness, stiffness_slope
from observer.params import PlantParams

State = tuple[float, float, float, float]

# RODAS4 in the transformed (u) variables, as in Hairer's rodas.f (coefficients of Hairer & Wanner 1996).
_GAMMA = 0.25
_A21 = 1.544
_A31, _A32 = 0.9466785280815826, 0.2557011698983284
_A41, _A42, _A43 = 3.314825187068521, 2.896124015972201, 0.9986419139977817
_A51, _A52, _A53, _A54 = 1.221224509226641, 6.019134481288629, 12.53708332932087, -0.6878860361058950
_C21 = -5.6688
_C31, _C32 = -2.430093356833875, -0.2063599157091915
_C41, _C42, _C43 = -0.1073529058151375, -9.594562251023355, -20.47028614809616
_C51, _C52, _C53, _C54 = 7.496443313967647, -10.24680431464352, -33.99990352819905, 11.70890893206160
_C61, _C62, _C63, _C64, _C65 = (
    8.083246795921522, -7.981132988064893, -31.52159432874371, 16.31930543123136, -6.058818238834054,
)

_SAFETY = 0.9
_FAC_MIN = 0.2
_FAC_MAX = 5.0


@dataclass(frozen=True, slots=True)
class Tolerance:
    """Absolute local-error tolerances of one RODAS4 sub-step.

    Attributes
    ----------
    theta : float
        Link and motor angle [rad].
    deflection : float
        Shaft deflection δ = θm − θl [rad].
    omega : float
        Link and motor speed [rad/s].
    rtol : float
        Relative part, so that multi-turn angles stay above their float64 resolution.
    max_steps : int
        Sub-steps (accepted + rejected) allowed in one :meth:`Plant.advance` before :class:`PlantError`.
    """

    theta: float = 1e-9
    deflection: float = 1e-10
    omega: float = 1e-6
    rtol: float = 1e-14
    max_steps: int = 100_000


def derivatives(p: PlantParams, x: State, tau_m: float, tau_l: float) -> State:
    r"""f(x) of equation (1), the load motor's torque on the link side (= :func:`observer.model.plant_rhs`).

    .. math::
        \dot\theta_l = \omega_l,\quad
        \dot\omega_l = \big(D(\omega_m-\omega_l) + K(\delta) - G(\theta_l) + \tau_l\big)/J_l,\quad
        \dot\theta_m = \omega_m,\quad
        \dot\omega_m = \big(D(\omega_l-\omega_m) - K(\delta) - F_m(\omega_m) + \tau_m\big)/J_m,
        \qquad \delta = \theta_m - \theta_l
    """
    th_l, w_l, th_m, w_m = x
    shaft = p.D * (w_m - w_l) + stiffness(p, th_m - th_l)
    return (
        w_l,
        (shaft - gravity(p, th_l) + tau_l) / p.J_l,
        w_m,
        (-shaft - friction(p, w_m) + tau_m) / p.J_m,
    )


def jacobian_rows(p: PlantParams, x: State) -> tuple[float, float, float, float, float, float, float, float]:
    r"""Rows 2 and 4 of ∂f/∂x (rows 1 and 3 are constant unit rows).

    .. math::
        J_2 = \tfrac{1}{J_l}\big[-K'-G',\; -D,\; K',\; D\big],\qquad
        J_4 = \tfrac{1}{J_m}\big[K',\; D,\; -K',\; -D-F_m'(\omega_m)\big]

    Returns
    -------
    (j21, j22, j23, j24, j41, j42, j43, j44)
    """
    th_l, _w_l, th_m, w_m = x
    dk = stiffness_slope(p, th_m - th_l)
    inv_l = 1.0 / p.J_l
    inv_m = 1.0 / p.J_m
    return (
        -(dk + gravity_slope(p, th_l)) * inv_l,
        -p.D * inv_l,
        dk * inv_l,
        p.D * inv_l,
        dk * inv_m,
        p.D * inv_m,
        -dk * inv_m,
        -(p.D + friction_slope(p, w_m)) * inv_m,
    )


def rodas4_step(p: PlantParams, x: State, h: float, tau_m: float, tau_l: float,
                jac: tuple[float, float, float, float, float, float, float, float] | None = None) -> tuple[State, State]:
    """One RODAS4 step of size ``h`` with constant torques (see the module docstring for the equations).

    Parameters
    ----------
    jac : optional
        :func:`jacobian_rows` at ``x``, when the caller already has it (a retried step reuses it).

    Returns
    -------
    x1 : the order-4 solution at t + h
    err : the local error estimate u6 (x1 minus the embedded order-3 solution)
    """
    j21, j22, j23, j24, j41, j42, j43, j44 = jacobian_rows(p, x) if jac is None else jac
    g = _GAMMA * h
    gg = g * g
    m11 = 1.0 - g * j22 - gg * j21
    m12 = -g * j24 - gg * j23
    m21 = -g * j42 - gg * j41
    m22 = 1.0 - g * j44 - gg * j43
    inv_det = 1.0 / (m11 * m22 - m12 * m21)
    g21, g23, g41, g43 = g * j21, g * j23, g * j41, g * j43
    ih = 1.0 / h

    def solve(r: State) -> State:
        # (I/(γh) − J) u = r  ⇔  (I − γhJ) u = γh r; rows 1 and 3 eliminated.
        s1, s2, s3, s4 = g * r[0], g * r[1], g * r[2], g * r[3]
        b2 = s2 + g21 * s1 + g23 * s3
        b4 = s4 + g41 * s1 + g43 * s3
        u2 = (b2 * m22 - m12 * b4) * inv_det
        u4 = (m11 * b4 - m21 * b2) * inv_det
        return (s1 + g * u2, u2, s3 + g * u4, u4)

    # Unrolled on scalars: tuple/zip machinery costs more than the arithmetic at four states.
    x0, x1, x2, x3 = x
    f0, f1, f2, f3 = derivatives(p, x, tau_m, tau_l)
    a0, a1, a2, a3 = solve((f0, f1, f2, f3))

    f0, f1, f2, f3 = derivatives(p, (x0 + _A21 * a0, x1 + _A21 * a1, x2 + _A21 * a2, x3 + _A21 * a3), tau_m, tau_l)
    c = _C21 * ih
    b0, b1, b2, b3 = solve((f0 + c * a0, f1 + c * a1, f2 + c * a2, f3 + c * a3))

    f0, f1, f2, f3 = derivatives(p, (x0 + _A31 * a0 + _A32 * b0, x1 + _A31 * a1 + _A32 * b1,
                                     x2 + _A31 * a2 + _A32 * b2, x3 + _A31 * a3 + _A32 * b3), tau_m, tau_l)
    ca, cb = _C31 * ih, _C32 * ih
    c0, c1, c2, c3 = solve((f0 + ca * a0 + cb * b0, f1 + ca * a1 + cb * b1,
                            f2 + ca * a2 + cb * b2, f3 + ca * a3 + cb * b3))

    f0, f1, f2, f3 = derivatives(p, (x0 + _A41 * a0 + _A42 * b0 + _A43 * c0, x1 + _A41 * a1 + _A42 * b1 + _A43 * c1,
                                     x2 + _A41 * a2 + _A42 * b2 + _A43 * c2, x3 + _A41 * a3 + _A42 * b3 + _A43 * c3),
                                 tau_m, tau_l)
    ca, cb, cc = _C41 * ih, _C42 * ih, _C43 * ih
    d0, d1, d2, d3 = solve((f0 + ca * a0 + cb * b0 + cc * c0, f1 + ca * a1 + cb * b1 + cc * c1,
                            f2 + ca * a2 + cb * b2 + cc * c2, f3 + ca * a3 + cb * b3 + cc * c3))

    y0 = x0 + _A51 * a0 + _A52 * b0 + _A53 * c0 + _A54 * d0
    y1 = x1 + _A51 * a1 + _A52 * b1 + _A53 * c1 + _A54 * d1
    y2 = x2 + _A51 * a2 + _A52 * b2 + _A53 * c2 + _A54 * d2
    y3 = x3 + _A51 * a3 + _A52 * b3 + _A53 * c3 + _A54 * d3
    f0, f1, f2, f3 = derivatives(p, (y0, y1, y2, y3), tau_m, tau_l)
    ca, cb, cc, cd = _C51 * ih, _C52 * ih, _C53 * ih, _C54 * ih
    e0, e1, e2, e3 = solve((f0 + ca * a0 + cb * b0 + cc * c0 + cd * d0, f1 + ca * a1 + cb * b1 + cc * c1 + cd * d1,
                            f2 + ca * a2 + cb * b2 + cc * c2 + cd * d2, f3 + ca * a3 + cb * b3 + cc * c3 + cd * d3))

    y0, y1, y2, y3 = y0 + e0, y1 + e1, y2 + e2, y3 + e3  # embedded (order 3) solution
    f0, f1, f2, f3 = derivatives(p, (y0, y1, y2, y3), tau_m, tau_l)
    ca, cb, cc, cd, ce = _C61 * ih, _C62 * ih, _C63 * ih, _C64 * ih, _C65 * ih
    u6 = solve((f0 + ca * a0 + cb * b0 + cc * c0 + cd * d0 + ce * e0, f1 + ca * a1 + cb * b1 + cc * c1 + cd * d1 + ce * e1,
                f2 + ca * a2 + cb * b2 + cc * c2 + cd * d2 + ce * e2, f3 + ca * a3 + cb * b3 + cc * c3 + cd * d3 + ce * e3))
    return (y0 + u6[0], y1 + u6[1], y2 + u6[2], y3 + u6[3]), u6


class Plant:
    """The two-inertia plant of the emulator, advanced one loop period at a time.

    Parameters
    ----------
    params : PlantParams
        Plant parameters (SI), e.g. ``hil.config.load_config(path).plant``.
    x0 : sequence of 4 floats
        Initial state (θl, ωl, θm, ωm) [rad, rad/s, rad, rad/s].
    tolerance : Tolerance
        Local-error tolerances of the sub-steps.
    """

    __slots__ = ("_h_next", "_p", "_tol", "_x", "rejected", "steps", "t")

    def __init__(self, params: PlantParams, x0: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
                 tolerance: Tolerance = Tolerance()) -> None:
        if len(x0) != 4 or not all(math.isfinite(v) for v in x0):
            raise ValueError(f"plant x0 must be 4 finite numbers (θl, ωl, θm, ωm), got {tuple(x0)!r}")
        self._p = params
        self._tol = tolerance
        self._x: State = (float(x0[0]), float(x0[1]), float(x0[2]), float(x0[3]))
        self._h_next = 0.0  # first sub-step of the next period; 0: not known yet
        self.t = 0.0
        self.steps = 0  # accepted sub-steps since construction
        self.rejected = 0  # rejected sub-steps since construction

    @property
    def params(self) -> PlantParams:
        return self._p

    def snapshot(self) -> tuple[State, float, float, int, int]:
        """Everything :meth:`advance` changes, for :meth:`restore` (the emulator integrates one period ahead)."""
        return self._x, self._h_next, self.t, self.steps, self.rejected

    def restore(self, snap: tuple[State, float, float, int, int]) -> None:
        """Return to a :meth:`snapshot`: the next :meth:`advance` computes exactly what it would have then."""
        self._x, self._h_next, self.t, self.steps, self.rejected = snap

    @property
    def state(self) -> State:
        """(θl, ωl, θm, ωm) [rad, rad/s, rad, rad/s] at :attr:`t`."""
        return self._x

    def advance(self, dt: float, tau_m: float, tau_l: float) -> None:
        """Advance by ``dt`` [s] with motor torque ``tau_m`` and load torque ``tau_l`` [N m] held constant.

        Raises
        ------
        ValueError
            ``dt`` not positive and finite, or a torque not finite.
        PlantError
            The step size underflowed or ``max_steps`` was exceeded (a non-finite state, in practice).
        """
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"plant advance: dt must be positive and finite, got {dt!r}")
        if not (math.isfinite(tau_m) and math.isfinite(tau_l)):
            raise ValueError(f"plant advance: torques must be finite, got tau_m={tau_m!r}, tau_l={tau_l!r}")
        p, tol = self._p, self._tol
        x = self._x
        done = 0.0
        # A torque step at every period boundary excites the stiff modes again: start from the first sub-step
        # that worked last period rather than from the (larger) step the smooth end of the period allowed.
        h = min(self._h_next, dt) if self._h_next > 0.0 else min(dt, 1e-5)
        first = True
        jac = jacobian_rows(p, x)
        tries = 0
        while True:
            remaining = dt - done
            last = h >= remaining * (1.0 - 1e-9)
            if last:
                h = remaining
            x1, e = rodas4_step(p, x, h, tau_m, tau_l, jac)
            err = _error_norm(x, x1, e, tol)
            tries += 1
            if err <= 1.0:
                fac = _FAC_MAX if err == 0.0 else min(_FAC_MAX, max(_FAC_MIN, _SAFETY * err**-0.25))
                self.steps += 1
                if first:
                    self._h_next = h * fac
                    first = False
                x = x1
                if last:
                    break
                done += h
                h *= fac
                jac = jacobian_rows(p, x)
            else:
                self.rejected += 1
                # NaN compares False above and lands here; shrink hard.
                fac = _FAC_MIN if not err < math.inf else max(_FAC_MIN, _SAFETY * err**-0.25)
                h *= min(fac, 1.0)
                if first:
                    self._h_next = h
            if tries >= tol.max_steps or h <= 1e-14 * dt:
                raise PlantError(
                    f"plant advance: integration failed at t={self.t + done!r} s (step {h!r} s, state {x!r}, "
                    f"tau_m={tau_m!r}, tau_l={tau_l!r})"
                )
        self._x = x
        self.t += dt


def _error_norm(x0: State, x1: State, e: State, tol: Tolerance) -> float:
    """Max over components of |error| / (atol + rtol·|value|), the deflection θm − θl included."""
    rt = tol.rtol
    s_l = tol.theta + rt * max(abs(x0[0]), abs(x1[0]))
    s_m = tol.theta + rt * max(abs(x0[2]), abs(x1[2]))
    s_wl = tol.omega + rt * max(abs(x0[1]), abs(x1[1]))
    s_wm = tol.omega + rt * max(abs(x0[3]), abs(x1[3]))
    return max(
        abs(e[0]) / s_l,
        abs(e[2]) / s_m,
        abs(e[1]) / s_wl,
        abs(e[3]) / s_wm,
        abs(e[2] - e[0]) / tol.deflection,
    )
