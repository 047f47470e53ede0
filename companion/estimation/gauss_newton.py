"""Robust Gauss–Newton on the beacon's horizontal position: the least-squares estimator's pure core.

The unknown is x = [north_m, east_m] on the ground; residuals live in the measurement's own
domain (metres for range, dB for RSS), normalised by σ. The cost is a χ²-scaled Huber loss on
the normalised residuals plus an information-form prior xᵀΛx − 2ηᵀx + c (marginalised
measurements). Functions take and return arrays; ``ValueError`` on bad dimensions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from companion.estimation.types import FloatArray
from companion.maths.measurement import MeasurementModel

__all__ = [
    "GaussNewtonResult",
    "covariance",
    "gauss_newton",
    "huber_cost",
    "huber_weights",
    "total_cost",
]


def huber_weights(e: FloatArray, k: float) -> FloatArray:
    """IRLS weights of the Huber loss on normalised residuals: w = min(1, k/|e|)."""
    a = np.abs(e)
    return np.where(a <= k, 1.0, k / np.maximum(a, 1e-300))


def huber_cost(e: FloatArray, k: float) -> float:
    """Σ ρ(e) with ρ(e) = e² for |e| ≤ k, 2k|e| − k² beyond (a χ²-scaled Huber loss)."""
    a = np.abs(e)
    return float(np.sum(np.where(a <= k, a * a, 2.0 * k * a - k * k)))


@dataclass(frozen=True, slots=True)
class GaussNewtonResult:
    """Result of :func:`gauss_newton`. ``info`` = Jᵀ W J + Λ (without the weak range prior)."""

    x: FloatArray
    cost: float
    info: FloatArray
    iterations: int
    converged: bool


def _prior_cost(x: FloatArray, lam: FloatArray, eta: FloatArray, c: float) -> float:
    return float(x @ lam @ x - 2.0 * eta @ x + c)


def total_cost(
    model: MeasurementModel,
    sensors: FloatArray,
    z: FloatArray,
    x: FloatArray,
    *,
    huber_k: float,
    prior: tuple[FloatArray, FloatArray, float],
) -> float:
    """Σ ρ((z_k − h_k(x))/σ) + xᵀΛx − 2ηᵀx + c at x, ``prior`` = (Λ, η, c)."""
    e = (z - model.predict_many(sensors, x)) / model.sigma
    return huber_cost(e, huber_k) + _prior_cost(x, *prior)


def gauss_newton(
    model: MeasurementModel,
    sensors: ArrayLike,
    z: ArrayLike,
    x0: ArrayLike,
    *,
    huber_k: float = 1.5,
    prior: tuple[FloatArray, FloatArray, float] | None = None,
    max_iter: int = 20,
    tol_m: float = 1e-5,
    rel_tol: float = 1e-2,
    max_step_m: float | None = None,
) -> GaussNewtonResult:
    """Robust (Huber/IRLS) Gauss–Newton on the 2 unknowns [north, east].

    Minimises Σ ρ((z_k − h_k(x))/σ) + xᵀΛx − 2ηᵀx + c. Each iteration solves
    (Jᵀ W J + Λ + μI) δ = Jᵀ W e + η − Λx with J = H/σ, e the normalised residuals and W the
    Huber weights at x, then backtracks (halving) until the cost decreases. μ = 1/max_range²
    is the weak "within max range" regulariser; the step length is capped at ``max_step_m``
    (default max_range/2). It stops when the step is below max(tol_m, rel_tol·σ_max), σ_max
    the current 1-σ radius: iterating below a percent of the uncertainty buys nothing (IRLS and
    large-residual Gauss–Newton converge only linearly).
    """
    s = np.asarray(sensors, dtype=np.float64)
    zz = np.asarray(z, dtype=np.float64)
    x = np.array(x0, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 3:
        raise ValueError(f"sensors must have shape (N, 3), got {s.shape}")
    if zz.shape != (s.shape[0],):
        raise ValueError(f"z must have shape ({s.shape[0]},), got {zz.shape}")
    if x.shape != (2,):
        raise ValueError(f"x0 must have shape (2,), got {x.shape}")
    lam, eta, c = prior if prior is not None else (np.zeros((2, 2)), np.zeros(2), 0.0)
    prior_t = (lam, eta, c)
    mu = 1.0 / model.max_range_m**2
    step_cap = max_step_m if max_step_m is not None else 0.5 * model.max_range_m
    sigma = model.sigma

    def linearise(xx: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        e = (zz - model.predict_many(s, xx)) / sigma
        j = model.jacobian_many(s, xx) / sigma
        w = huber_weights(e, huber_k)
        return e, j, w, huber_cost(e, huber_k) + _prior_cost(xx, lam, eta, c)

    e, j, w, cost = linearise(x)
    converged = False
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - `it` is reported
        jw = j * w[:, None]
        a = jw.T @ j + lam + mu * np.eye(2)  # Jᵀ W J + Λ + μI
        g = jw.T @ e + eta - lam @ x  # Jᵀ W e + η − Λx
        delta = np.linalg.solve(a, g)
        norm = float(np.hypot(delta[0], delta[1]))
        tr, det = a[0, 0] + a[1, 1], a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
        lam_min = 0.5 * (tr - math.sqrt(max(tr * tr - 4.0 * det, 0.0)))
        tol = max(tol_m, rel_tol / math.sqrt(max(lam_min, mu)))
        if norm > step_cap:
            delta *= step_cap / norm
            norm = step_cap
        # full step first (re-linearising there, which the next iteration needs anyway), then
        # halve on cost-only evaluations
        x_try = x + delta
        lin = linearise(x_try)
        t = 1.0
        improved = lin[3] <= cost
        if not improved:
            for _ in range(11):
                t *= 0.5
                x_try = x + t * delta
                if total_cost(model, s, zz, x_try, huber_k=huber_k, prior=prior_t) <= cost:
                    improved = True
                    lin = linearise(x_try)
                    break
        if not improved:  # no descent along the GN direction: at the minimum up to round-off
            converged = norm < tol
            break
        x = x_try
        e, j, w, cost = lin
        if norm * t < tol:
            converged = True
            break
    jw = j * w[:, None]
    info = jw.T @ j + lam
    return GaussNewtonResult(x=x, cost=cost, info=info, iterations=it, converged=converged)


def covariance(info: FloatArray, max_range_m: float) -> FloatArray:
    """P = (info + I/max_range²)⁻¹, symmetrised."""
    p = np.linalg.inv(info + np.eye(2) / max_range_m**2)
    return 0.5 * (p + p.T)
