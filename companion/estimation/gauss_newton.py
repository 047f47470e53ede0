"""Robust Gauss–Newton on the estimator's state: the least-squares estimator's pure core.

The unknown is θ = [north_m, east_m] on the ground, plus the path-loss parameters an RSS model
leaves unknown (:class:`companion.estimation.state.StateModel`); residuals live in the
measurement's own domain (metres for range, dB for RSS), normalised by σ. The cost is a
χ²-scaled Huber loss on the normalised residuals plus an information-form prior
θᵀΛθ − 2ηᵀθ + c (marginalised measurements, and the parameters' Gaussian prior). A bounded
state (the search area, physical parameter bounds) is solved as a box-constrained problem:
projected Gauss–Newton with the bound-blocked coordinates held (an active set). Functions take
and return arrays; ``ValueError`` on bad dimensions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.estimation.state import (
    Prior,
    StateModel,
    as_state,
    bilinear_terms,
    position_information,
    split_prior,
)
from companion.estimation.types import FloatArray
from companion.maths.measurement import MeasurementModel

__all__ = [
    "MAX_CORRELATION_TIME",
    "GaussNewtonResult",
    "correlation_time",
    "covariance",
    "full_covariance",
    "gauss_newton",
    "huber_cost",
    "huber_weights",
    "position_covariance",
    "total_cost",
]


#: Cap on :func:`correlation_time` (a window of 400 readings counts as at least 8).
MAX_CORRELATION_TIME = 50.0


def correlation_time(e: ArrayLike, cap: float = MAX_CORRELATION_TIME) -> float:
    """Integrated autocorrelation time τ = 1 + 2 Σ_k ρ_k of a residual sequence (time order).

    n residuals correlated over τ samples inform like n/τ independent ones, so a covariance
    computed as if they were independent is too small by τ. ρ_k is the lag-k autocorrelation
    (not demeaned: a constant offset is a misfit too), summed over k = 1 … n/4 while it stays
    above 2/√n, its 2-σ spread for white residuals, so that white residuals give τ = 1 (up to a
    few-percent chance of one lag); at most ``cap``.
    """
    r = np.asarray(e, dtype=np.float64)
    n = len(r)
    if n < 4:
        return 1.0
    spec = np.fft.rfft(r, 2 * n)
    acov = np.fft.irfft(spec * np.conj(spec), 2 * n)[:n]
    if not acov[0] > 0.0:
        return 1.0
    rho = acov[1 : n // 4 + 1] / acov[0]
    threshold = 2.0 / math.sqrt(n)
    below = np.flatnonzero(rho <= threshold)
    k = int(below[0]) if below.size else len(rho)
    return float(min(1.0 + 2.0 * float(np.sum(rho[:k])), cap))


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
    """Result of :func:`gauss_newton`. ``info`` = Jᵀ W J + Λ (without the weak range prior).

    ``at_bound``: the position ends on the box's edge with the data pulling it outwards (the
    unconstrained minimum lies outside the box).
    """

    x: FloatArray
    cost: float
    info: FloatArray
    iterations: int
    converged: bool
    at_bound: bool = False


def _prior_cost(x: FloatArray, lam: FloatArray, eta: FloatArray, c: float) -> float:
    return float(x @ lam @ x - 2.0 * eta @ x + c)


def _bilinear_cost(state: StateModel, x: FloatArray, m: FloatArray | None) -> float:
    if m is None:
        return 0.0
    u, _ = bilinear_terms(state, x)
    return float(u @ m @ u) / state.sigma**2


def total_cost(
    model: MeasurementModel | StateModel,
    sensors: FloatArray,
    z: FloatArray,
    x: FloatArray,
    *,
    huber_k: float,
    prior: Prior,
) -> float:
    """Σ ρ((z_k − h_k(x))/σ) + xᵀΛx − 2ηᵀx + c (+ u(x)ᵀMu(x)/σ²) at x, ``prior`` = (Λ, η, c[, M])."""
    e = (z - model.predict_many(sensors, x)) / model.sigma
    lam, eta, c, m = split_prior(prior)
    cost = huber_cost(e, huber_k) + _prior_cost(x, lam, eta, c)
    if m is None:
        return cost
    return cost + _bilinear_cost(as_state(model), x, m)


def _blocked(x: FloatArray, g: FloatArray, lo: FloatArray, hi: FloatArray) -> NDArray[np.bool_]:
    """Coordinates on a bound that the descent direction g pushes outwards (held fixed)."""
    return np.asarray(((x <= lo) & (g < 0.0)) | ((x >= hi) & (g > 0.0)), dtype=np.bool_)


def gauss_newton(
    model: MeasurementModel | StateModel,
    sensors: ArrayLike,
    z: ArrayLike,
    x0: ArrayLike,
    *,
    huber_k: float = 1.5,
    prior: Prior | None = None,
    max_iter: int = 20,
    tol_m: float = 1e-5,
    rel_tol: float = 1e-2,
    max_step_m: float | None = None,
) -> GaussNewtonResult:
    """Robust (Huber/IRLS) Gauss–Newton on the state θ (p = 2: [north, east]; p > 2 with P0, n).

    Minimises Σ ρ((z_k − h_k(θ))/σ) + θᵀΛθ − 2ηᵀθ + c (+ the prior's bilinear term
    u(θ)ᵀMu(θ)/σ² when it has one, handled as the residuals it sums). Each iteration solves
    (Jᵀ W J + Λ + M) δ = Jᵀ W e + η − Λθ with J = H/σ, e the normalised residuals and W the
    Huber weights at θ, then backtracks (halving) until the cost decreases. M is μ = 1/max_range²
    on the position (the weak "within max range" regulariser); ``prior`` None means the state's
    parameter prior (nothing for a position-only state). The position's step is capped at
    ``max_step_m`` (default max_range/2). It stops when the position's step is below
    max(tol_m, rel_tol·σ_max), σ_max the current 1-σ radius (of the position's marginal), and
    each parameter's below rel_tol of its own 1-σ: iterating below a percent of the uncertainty
    buys nothing (IRLS and large-residual Gauss–Newton converge only linearly).

    A bounded state (``StateModel.lower``/``upper``) starts inside the box, and each iteration
    holds the coordinates that sit on a bound with the descent direction pointing outwards
    (solving for the others only), then projects the step onto the box. Inside the box this is
    the unconstrained iteration exactly.
    """
    state = as_state(model)
    p = state.dim
    s = np.asarray(sensors, dtype=np.float64)
    zz = np.asarray(z, dtype=np.float64)
    x = np.array(x0, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 3:
        raise ValueError(f"sensors must have shape (N, 3), got {s.shape}")
    if zz.shape != (s.shape[0],):
        raise ValueError(f"z must have shape ({s.shape[0]},), got {zz.shape}")
    if x.shape != (p,):
        raise ValueError(f"x0 must have shape ({p},), got {x.shape}")
    lam, eta, c, mb = split_prior(prior if prior is not None else state.param_prior())
    prior_t = (lam, eta, c) if mb is None else (lam, eta, c, mb)
    mu = 1.0 / state.max_range_m**2
    reg = state.regulariser()
    step_cap = max_step_m if max_step_m is not None else 0.5 * state.max_range_m
    sigma = state.sigma
    lo, hi = state.lower, state.upper
    if lo is not None and hi is not None:
        x = state.clip(x)

    def linearise(xx: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        e = (zz - state.predict_many(s, xx)) / sigma
        j = state.jacobian_many(s, xx) / sigma
        w = huber_weights(e, huber_k)
        cost = huber_cost(e, huber_k) + _prior_cost(xx, lam, eta, c)
        if mb is not None:
            cost += _bilinear_cost(state, xx, mb)
        return e, j, w, cost

    inv_var = 1.0 / sigma**2

    e, j, w, cost = linearise(x)
    converged = False
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - `it` is reported
        jw = j * w[:, None]
        a = jw.T @ j + lam + reg  # Jᵀ W J + Λ + M
        g = jw.T @ e + eta - lam @ x  # Jᵀ W e + η − Λx
        if mb is not None:  # the bilinear term as residuals Cᵀu/σ (M = CCᵀ): GN on them
            u, du = bilinear_terms(state, x)
            a = a + du.T @ mb @ du * inv_var
            g = g - du.T @ (mb @ u) * inv_var
        held = None if lo is None or hi is None else _blocked(x, g, lo, hi)
        if held is None or not held.any():
            delta = np.linalg.solve(a, g)
        else:  # solve for the free coordinates only; the held ones stay on their bound
            delta = np.zeros(p)
            free = ~held
            if free.any():
                delta[free] = np.linalg.solve(a[np.ix_(free, free)], g[free])
        norm = float(np.hypot(delta[0], delta[1]))
        a_pos = a if p == 2 else position_information(a)
        tr, det = a_pos[0, 0] + a_pos[1, 1], a_pos[0, 0] * a_pos[1, 1] - a_pos[0, 1] * a_pos[1, 0]
        lam_min = 0.5 * (tr - math.sqrt(max(tr * tr - 4.0 * det, 0.0)))
        tol = max(tol_m, rel_tol / math.sqrt(max(lam_min, mu)))
        # the parameters' tolerance: rel_tol of their 1-σ (from the inverse of the system matrix)
        q_tol = None if p == 2 else rel_tol * np.sqrt(np.maximum(np.diag(np.linalg.inv(a))[2:], 0.0))
        if norm > step_cap:
            delta *= step_cap / norm
            norm = step_cap
        # full step first (re-linearising there, which the next iteration needs anyway), then
        # halve on cost-only evaluations
        x_try = state.clip(x + delta)
        lin = linearise(x_try)
        t = 1.0
        improved = lin[3] <= cost
        if not improved:
            for _ in range(11):
                t *= 0.5
                x_try = state.clip(x + t * delta)
                if total_cost(state, s, zz, x_try, huber_k=huber_k, prior=prior_t) <= cost:
                    improved = True
                    lin = linearise(x_try)
                    break
        q_small = q_tol is None or bool(np.all(np.abs(delta[2:]) * t <= q_tol))
        if not improved:  # no descent along the GN direction: at the minimum up to round-off
            converged = norm < tol and q_small
            break
        step = norm * t
        if lo is not None and not np.array_equal(x_try, x + t * delta):  # projected: the real step
            step = float(np.hypot(x_try[0] - x[0], x_try[1] - x[1]))
        x = x_try
        e, j, w, cost = lin
        if step < tol and q_small:
            converged = True
            break
    jw = j * w[:, None]
    info = jw.T @ j + lam
    g = jw.T @ e + eta - lam @ x
    if mb is not None:
        u, du = bilinear_terms(state, x)
        info = info + du.T @ mb @ du * inv_var
        g = g - du.T @ (mb @ u) * inv_var
    at_bound = False
    if lo is not None and hi is not None:
        at_bound = bool(_blocked(x, g, lo, hi)[:2].any())
    return GaussNewtonResult(x=x, cost=cost, info=info, iterations=it, converged=converged,
                             at_bound=at_bound)


def covariance(info: FloatArray, max_range_m: float) -> FloatArray:
    """P = (info + I/max_range²)⁻¹, symmetrised."""
    p = np.linalg.inv(info + np.eye(2) / max_range_m**2)
    return 0.5 * (p + p.T)


def full_covariance(info: FloatArray, state: StateModel) -> FloatArray:
    """P = (info + M)⁻¹ over the whole state, symmetrised (M: the weak range prior on the position).

    For a position-only state this is :func:`covariance`, bit for bit.
    """
    if state.dim == 2:
        return covariance(info, state.max_range_m)
    p = np.linalg.inv(info + state.regulariser())
    return np.asarray(0.5 * (p + p.T), dtype=np.float64)


def position_covariance(info: FloatArray, state: StateModel) -> FloatArray:
    """The position's marginal covariance: the position block of (info + M)⁻¹ (the inverse of the
    Schur complement of the parameters in the information)."""
    return np.array(full_covariance(info, state)[:2, :2])
