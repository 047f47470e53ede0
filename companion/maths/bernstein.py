"""Bernstein polynomial algebra on an interval [t0, tf].

A Bernstein polynomial of order m with control points ``cp`` (shape ``(m+1,)`` or
``(m+1, d)``) is ``p(t) = sum_j cp[j] * b_{j,m}(t)`` with
``b_{j,m}(t) = C(m, j) (t - t0)^j (tf - t)^(m-j) / (tf - t0)^m`` (paper eq. Bernsteinbasis).

Every builder returns a constant numpy matrix, so the same matrix multiplies numeric control
points (numpy) or symbolic ones (CasADi ``SX``/``MX``): constraints act on control points.
Functions that combine control points (:func:`product`, :func:`de_casteljau`) use only
``+``, ``*`` and indexing, so they too work on both.

References: Cichella et al., "Optimal Motion Planning for Differentially Flat Systems Using
Bernstein Approximation" (2017); Farouki, "The Bernstein polynomial basis: a centennial
retrospective" (2012).
"""

from __future__ import annotations

from functools import lru_cache
from math import comb
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def _check_order(m: int) -> None:
    if m < 0:
        raise ValueError(f"order must be >= 0, got {m}")


def _check_interval(t0: float, tf: float) -> None:
    if not tf > t0:
        raise ValueError(f"interval end must be greater than start, got [{t0}, {tf}]")


@lru_cache(maxsize=256)
def _binomials(m: int) -> FloatArray:
    out = np.array([comb(m, j) for j in range(m + 1)], dtype=float)
    out.setflags(write=False)
    return out


def basis(m: int, t: ArrayLike, t0: float = 0.0, tf: float = 1.0) -> FloatArray:
    """Bernstein basis ``b_{j,m}(t)`` for each ``t``: shape ``(len(t), m+1)``.

    Evaluated directly from the definition; used as an independent check of de Casteljau and
    for building sampling matrices (``p(t_k) = basis(m, t_k) @ cp``).
    """
    _check_order(m)
    _check_interval(t0, tf)
    tau = (np.atleast_1d(np.asarray(t, dtype=float)) - t0) / (tf - t0)
    j = np.arange(m + 1)
    return _binomials(m) * tau[:, None] ** j * (1.0 - tau[:, None]) ** (m - j)


def de_casteljau(cp: Any, tau: float | Any) -> Any:
    """Evaluate at normalised time ``tau`` in [0, 1] by de Casteljau's algorithm.

    Numerically stable (convex combinations only). ``cp`` may be a numpy array of shape
    ``(m+1,)``/``(m+1, d)`` or a CasADi matrix with m+1 rows; ``tau`` may be symbolic.
    """
    rows = [cp[i, :] if _is_casadi(cp) or np.ndim(cp) == 2 else cp[i] for i in range(cp.shape[0])]
    while len(rows) > 1:
        rows = [(1 - tau) * a + tau * b for a, b in zip(rows[:-1], rows[1:], strict=True)]
    return rows[0]


def evaluate(cp: ArrayLike, t: ArrayLike, t0: float = 0.0, tf: float = 1.0) -> FloatArray:
    """Evaluate numeric control points at times ``t`` (vectorised de Casteljau).

    Returns shape ``(len(t),)`` for 1-D control points, ``(len(t), d)`` otherwise.
    """
    c = np.asarray(cp, dtype=float)
    _check_interval(t0, tf)
    tau = (np.atleast_1d(np.asarray(t, dtype=float)) - t0) / (tf - t0)
    squeeze = c.ndim == 1
    pts = c[:, None] if squeeze else c
    # work array (len(t), m+1, d)
    w = np.broadcast_to(pts, (tau.size, *pts.shape)).copy()
    tt = tau[:, None, None]
    for r in range(pts.shape[0] - 1, 0, -1):
        w = (1.0 - tt) * w[:, :r, :] + tt * w[:, 1 : r + 1, :]
    out = w[:, 0, :]
    return out[:, 0] if squeeze else out


@lru_cache(maxsize=256)
def _derivative_matrix_unit(m: int) -> FloatArray:
    if m < 1:
        raise ValueError(f"derivative needs order >= 1, got {m}")
    d = np.zeros((m + 1, m))
    idx = np.arange(m)
    d[idx, idx] = -float(m)
    d[idx + 1, idx] = float(m)
    d.setflags(write=False)
    return d


def derivative_matrix(m: int, t0: float = 0.0, tf: float = 1.0) -> FloatArray:
    """Differentiation matrix ``D_m`` of shape ``(m+1, m)`` (paper eq. derivatives).

    The derivative of ``cp`` (order m) has control points ``D_m.T @ cp`` (order m-1):
    ``c'_j = m / (tf - t0) * (c_{j+1} - c_j)``. With a symbolic horizon, build it on the
    unit interval and divide by ``tf - t0``.
    """
    _check_interval(t0, tf)
    return _derivative_matrix_unit(m) / (tf - t0)


