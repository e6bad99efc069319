r"""The emulator's plant: equation (1) with friction (2) and stiffness (3), integrated with error control.

The physics is that of :func:`observer.model.plant_rhs` (the load motor's torque on the link side, optional gravity),
built from the same compiled friction and stiffness functions as the observer
(:func:`observer.model.friction_and_slope_c`, :func:`observer.model.phi_and_slope_c`) and G(θl) = m g l sin θl.
The arithmetic — f, J, the RODAS4 step, the error norm and the sub-step loop of a period — is compiled with numba in
:mod:`sim_plant.rodas4`, on scalars (at four states numpy's per-call overhead costs ten times the arithmetic);
this module keeps the state, the argument checks and the errors.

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

import numpy as np

from observer.errors import HilError
from observer.model import friction_coefficients, phi_coefficients
from observer.params import PlantParams
from sim_plant import accel_model, rodas4

SENSOR_SUBSTEPS = 32  # sub-intervals per period for an accelerometer's low-pass (sim_plant.accel_model)
# ... and for an interval that continues one with the same torques (no step at its start, e.g. the rest of a
# wall-clock period after the emulator's look-ahead): the graded 32 resolve the transients after a torque step,
# which such an interval does not have; on the TPDOs' reply path they cost ~4x the time (bench in the commit).
SENSOR_TAIL_SUBSTEPS = 2


class PlantError(HilError, ArithmeticError):
    """The emulated plant could not be integrated (step size underflow, non-finite state)."""

State = tuple[float, float, float, float]
JacobianRows = tuple[float, float, float, float, float, float, float, float]
PlantSnapshot = tuple[State, float, float, int, int, float]  # state, step memory, t, steps, rejected, sensor low-pass
FloatArray = rodas4.FloatArray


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


def kernel_constants(p: PlantParams, tolerance: Tolerance = Tolerance()) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The three float64 arrays the compiled kernels read: plant and tolerance constants, friction (2), stiffness (3)."""
    c = rodas4.plant_constants(p.D, p.k1, p.J_l, p.J_m, p.mgl, tolerance.theta, tolerance.deflection,
                               tolerance.omega, tolerance.rtol, tolerance.max_steps)
    return (c, np.array(friction_coefficients(p), dtype=np.float64),
            np.array(phi_coefficients(p), dtype=np.float64))


def derivatives(p: PlantParams, x: State, tau_m: float, tau_l: float) -> State:
    r"""f(x) of equation (1), the load motor's torque on the link side (= :func:`observer.model.plant_rhs`).

    .. math::
        \dot\theta_l = \omega_l,\quad
        \dot\omega_l = \big(D(\omega_m-\omega_l) + K(\delta) - G(\theta_l) + \tau_l\big)/J_l,\quad
        \dot\theta_m = \omega_m,\quad
        \dot\omega_m = \big(D(\omega_l-\omega_m) - K(\delta) - F_m(\omega_m) + \tau_m\big)/J_m,
        \qquad \delta = \theta_m - \theta_l

    A Python entry to the compiled :func:`sim_plant.rodas4.rhs` (for tests; it builds the constants per call).
    """
    c, fk, pk = kernel_constants(p)
    return rodas4.rhs(c, fk, pk, float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(tau_m), float(tau_l))


def jacobian_rows(p: PlantParams, x: State) -> JacobianRows:
    r"""Rows 2 and 4 of ∂f/∂x (rows 1 and 3 are constant unit rows).

    .. math::
        J_2 = \tfrac{1}{J_l}\big[-K'-G',\; -D,\; K',\; D\big],\qquad
        J_4 = \tfrac{1}{J_m}\big[K',\; D,\; -K',\; -D-F_m'(\omega_m)\big]

    Returns
    -------
    (j21, j22, j23, j24, j41, j42, j43, j44)
    """
    c, fk, pk = kernel_constants(p)
    return rodas4.jac_rows(c, fk, pk, float(x[0]), float(x[2]), float(x[3]))


