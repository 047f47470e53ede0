"""Log-normal shadowing: a seeded, spatially correlated field in dB, added to the simulated RSS.

The field S(x) over the receiver's position x (local NED, metres) is a zero-mean stationary
random field with the exponential (Gudmundson) correlation E[S(x) S(x + d)] = sigma^2
exp(-|d| / L): the model of shadowing measured along a path, correlated over a few metres.
It is drawn as a sum of random Fourier features (Rahimi & Recht, 2007):

    S(x) = sigma sqrt(2 / M) sum_m cos(w_m . x + phi_m),  phi_m ~ U(0, 2 pi),

with the frequencies w_m drawn from the kernel's spectral density. The d-dimensional Fourier
transform of exp(-|d| / L) is proportional to (1 + L^2 |w|^2)^(-(d + 1) / 2): a multivariate
Student t with one degree of freedom (a multivariate Cauchy) scaled by 1 / L, drawn as
g / (L sqrt(u)), g ~ N(0, I_3), u ~ chi^2_1. Over the draws of the field the covariance is
exactly the kernel; for one field, sigma^2 is its variance over space and L its correlation
distance (the lag at which the correlation falls to 1/e).
"""

from __future__ import annotations

import math

import numpy as np

FEATURES = 256
"""Random Fourier features per field: enough for a Gaussian-looking value at a point."""


class ShadowingField:
    """A field of log-normal shadowing (dB) over 3-D positions, drawn once from ``rng``."""

    def __init__(self, sigma_db: float, correlation_m: float, rng: np.random.Generator,
                 features: int = FEATURES) -> None:
        if sigma_db < 0 or not math.isfinite(sigma_db):
            raise ValueError(f"shadowing sigma must be >= 0, got {sigma_db}")
        if correlation_m <= 0 or not math.isfinite(correlation_m):
            raise ValueError(f"shadowing correlation distance must be > 0, got {correlation_m}")
        if features < 1:
            raise ValueError(f"features must be >= 1, got {features}")
        self.sigma_db = float(sigma_db)
        self.correlation_m = float(correlation_m)
        g = rng.standard_normal((features, 3))
        u = rng.chisquare(1.0, features)
        self._omega = g / (self.correlation_m * np.sqrt(u))[:, None]
        self._phase = rng.uniform(0.0, 2.0 * math.pi, features)
        self._scale = self.sigma_db * math.sqrt(2.0 / features)

    def value_db(self, pos_ned_m: tuple[float, float, float]) -> float:
        """The field at one position."""
        arg = self._omega @ np.asarray(pos_ned_m, dtype=float) + self._phase
        return float(self._scale * np.sum(np.cos(arg)))

    def values_db(self, pos_ned_m: np.ndarray) -> np.ndarray:
        """The field at positions of shape (..., 3)."""
        p = np.asarray(pos_ned_m, dtype=float)
        return self._scale * np.cos(p @ self._omega.T + self._phase).sum(axis=-1)
