"""Log-normal shadowing for the simulated RSS beacon of ``companion sim`` (``sim.truth_shadowing_*``).

A zero-mean stationary field S(x) in dB over the receiver's position x = (north, east, down),
with the exponential correlation of measured shadowing, E[S(x) S(x + d)] = sigma^2 exp(-|d| / L)
(Gudmundson): correlated over the ``L`` metres of ``sim.truth_shadowing_m``, independent of the
measurement noise, and the same at the same place whenever the vehicle comes back. Drawn as M
random Fourier features,

    S(x) = sigma sqrt(2 / M) sum_m cos(w_m . x + phi_m),   phi_m ~ U(0, 2 pi),

with w_m from the kernel's spectral density: in three dimensions the Fourier transform of
exp(-|d| / L) is proportional to (1 + L^2 |w|^2)^-2, a multivariate Cauchy (Student t, one
degree of freedom) scaled by 1 / L, i.e. w = g / (L sqrt(u)) with g ~ N(0, I_3), u ~ chi^2_1.
The expectation of cos(w . d) over that law is exp(-|d| / L), so over the draws of the field
the covariance is the kernel exactly. (The mock autopilot's beacon has its own implementation
of the same model, ``sitl_mock/shadowing.py``.)
"""

from __future__ import annotations

import math

import numpy as np

from companion.maths.bernstein import FloatArray

N_FEATURES = 256


class Shadowing:
    """One draw of the shadowing field (dB); ``at(sensor_ned_m)`` is its value there."""

    def __init__(self, sigma_db: float, correlation_m: float, rng: np.random.Generator,
                 n_features: int = N_FEATURES) -> None:
        if not (sigma_db >= 0.0 and math.isfinite(sigma_db)):
            raise ValueError(f"sigma_db must be finite and >= 0, got {sigma_db}")
        if not (correlation_m > 0.0 and math.isfinite(correlation_m)):
            raise ValueError(f"correlation_m must be finite and > 0, got {correlation_m}")
        if n_features < 1:
            raise ValueError(f"n_features must be >= 1, got {n_features}")
        gauss = rng.standard_normal((n_features, 3))
        chi2 = rng.chisquare(1.0, n_features)
        self.sigma_db = float(sigma_db)
        self.correlation_m = float(correlation_m)
        self.frequencies = gauss / (correlation_m * np.sqrt(chi2))[:, None]  # rad/m, shape (M, 3)
        self.phases = rng.uniform(0.0, 2.0 * math.pi, n_features)
        self.amplitude = sigma_db * math.sqrt(2.0 / n_features)

    def at(self, sensor_ned_m: FloatArray) -> FloatArray:
        """The field at positions of shape (3,) or (..., 3)."""
        x = np.asarray(sensor_ned_m, dtype=float)
        if x.shape[-1] != 3:
            raise ValueError(f"positions must have a last axis of 3 (north, east, down), got {x.shape}")
        return self.amplitude * np.cos(x @ self.frequencies.T + self.phases).sum(axis=-1)
