"""Kalman-filter equations for one scalar measurement of a static target: the EKF's pure core.

The state is the target's [north, east], plus the path-loss parameters an RSS model leaves
unknown (p = 2, 3 or 4; :mod:`companion.estimation.state`): every function takes x of shape
(p,), P and Q of shape (p, p) and H of shape (p,). As filterpy's ``kalman_filter.py``: functions
that take and return arrays (the class in :mod:`companion.estimation.ekf` only keeps state),
``ValueError`` on bad or inconsistent dimensions, and the innovation, its variance and the
Mahalanobis distance returned for gating and logs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from filterpy.kalman import update as kf_update
from numpy.typing import ArrayLike

from companion.estimation.types import FloatArray, Innovation

__all__ = ["EkfStep", "ekf_predict", "ekf_update", "innovation"]


def innovation(z: float, z_pred: float, h: ArrayLike, p: ArrayLike, r_var: float) -> Innovation:
    """Innovation, its variance and the Mahalanobis distance of one scalar measurement."""
    hv = np.asarray(h, dtype=np.float64)
    pm = np.asarray(p, dtype=np.float64)
    if hv.ndim != 1 or hv.shape[0] < 2:
        raise ValueError(f"H must have shape (p,) with p >= 2, got {hv.shape}")
    n = hv.shape[0]
    if pm.shape != (n, n):
        raise ValueError(f"P must have shape ({n}, {n}) like H, got {pm.shape}")
    nu = float(z) - float(z_pred)  # ν = z − h(x)
    s = float(hv @ pm @ hv) + float(r_var)  # S = H P Hᵀ + R
    return Innovation(nu=nu, s=s, mahalanobis=abs(nu) / math.sqrt(s) if s > 0 else math.inf)


def ekf_predict(x: ArrayLike, p: ArrayLike, q: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Static-target prediction: x⁻ = x (F = I), P⁻ = P + Q."""
    xv = np.array(x, dtype=np.float64)
    pm = np.asarray(p, dtype=np.float64)
    qm = np.asarray(q, dtype=np.float64)
    if xv.ndim != 1 or xv.shape[0] < 2:
        raise ValueError(f"x must have shape (p,) with p >= 2, got {xv.shape}")
    n = xv.shape[0]
    if pm.shape != (n, n) or qm.shape != (n, n):
        raise ValueError(f"P and Q must have shape ({n}, {n}) like x, got {pm.shape} and {qm.shape}")
    return xv, pm + qm


@dataclass(frozen=True, slots=True)
class EkfStep:
    """Result of :func:`ekf_update`: posterior x, P, the innovation and the gain."""

    x: FloatArray
    p: FloatArray
    innovation: Innovation
    gain: FloatArray


def ekf_update(
    x: ArrayLike, p: ArrayLike, z: float, *, z_pred: float, h: ArrayLike, r_var: float
) -> EkfStep:
    """EKF measurement update of a scalar measurement linearised at x.

    ν = z − h(x), S = H P Hᵀ + R, K = P Hᵀ S⁻¹, x⁺ = x + K ν, P⁺ = (I − KH) P (I − KH)ᵀ + K R Kᵀ
    (Joseph form). The state/covariance step is filterpy's linear ``update`` fed with the
    equivalent linear measurement z_lin = ν + H x, so that z_lin − H x = ν.
    """
    xv = np.array(x, dtype=np.float64)
    pm = np.asarray(p, dtype=np.float64)
    hv = np.asarray(h, dtype=np.float64)
    if xv.ndim != 1 or xv.shape != hv.shape:
        raise ValueError(f"x must have the shape of H, got {xv.shape} and {hv.shape}")
    inn = innovation(z, z_pred, hv, pm, r_var)
    n = xv.shape[0]
    hm = hv.reshape(1, n)
    z_lin = np.array([inn.nu + float(hv @ xv)])
    out: Any = kf_update(xv, pm, z_lin, np.array([[float(r_var)]]), hm, return_all=True)
    x_new, p_new, _y, k_gain = out[0], out[1], out[2], out[3]
    p_new = 0.5 * (p_new + p_new.T)
    return EkfStep(
        x=np.asarray(x_new, dtype=np.float64).reshape(n),
        p=np.asarray(p_new, dtype=np.float64),
        innovation=inn,
        gain=np.asarray(k_gain, dtype=np.float64).reshape(n),
    )