def derivative(cp: Any, t0: float | Any = 0.0, tf: float | Any = 1.0) -> Any:
    """Control points of the derivative (order m-1). ``tf - t0`` may be symbolic."""
    if not (_is_casadi(t0) or _is_casadi(tf)):
        _check_interval(t0, tf)
    m = cp.shape[0] - 1
    if _is_casadi(cp):
        return (_derivative_matrix_unit(m).T @ cp) / (tf - t0)
    if m < 1:
        raise ValueError(f"derivative needs order >= 1, got {m}")
    # Numerically the same as D_m.T @ cp, but a BLAS product with fused multiply-adds turns
    # m*c - m*c into the rounding error of m*c (e.g. -3e-16): equal control points must give
    # an exactly zero derivative and non-decreasing ones a non-negative one (density.py).
    return m * np.diff(np.asarray(cp, dtype=float), axis=0) / (tf - t0)


@lru_cache(maxsize=256)
def elevation_matrix(m: int, m_el: int) -> FloatArray:
    """Degree-elevation matrix ``E_{m,m_el}`` of shape ``(m+1, m_el+1)`` (paper eq. degelevmatrix).

    ``e_{i,i+j} = C(m_el - m, j) C(m, i) / C(m_el, i + j)``; the elevated control points are
    ``E.T @ cp`` and describe the same polynomial exactly. Each elevated point is a convex
    combination of the original ones (columns sum to one).
    """
    _check_order(m)
    if m_el < m:
        raise ValueError(f"elevated order {m_el} must be >= order {m}")
    e = np.zeros((m + 1, m_el + 1))
    r = m_el - m
    for i in range(m + 1):
        for j in range(r + 1):
            e[i, i + j] = comb(r, j) * comb(m, i) / comb(m_el, i + j)
    e.setflags(write=False)
    return e


def elevate(cp: Any, m_el: int) -> Any:
    """Control points of the same polynomial at order ``m_el`` (exact)."""
    return elevation_matrix(cp.shape[0] - 1, m_el).T @ cp


@lru_cache(maxsize=256)
def _product_weights(m: int, n: int) -> tuple[tuple[tuple[int, int, float], ...], ...]:
    out = []
    for k in range(m + n + 1):
        terms = []
        for j in range(max(0, k - n), min(m, k) + 1):
            terms.append((j, k - j, comb(m, j) * comb(n, k - j) / comb(m + n, k)))
        out.append(tuple(terms))
    return tuple(out)


def product(f: Any, g: Any) -> list[Any]:
    """Control points of ``f(t) g(t)`` (order m + n) from scalar control points f, g.

    ``c_k = sum_j C(m,j) C(n,k-j) / C(m+n,k) f_j g_{k-j}`` (paper, product of Bernstein
    polynomials). Accepts 1-D numpy arrays or CasADi column vectors; returns a list of
    m+n+1 entries (numbers or symbols); wrap with ``np.array`` or ``ca.vertcat``.
    """
    m = f.shape[0] - 1
    n = g.shape[0] - 1
    return [sum(w * f[j] * g[i] for j, i, w in terms) for terms in _product_weights(m, n)]


def product_np(f: ArrayLike, g: ArrayLike) -> FloatArray:
    """Numeric :func:`product` returning a numpy array."""
    return np.array(product(np.asarray(f, dtype=float), np.asarray(g, dtype=float)), dtype=float)


def integral(cp: Any, t0: float | Any = 0.0, tf: float | Any = 1.0) -> Any:
    """Definite integral over [t0, tf]: ``(tf - t0)/(m + 1) * sum_j cp_j`` (paper eq. integralbezier).

    Every basis polynomial integrates to ``(tf - t0) / (m + 1)``.
    """
    m = cp.shape[0] - 1
    if _is_casadi(cp):
        import casadi as ca

        return (tf - t0) / (m + 1) * ca.sum1(cp)
    return (tf - t0) / (m + 1) * np.sum(np.asarray(cp), axis=0)


def squared_norm(cp: Any) -> Any:
    """Control points (order 2m) of ``||p(t)||^2`` for vector control points ``cp`` (m+1, d)."""
    d = cp.shape[1]
    cols = [product(cp[:, k], cp[:, k]) for k in range(d)]
    total = [sum(c[i] for c in cols) for i in range(len(cols[0]))]
    return _stack_like(cp, total)


def speed_squared(cp: Any, horizon_s: float | Any) -> Any:
    """Control points (order 2(m-1)) of ``||p'(t)||^2`` on an interval of length ``horizon_s``."""
    return squared_norm(derivative(cp, 0.0, horizon_s))


def accel_squared(cp: Any, horizon_s: float | Any) -> Any:
    """Control points (order 2(m-2)) of ``||p''(t)||^2`` on an interval of length ``horizon_s``."""
    return squared_norm(derivative(derivative(cp, 0.0, horizon_s), 0.0, horizon_s))


def distance_squared(cp: Any, centre: Any) -> Any:
    """Control points (order 2m) of ``||p(t) - centre||^2``.

    Since the basis sums to one, subtracting ``centre`` from every control point shifts the
    whole polynomial.
    """
    if _is_casadi(cp):
        import casadi as ca

        row = ca.reshape(ca.vertcat(*[centre[k] for k in range(cp.shape[1])]), 1, cp.shape[1])
        shifted = cp - ca.repmat(row, cp.shape[0], 1)
    else:
        shifted = np.asarray(cp, dtype=float) - np.asarray(centre, dtype=float)[None, :]
    return squared_norm(shifted)


def _is_casadi(x: Any) -> bool:
    return type(x).__module__.startswith("casadi")


def _stack_like(like: Any, items: list[Any]) -> Any:
    if _is_casadi(like):
        import casadi as ca

        return ca.vertcat(*items)
    return np.array(items, dtype=float)
