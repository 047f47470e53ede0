"""Errors correlated over the receiver's position: the least-squares covariance that admits them.

Log-normal shadowing is a field S(x) in dB over the receiver's position x, correlated over a
few metres, E[S(x) S(x + d)] = σ_s² exp(−|d| / L) (Gudmundson; ``companion/study/shadowing.py``
simulates it), and the same at a place whenever the vehicle comes back. With white noise of
variance σ² on top, the readings' errors have the covariance

    C = σ_w² I + σ_s² K,    K_ij = exp(−|x_i − x_j| / L),

and the least-squares fix θ̂ (which weights them as if C were σ² I) has, to first order, the
sandwich covariance A⁻¹ (Gᵀ C̃ G + prior) A⁻¹ in normalised units (C̃ = C / σ², G = W J the
Huber-weighted normalised Jacobian of the working set, A = Gᵀ J + Λ the information). The
estimator writes it as

    v_w A⁻¹ + c_s A⁻¹ Gᵀ K G A⁻¹,    v_w = σ_w² / σ²,  c_s = σ_s² / σ²,

the prior (the parameters' prior and the readings folded into it) counted with the white share
only. The kernel is over positions, not time: circling the same ground a tenth time adds almost
no information to the shared term, where white-noise arithmetic counts every loop as new data,
which is the failure this module exists for.

**v_w and c_s from the residuals** (:func:`variance_components`). The correlation length L is
configured (``measurement.rss.shadowing_m``). The fit absorbs part of the field (the share that
looks like a change of P0, n or position: over a circle round the beacon, its mean and first
harmonic), so the residuals ψ are R ε with R = I − J A⁻¹ Jᵀ (linearised, Huber weights taken as
1 in R) and E[ψ ψᵀ] = v_w R Rᵀ + c_s R K Rᵀ. Matching ψᵀψ and ψᵀKψ to their expectations
gives (v̂_w, ĉ_s) (a MINQUE-style variance-component estimate): unbiased for the absorbed
share, which a plain pair average Σ K_ij ψ_i ψ_j / Σ K_ij² is not (on the RSS study's runs
with 2 dB of shadowing it gave 0.00-0.04 for a truth of 0.44; the components 0.23-0.56). ĉ_s
counts only when it exceeds ``NULL_SIGMAS`` times its standard deviation for white residuals,
so a right model is not widened in ~98 % of windows. ``measurement.rss.shadowing_db`` is a
floor a user who knows the environment can give (c_s ≥ (shadowing_db / σ)²), 0 by default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from companion.estimation.gauss_newton import huber_weights
from companion.estimation.state import StateModel
from companion.estimation.types import FloatArray

__all__ = ["NULL_SIGMAS", "VarianceComponents", "exponential_kernel", "sandwich_extra", "variance_components"]

#: ĉ counts only beyond this many of its white-noise standard deviations.
NULL_SIGMAS = 2.0


def exponential_kernel(positions_m: ArrayLike, length_m: float) -> FloatArray:
    """K_ij = exp(−|x_i − x_j| / L) over positions of shape (N, 3) (or (N, 2)); N × N, K_ii = 1."""
    if not (length_m > 0.0 and math.isfinite(length_m)):
        raise ValueError(f"length_m must be finite and > 0, got {length_m}")
    x = np.asarray(positions_m, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"positions must have shape (N, dim), got {x.shape}")
    sq = np.einsum("ij,ij->i", x, x)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (x @ x.T)
    k = np.exp(np.sqrt(np.maximum(d2, 0.0)) * (-1.0 / length_m))
    np.fill_diagonal(k, 1.0)
    return np.asarray(k, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class VarianceComponents:
    """The residuals' variance split into a white share ``white`` (v_w) and a share ``shared``
    (c_s) correlated as the kernel (normalised units), with ``shared_sd``, c_s's standard
    deviation were the residuals white, and ``significant``: c_s > NULL_SIGMAS · shared_sd."""

    white: float
    shared: float
    shared_sd: float

    @property
    def significant(self) -> bool:
        return self.shared > NULL_SIGMAS * self.shared_sd


def variance_components(psi: ArrayLike, jac: FloatArray, cov: FloatArray,
                        kernel: FloatArray) -> VarianceComponents:
    """Moment estimates of (v_w, c_s) in C̃ = v_w I + c_s K from the fit's residuals ψ.

    The fit absorbs part of the errors: linearised, ψ = R ε with R = I − J A⁻¹ Jᵀ (``jac`` = J,
    N × p, normalised; ``cov`` = A⁻¹), so E[ψ ψᵀ] = v_w R Rᵀ + c_s R K Rᵀ. Matching the two
    quadratic forms ψᵀψ and ψᵀKψ to their expectations gives a 2 × 2 linear system for
    (v_w, c_s) (a MINQUE-style variance-component estimate): unbiased for the share the fit
    absorbs, which the plain pair average Σ K_ij ψ_i ψ_j / Σ K_ij² is not (over a circle round
    the beacon the fit takes the field's mean and first harmonic, most of a field correlated
    over more than the circle). ``shared_sd`` is the standard deviation of ĉ_s for white
    residuals of variance v̂_w, √(2 tr((Q R Rᵀ)²)) v̂_w with ĉ_s = ψᵀQψ. Everything is O(N² p):
    the traces reduce to p × p products.
    """
    e = np.asarray(psi, dtype=np.float64)
    n = len(e)
    if kernel.shape != (n, n) or jac.shape[0] != n:
        raise ValueError(f"kernel must be ({n}, {n}) and jac ({n}, p), got {kernel.shape}, {jac.shape}")
    if n < 3 * jac.shape[1]:
        return VarianceComponents(white=float(np.mean(e * e)) if n else 1.0, shared=0.0, shared_sd=math.inf)
    # R = I − U P Uᵀ is symmetric, S = R Rᵀ = I − U B Uᵀ with B = 2P − P G P; every trace below
    # reduces to p × p products of G = UᵀU, H = UᵀKU and F = UᵀK²U.
    u, p_ = jac, cov
    ku = kernel @ u
    g, h, f = u.T @ u, u.T @ ku, ku.T @ ku
    b = 2.0 * p_ - p_ @ g @ p_
    tr_k, tr_kk = float(np.trace(kernel)), float(np.sum(kernel * kernel))
    a11 = n - float(np.trace(b @ g))  # tr S
    a12 = tr_k - float(np.trace(b @ h))  # tr(K S) = tr(R K Rᵀ) = Σ K ∘ S
    a22 = tr_kk - 2.0 * float(np.trace(p_ @ f)) + float(np.trace(p_ @ h @ p_ @ h))  # tr((K R)²)
    q = np.array([float(e @ e), float(e @ (kernel @ e))])
    det = a11 * a22 - a12 * a12
    if not det > 1e-12 * max(a11 * a22, 1e-300):
        return VarianceComponents(white=float(np.mean(e * e)), shared=0.0, shared_sd=math.inf)
    ainv = np.array([[a22, -a12], [-a12, a11]]) / det
    v_w, c_s = (float(x) for x in ainv @ q)
    # ĉ_s = ψᵀQψ, Q = αI + βK; for white ψ (covariance v S): Var = 2 v² tr((Q S)²), with
    # tr(S²) = n − tr(C G), tr(K S²) = tr K − tr(C H) (S² = I − U C Uᵀ, C = 2B − B G B) and
    # tr((K S)²) = tr K² − 2 tr(B F) + tr(B H B H)
    alpha, beta = float(ainv[1, 0]), float(ainv[1, 1])
    c = 2.0 * b - b @ g @ b
    t_ss = n - float(np.trace(c @ g))
    t_kss = tr_k - float(np.trace(c @ h))
    t_ksks = tr_kk - 2.0 * float(np.trace(b @ f)) + float(np.trace(b @ h @ b @ h))
    var = 2.0 * (alpha * alpha * t_ss + 2.0 * alpha * beta * t_kss + beta * beta * t_ksks)
    sd = math.sqrt(max(var, 0.0)) * max(v_w, 1e-12)
    return VarianceComponents(white=v_w, shared=c_s, shared_sd=sd)


def sandwich_extra(cov: FloatArray, g: FloatArray, kernel: FloatArray) -> FloatArray:
    """A⁻¹ Gᵀ K G A⁻¹ (``cov`` = A⁻¹, p × p; ``g`` = W J, N × p): the covariance the correlated
    share adds per unit c_s. Symmetrised."""
    b = cov @ (g.T @ (kernel @ g)) @ cov
    return np.asarray(0.5 * (b + b.T), dtype=np.float64)


def honest_covariance(state: StateModel, sigma: float, sensors: FloatArray, z: FloatArray, x: FloatArray,
                      cost: float, cov_full: FloatArray, *, huber_k: float, shadowing_m: float,
                      shadowing_db: float, prior_count: int) -> tuple[float, FloatArray, float]:
    """The covariance of the fix ``x`` (its least-squares cost ``cost``, its covariance under
    white errors ``cov_full`` = A⁻¹) from the readings ``z`` at ``sensors``: v_w A⁻¹ + c_s A⁻¹
    Gᵀ K G A⁻¹, the shared share c_s from :func:`variance_components` (counted when significant)
    and at least (``shadowing_db`` / sigma)²; without a shared share v_w = max(1, χ²/dof) over the
    readings, the ``prior_count`` folded ones and the free parameters' priors. Returns (the
    readings' variance factor v_w + c_s, for the gate; the covariance; the widening of its
    position block's major axis)."""
    e = (z - state.predict_many(sensors, x)) / sigma
    w = huber_weights(e, huber_k)
    jac = state.jacobian_many(sensors, x) / sigma
    kernel = exponential_kernel(sensors, shadowing_m)
    vc = variance_components(w * e, jac, cov_full, kernel)
    floor = (shadowing_db / sigma) ** 2
    c_s = max(vc.shared if vc.significant else 0.0, floor)
    if c_s > 0.0:
        v_w = max(1.0, vc.white)  # the white share, never below the configured sigma
    else:
        dof = len(z) + prior_count + len(state.free) - state.dim
        v_w = max(1.0, cost / dof) if dof > 0 else 1.0
    cov = v_w * cov_full
    if c_s > 0.0:
        cov = cov + c_s * sandwich_extra(cov_full, jac * w[:, None], kernel)
    before = float(np.linalg.eigvalsh(cov_full[:2, :2])[-1])
    after = float(np.linalg.eigvalsh(cov[:2, :2])[-1])
    return v_w + c_s, cov, after / before if before > 0.0 else 1.0

