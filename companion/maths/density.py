"""Bernstein estimator of the target's position density.

Paper eqs. empiricalCDF, BernsteinEstimator and f_hat.

Per axis: the empirical CDF of past position estimates is sampled at the m+1 Bernstein nodes
of a domain [z_min, z_max]; those samples are the control points of the order-m Bernstein
CDF estimator F_{m,n}; its derivative (D_m) is the order-(m-1) density f_{m,n}. The order
follows the paper, m = ceil(n^(3/4) + 2), capped at ``max_order``. To give the NLP a
parameter vector of fixed size, the density's control points are degree-elevated (exactly)
to ``max_order - 1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.maths import bernstein
from companion.maths.bernstein import FloatArray


def paper_order(n: int) -> int:
    """The paper's CDF estimator order, ceil(n^(3/4) + 2)."""
    if n < 1:
        raise ValueError(f"need at least one estimate, got {n}")
    return math.ceil(n**0.75 + 2)


@dataclass(frozen=True, slots=True)
class AxisDensity:
    """Bernstein CDF and PDF of one axis on [lo_m, hi_m]."""

    lo_m: float
    hi_m: float
    cdf_cp: FloatArray  # order m, values in [0, 1], non-decreasing
    pdf_cp: FloatArray  # order m-1, density in 1/m (per metre)

    def cdf(self, z_m: FloatArray | float) -> FloatArray:
        t = np.clip(np.atleast_1d(np.asarray(z_m, dtype=float)), self.lo_m, self.hi_m)
        return bernstein.evaluate(self.cdf_cp, t, self.lo_m, self.hi_m)

    def pdf(self, z_m: FloatArray | float) -> FloatArray:
        z = np.atleast_1d(np.asarray(z_m, dtype=float))
        t = np.clip(z, self.lo_m, self.hi_m)
        out = bernstein.evaluate(self.pdf_cp, t, self.lo_m, self.hi_m)
        return np.where((z < self.lo_m) | (z > self.hi_m), 0.0, out)

    @property
    def peak(self) -> float:
        return float(np.max(self.pdf_cp))


def ecdf(samples: FloatArray, z: FloatArray) -> FloatArray:
    """F_n(z) = (1/n) sum_i I(x_i <= z) (paper eq. empiricalCDF)."""
    s = np.sort(np.asarray(samples, dtype=float))
    return np.searchsorted(s, np.asarray(z, dtype=float), side="right") / s.size


def axis_density(samples: FloatArray, lo_m: float, hi_m: float, order: int) -> AxisDensity:
    """Bernstein estimator of order ``order`` from samples of one axis."""
    if order < 1:
        raise ValueError(f"order must be >= 1, got {order}")
    if not hi_m > lo_m:
        raise ValueError(f"domain must have hi > lo, got [{lo_m}, {hi_m}]")
    x = np.asarray(samples, dtype=float)
    if x.size == 0 or not np.all(np.isfinite(x)):
        raise ValueError("samples must be non-empty and finite")
    nodes = lo_m + np.arange(order + 1) / order * (hi_m - lo_m)
    cdf_cp = ecdf(x, nodes)
    # Samples outside the domain would break F(lo) = 0 and F(hi) = 1; clamp both ends so that
    # F is a CDF on the domain and the density integrates to one (samples below lo count in
    # the first node interval, samples above hi in the last).
    cdf_cp[0] = 0.0
    cdf_cp[-1] = 1.0
    pdf_cp = bernstein.derivative(cdf_cp, lo_m, hi_m)
    cdf_cp.setflags(write=False)
    pdf_cp.setflags(write=False)
    return AxisDensity(lo_m, hi_m, cdf_cp, pdf_cp)


@dataclass(frozen=True, slots=True)
class Density2D:
    """Independent per-axis densities of the target's (north, east) position."""

    north: AxisDensity
    east: AxisDensity
    n_estimates: int
    order: int

    def marginals(self, point_ne_m: FloatArray) -> FloatArray:
        p = np.asarray(point_ne_m, dtype=float)
        return np.array([self.north.pdf(p[0])[0], self.east.pdf(p[1])[0]])

    def fixed_size_parameters(self, max_order: int) -> FloatArray:
        """PDF control points of both axes elevated to order ``max_order - 1``: shape (2, max_order)."""
        rows = []
        for ax in (self.north, self.east):
            cp = ax.pdf_cp
            if cp.shape[0] > max_order:
                raise ValueError(
                    f"density order {cp.shape[0] - 1} exceeds max_order - 1 = {max_order - 1}")
            rows.append(bernstein.elevate(cp, max_order - 1))
        return np.vstack(rows)


def estimate_density(estimates_ne_m: FloatArray, domain_north_m: tuple[float, float],
                     domain_east_m: tuple[float, float], max_order: int) -> Density2D:
    """Density of the target from past estimates ``(n, 2)`` with the paper's order, capped."""
    est = np.asarray(estimates_ne_m, dtype=float).reshape(-1, 2)
    n = est.shape[0]
    order = min(paper_order(n), max_order)
    return Density2D(
        axis_density(est[:, 0], *domain_north_m, order),
        axis_density(est[:, 1], *domain_east_m, order),
        n,
        order,
    )


def uniform_density(domain_north_m: tuple[float, float], domain_east_m: tuple[float, float],
                    order: int = 3) -> Density2D:
    """The uniform density on the domain (no estimate yet): F linear, f constant."""
    axes = []
    for lo, hi in (domain_north_m, domain_east_m):
        cdf_cp = np.linspace(0.0, 1.0, order + 1)
        pdf_cp = bernstein.derivative(cdf_cp, lo, hi)
        cdf_cp.setflags(write=False)
        pdf_cp.setflags(write=False)
        axes.append(AxisDensity(lo, hi, cdf_cp, pdf_cp))
    return Density2D(axes[0], axes[1], 0, order)


def pdf_symbolic(pdf_cp: Any, z: Any, lo_m: float, hi_m: float) -> Any:
    """Evaluate a density with (possibly symbolic) control points at (possibly symbolic) ``z``.

    Direct basis form sum_j c_j C(m, j) tau^j (1 - tau)^(m-j): a shallower expression graph
    than de Casteljau for CasADi, and exact for tau in [0, 1].
    """
    m = pdf_cp.shape[0] - 1
    tau = (z - lo_m) / (hi_m - lo_m)
    total = 0
    for j in range(m + 1):
        total = total + pdf_cp[j] * (math.comb(m, j) * tau**j * (1 - tau) ** (m - j))
    return total
