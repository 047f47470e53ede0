"""Fisher information of a planned path (paper eq. fim and Remark 2).

For a static target p* in the horizontal plane and a sensor at horizontal position p_k and
height h above the target, write Delta_k = p_k - p_hat and the slant range
r_k = sqrt(|Delta_k|^2 + h^2). With a measurement model z = g(p*) + N(0, sigma^2) the Fisher
information from K measurements is I = sum_k H_k^T H_k / sigma^2, H_k = dg/dp*.

- Range, g = r: H_k = -Delta_k^T / r_k, so H^T H = Delta Delta^T / r^2.
- RSS, g = P0 - 10 n log10(r / d0): H_k = (10 n / ln 10) Delta_k^T / r_k^2, so
  H^T H = (10 n / ln 10)^2 Delta Delta^T / r^4.

For a sum of rank-one terms a_k a_k^T, Cauchy-Binet gives the closed form
det I = sum_{k<j} (a_k x a_j)^2, i.e. sum_{k<j} (dx_k dy_j - dx_j dy_k)^2 / (w_k w_j) / sigma^4
with w = r^2 for range and w = r^4 (times the RSS gain) for RSS. The paper's
1/(r_k^4 r_j^4) form is therefore the RSS case; for range it is 1/(r_k^2 r_j^2).

The functions take numpy arrays or CasADi matrices (points of shape (K, 2)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from companion.maths.bernstein import FloatArray

Kind = Literal["range", "rss"]


@dataclass(frozen=True, slots=True)
class FimModel:
    """What the FIM needs of a measurement model: kind, noise and (RSS) path-loss exponent."""

    kind: Kind
    sigma: float
    path_loss_exponent: float = 2.0

    def __post_init__(self) -> None:
        if self.kind not in ("range", "rss"):
            raise ValueError(f"kind must be 'range' or 'rss', got {self.kind!r}")
        if not self.sigma > 0:
            raise ValueError(f"sigma must be > 0, got {self.sigma}")
        if not self.path_loss_exponent > 0:
            raise ValueError(f"path_loss_exponent must be > 0, got {self.path_loss_exponent}")

    @property
    def gain(self) -> float:
        """Squared Jacobian gain: 1 for range, (10 n / ln 10)^2 for RSS."""
        return 1.0 if self.kind == "range" else (10.0 * self.path_loss_exponent / math.log(10)) ** 2

    @property
    def range_power(self) -> int:
        """Power of the slant range in the weight w_k: 2 for range, 4 for RSS."""
        return 2 if self.kind == "range" else 4


def _sum(x: Any) -> Any:
    if type(x).__module__.startswith("casadi"):
        import casadi as ca

        return ca.sum1(x)
    return np.sum(x, axis=0)


def _terms(points: Any, target: Any, altitude_m: float | Any, model: FimModel) -> tuple[Any, Any, Any]:
    dx = points[:, 0] - target[0]
    dy = points[:, 1] - target[1]
    r2 = dx * dx + dy * dy + altitude_m * altitude_m
    w = r2 if model.range_power == 2 else r2 * r2
    return dx, dy, w


def fim_entries(points: Any, target: Any, altitude_m: float | Any, model: FimModel) -> tuple[Any, Any, Any]:
    """(I_xx, I_xy, I_yy) of the FIM for measurements at ``points`` (K, 2)."""
    dx, dy, w = _terms(points, target, altitude_m, model)
    s = model.gain / model.sigma**2
    return s * _sum(dx * dx / w), s * _sum(dx * dy / w), s * _sum(dy * dy / w)


def fim_matrix(points: FloatArray, target: FloatArray, altitude_m: float, model: FimModel) -> FloatArray:
    """The 2x2 FIM as a numpy array."""
    ixx, ixy, iyy = fim_entries(np.asarray(points, float), np.asarray(target, float), altitude_m, model)
    return np.array([[ixx, ixy], [ixy, iyy]], dtype=float)


def fim_from_jacobians(jacobians: FloatArray, sigma: float) -> FloatArray:
    """I = sum_k H_k^T H_k / sigma^2 from Jacobian rows ``(K, 2)`` of any measurement model."""
    h = np.asarray(jacobians, dtype=float)
    if h.ndim != 2 or h.shape[1] != 2:
        raise ValueError(f"jacobians must have shape (K, 2), got {h.shape}")
    return (h.T @ h) / sigma**2


def fim_det(points: Any, target: Any, altitude_m: float | Any, model: FimModel,
            prior: FloatArray | Any | None = None) -> Any:
    """det(prior + I) from the entries (numpy or CasADi). ``prior`` is a 2x2 information matrix."""
    ixx, ixy, iyy = fim_entries(points, target, altitude_m, model)
    if prior is not None:
        ixx = ixx + prior[0, 0]
        ixy = ixy + prior[0, 1]
        iyy = iyy + prior[1, 1]
    return ixx * iyy - ixy * ixy


def fim_det_closed_form(points: FloatArray, target: FloatArray, altitude_m: float,
                        model: FimModel) -> float:
    """The paper's pairwise closed form, sum_{k<j} (dx_k dy_j - dx_j dy_k)^2 / (w_k w_j), scaled.

    O(K^2); used to check :func:`fim_det` and to document the paper's formula.
    """
    dx, dy, w = _terms(np.asarray(points, float), np.asarray(target, float), altitude_m, model)
    cross = dx[:, None] * dy[None, :] - dx[None, :] * dy[:, None]
    pair = cross**2 / (w[:, None] * w[None, :])
    s = model.gain / model.sigma**2
    return float(s * s * np.sum(np.triu(pair, k=1)))


def _is_casadi(x: Any) -> bool:
    return type(x).__module__.startswith("casadi")


def _log10(x: Any) -> Any:
    if _is_casadi(x):
        import casadi as ca

        return ca.log10(x)
    return np.log10(x)


def rss_full_rows(points: Any, target: Any, altitude_m: float | Any, path_loss_exponent: float | Any,
                  d0_m: float, unknown: tuple[str, ...]) -> list[Any]:
    """The columns of the RSS Jacobian over [north, east, P0?, n?] at ``points`` (K, 2).

    z = P0 − 10 n log10(r / d0): ∂z/∂target = (10 n / ln 10) Δ / r² (Δ = point − target),
    ∂z/∂P0 = 1, ∂z/∂n = −10 log10(r / d0); ``unknown`` names the parameters estimated ("p0",
    "n", in that order). Each entry is a (K,) column (the P0 column the scalar 1).
    """
    dx = points[:, 0] - target[0]
    dy = points[:, 1] - target[1]
    r2 = dx * dx + dy * dy + altitude_m * altitude_m
    c = 10.0 * path_loss_exponent / math.log(10.0)
    cols: list[Any] = [c * dx / r2, c * dy / r2]
    for name in unknown:
        if name == "p0":
            cols.append(1.0)
        elif name == "n":
            cols.append(-5.0 * _log10(r2 / (d0_m * d0_m)))
        else:
            raise ValueError(f"unknown path-loss parameter {name!r} (p0 or n)")
    return cols


def schur_position_information(points: Any, target: Any, altitude_m: float | Any,
                               path_loss_exponent: float | Any, d0_m: float, unknown: tuple[str, ...],
                               prior: Any, scale: float | Any) -> tuple[Any, Any, Any]:
    """(J_xx, J_xy, J_yy) of the position's information with the path loss marginalised.

    J = prior + scale Σ_k a_k a_kᵀ over [north, east, P0?, n?] (``prior`` the full (2+q) × (2+q)
    information, a_k the rows of :func:`rss_full_rows`, ``scale`` = readings per point / σ²),
    and the position's information is the Schur complement J_pp − J_pq J_qq⁻¹ J_qp: the inverse
    of the position block of J⁻¹. A path at constant range from the target (an orbit) adds
    nothing to it that it does not also give P0, and the complement sees that. numpy or CasADi.
    """
    cols = rss_full_rows(points, target, altitude_m, path_loss_exponent, d0_m, unknown)
    q = len(unknown)
    k = points.shape[0]
    if q not in (1, 2):
        raise ValueError(f"need one or two path-loss unknowns, got {unknown!r}")

    def entry(i: int, j: int) -> Any:
        a, b = cols[i], cols[j]
        if isinstance(a, float) and isinstance(b, float):
            s: Any = a * b * k
        elif isinstance(a, float):
            s = a * _sum(b)
        elif isinstance(b, float):
            s = b * _sum(a)
        else:
            s = _sum(a * b)
        return prior[i, j] + scale * s

    upper = {(i, j): entry(i, j) for i in range(2 + q) for j in range(i, 2 + q)}
    J: list[list[Any]] = [[upper[(min(i, j), max(i, j))] for j in range(2 + q)] for i in range(2 + q)]
    if q == 1:
        d = J[2][2]
        return (J[0][0] - J[0][2] * J[0][2] / d, J[0][1] - J[0][2] * J[1][2] / d,
                J[1][1] - J[1][2] * J[1][2] / d)
    a, b, c = J[2][2], J[2][3], J[3][3]
    det = a * c - b * b
    # J_pq J_qq^-1 J_qp with J_qq^-1 = [[c, -b], [-b, a]] / det
    def quad(i: int, j: int) -> Any:
        return (J[i][2] * (c * J[j][2] - b * J[j][3]) + J[i][3] * (a * J[j][3] - b * J[j][2])) / det

    return J[0][0] - quad(0, 0), J[0][1] - quad(0, 1), J[1][1] - quad(1, 1)


def schur_complement(information: FloatArray, n_position: int = 2) -> FloatArray:
    """The position block's Schur complement I_pp − I_pq I_qq⁻¹ I_qp of a full information."""
    info = np.asarray(information, dtype=float)
    if info.shape[0] == n_position:
        return info.copy()
    p, q = info[:n_position, :n_position], info[n_position:, n_position:]
    pq = info[:n_position, n_position:]
    return p - pq @ np.linalg.solve(q, pq.T)