def rodas4_step(p: PlantParams, x: State, h: float, tau_m: float, tau_l: float,
                jac: JacobianRows | None = None) -> tuple[State, State]:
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
    c, fk, pk = kernel_constants(p)
    x0, x1, x2, x3 = float(x[0]), float(x[1]), float(x[2]), float(x[3])
    j = rodas4.jac_rows(c, fk, pk, x0, x2, x3) if jac is None else jac
    r = rodas4.step(c, fk, pk, x0, x1, x2, x3, float(h), float(tau_m), float(tau_l),
                    j[0], j[1], j[2], j[3], j[4], j[5], j[6], j[7])
    return (r[0], r[1], r[2], r[3]), (r[4], r[5], r[6], r[7])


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
    sensor_time_constant : float, optional
        T [s] of an accelerometer's first-order low-pass on the link: the plant then carries its state along
        (:attr:`filtered_acceleration`, :func:`sim_plant.accel_model.advance_filtered`), in ``SENSOR_SUBSTEPS``
        sub-intervals per period.
    """

    __slots__ = ("_c", "_fk", "_h_next", "_p", "_pk", "_tf", "_tol", "_x", "_y", "rejected", "steps", "t")

    def __init__(self, params: PlantParams, x0: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
                 tolerance: Tolerance = Tolerance(), sensor_time_constant: float | None = None) -> None:
        if len(x0) != 4 or not all(math.isfinite(v) for v in x0):
            raise ValueError(f"plant x0 must be 4 finite numbers (θl, ωl, θm, ωm), got {tuple(x0)!r}")
        self._p = params
        self._tol = tolerance
        self._c, self._fk, self._pk = kernel_constants(params, tolerance)
        # Load (or compile) the kernels now, not in the first SYNC: the first advance costs ~0.4 s, the first
        # right-hand side (the truth log's ω̇l) 3 ms — the first SYNCs' answers then came too late and a wall-clock
        # run ended in TPDO_LOST at cycle 0. The results are discarded.
        rodas4.advance_period(self._c, self._fk, self._pk, 0.0, 0.0, 0.0, 0.0, 0.0, 1e-6, 0.0, 0.0)
        rodas4.rhs(self._c, self._fk, self._pk, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._x: State = (float(x0[0]), float(x0[1]), float(x0[2]), float(x0[3]))
        self._tf = sensor_time_constant
        self._y = 0.0  # the sensor's low-pass of ω̇l [rad/s²]: at rest from the start
        if sensor_time_constant is not None:
            if not (sensor_time_constant >= 0.0 and math.isfinite(sensor_time_constant)):
                raise ValueError(f"plant: sensor time constant must be >= 0 s, got {sensor_time_constant!r}")
            self._y = self.link_acceleration(0.0)
            accel_model.advance_filtered(self._c, self._fk, self._pk, 0.0, 0.0, 0.0, 0.0, 0.0, 1e-6, 0.0, 0.0, 2,
                                         1e-4, 0.0)
        self._h_next = 0.0  # first sub-step of the next period; 0: not known yet
        self.t = 0.0
        self.steps = 0  # accepted sub-steps since construction
        self.rejected = 0  # rejected sub-steps since construction

    @property
    def params(self) -> PlantParams:
        return self._p

    def snapshot(self) -> PlantSnapshot:
        """Everything :meth:`advance` changes, for :meth:`restore` (the emulator integrates one period ahead)."""
        return self._x, self._h_next, self.t, self.steps, self.rejected, self._y

    def restore(self, snap: PlantSnapshot) -> None:
        """Return to a :meth:`snapshot`: the next :meth:`advance` computes exactly what it would have then."""
        self._x, self._h_next, self.t, self.steps, self.rejected, self._y = snap

    @property
    def filtered_acceleration(self) -> float:
        """The accelerometer's low-pass of ω̇l at :attr:`t` [rad/s²] (0 without ``sensor_time_constant``)."""
        return self._y

    def link_acceleration(self, tau_l: float) -> float:
        """The true ω̇l [rad/s²] at :attr:`t` with the load torque ``tau_l`` [N m] (the motor torque does not enter)."""
        x = self._x
        return rodas4.rhs(self._c, self._fk, self._pk, x[0], x[1], x[2], x[3], 0.0, float(tau_l))[1]

    @property
    def state(self) -> State:
        """(θl, ωl, θm, ωm) [rad, rad/s, rad, rad/s] at :attr:`t`."""
        return self._x

    def advance(self, dt: float, tau_m: float, tau_l: float, continues: bool = False) -> None:
        """Advance by ``dt`` [s] with motor torque ``tau_m`` and load torque ``tau_l`` [N m] held constant.

        The sub-steps run in :func:`sim_plant.rodas4.advance_period`. ``continues``: the torques are those of the
        interval just integrated (no step at this one's start); with an accelerometer's low-pass the interval is then
        cut in ``SENSOR_TAIL_SUBSTEPS`` sub-intervals, not ``SENSOR_SUBSTEPS``, and the step memory of the interval
        before is kept for the next (which starts at a torque step). Without a sensor it changes nothing.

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
        x = self._x
        if self._tf is None:
            x0, x1, x2, x3, self._h_next, accepted, rejected, done, h, status = rodas4.advance_period(
                self._c, self._fk, self._pk, x[0], x[1], x[2], x[3], self._h_next, float(dt), float(tau_m),
                float(tau_l))
        else:
            kept = self._h_next
            x0, x1, x2, x3, self._h_next, accepted, rejected, done, h, status, y = accel_model.advance_filtered(
                self._c, self._fk, self._pk, x[0], x[1], x[2], x[3], self._h_next, float(dt), float(tau_m),
                float(tau_l), SENSOR_TAIL_SUBSTEPS if continues else SENSOR_SUBSTEPS, self._tf, self._y)
            if status == rodas4.OK:
                self._y = y
                if continues:
                    self._h_next = kept
        self.steps += accepted
        self.rejected += rejected
        if status != rodas4.OK:
            raise PlantError(
                f"plant advance: integration failed at t={self.t + done!r} s (step {h!r} s, state {(x0, x1, x2, x3)!r}, "
                f"tau_m={tau_m!r}, tau_l={tau_l!r})"
            )
        self._x = (x0, x1, x2, x3)
        self.t += dt
