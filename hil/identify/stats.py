"""Standard errors and intervals of a least-squares estimate (shared by the friction and the grey-box fits)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Z95 = 1.959963984540054  # the two-sided 95 % point of the normal distribution


@dataclass(frozen=True, slots=True)
class Estimate:
    """One parameter: its value, standard error and 95 % interval, in SI units."""

    name: str
    value: float
    se: float

    @property
    def low(self) -> float:
        return self.value - Z95 * self.se

    @property
    def high(self) -> float:
        return self.value + Z95 * self.se

    @property
    def relative(self) -> float:
        """The 95 % half-interval relative to the value (inf for a zero value)."""
        return Z95 * self.se / abs(self.value) if self.value else math.inf


def covariance(jac: np.ndarray, residuals: np.ndarray, dof: int) -> np.ndarray:
    r"""The classical covariance of a least-squares estimate, :math:`(J^TJ)^{-1}\,s^2` with
    :math:`s^2 = \lVert r\rVert^2/(n-p)` — for residuals that are independent (the friction map's plateaus)."""
    jtj = jac.T @ jac
    s2 = float(residuals @ residuals) / max(1, dof)
    return np.linalg.pinv(jtj) * s2


def cluster_covariance(jtj: np.ndarray, scores: np.ndarray) -> np.ndarray:
    r"""The cluster-robust (sandwich) covariance for residuals that are correlated within a cluster and
    independent between clusters:

    .. math:: V = \frac{G}{G-1}\,(J^TJ)^{-1}\Big(\sum_g s_g s_g^T\Big)(J^TJ)^{-1},\qquad s_g = J_g^T r_g,

    with G clusters (the grey-box fit's segments: a simulation error persists along a segment, so the samples of
    one are far from independent, and (JᵀJ)⁻¹s² would understate the error many times over).
    """
    g = scores.shape[0]
    inv = np.linalg.pinv(jtj)
    meat = scores.T @ scores
    return (g / max(1, g - 1)) * inv @ meat @ inv
