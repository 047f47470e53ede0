"""Measurement models of the beacon: slant range and RSS (log-distance path loss).

Pure math: numpy only, no I/O. Frames and units follow DESIGN.md: local NED metres, the target
(beacon) is on the ground at ``down = 0`` and is described by its horizontal position
``target_ne = [north_m, east_m]``; the sensor (the vehicle's receiver) is at
``sensor_ned = [north_m, east_m, down_m]`` with ``down_m < 0`` above the ground.

Geometry (DESIGN.md "Slant range")::

    Δ = target_ne − sensor_ne                  horizontal offset, shape (2,)
    h = −down_m                                height of the sensor above the target's ground
    r = sqrt(‖Δ‖² + h²)                        slant range

Models (z is the measurement, in the model's own unit)::

    range:  z = r + N(0, σ_m²)                                  ∂z/∂target = Δᵀ / r
    RSS:    z = P0 − 10 n log10(r / d0) + N(0, σ_dB²)           ∂z/∂target = −10 n / ln 10 · Δᵀ / r²

The Jacobians are with respect to the target's north/east (the estimator's unknowns); the
Jacobian with respect to the sensor's horizontal position is their negative. ``fim.py`` builds
the Fisher information ``I = Σ Hᵀ H / σ²`` from ``jacobian_many``.

With the path loss unknown (an RSS beacon in the field: the transmitter's power and the terrain),
P0 and n join the unknowns; the Jacobian with respect to them is::

    ∂z/∂P0 = 1                ∂z/∂n = −10 log10(r / d0)

(:meth:`RssModel.jacobian_full_many`). ``RssModel`` carries the prior spreads of P0 and n
(``p0_spread_db``, ``path_loss_exponent_spread``; 0 = known exactly); the estimator reads them.

Validation is cheap and allocation-free (``reject_reason`` uses :mod:`math` only) because it
runs for every incoming measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.errors import InputError

__all__ = [
    "RSS_ABSOLUTE_MAX_DBM",
    "RSS_ABOVE_P0_MAX_DB",
    "RSS_ABSOLUTE_MIN_DBM",
    "RSS_FADE_MARGIN_SIGMA",
    "RSS_PRIOR_SPREADS",
    "MeasurementKind",
    "MeasurementModel",
    "RangeModel",
    "RssModel",
    "horizontal_range_from_slant",
    "slant_range",
    "slant_range_many",
]

MeasurementKind = Literal["range", "rss"]

FloatArray = NDArray[np.float64]

#: Slant ranges below this are floored before dividing (only reachable with the sensor on the
#: ground exactly over the beacon); keeps Jacobians finite.
MIN_SLANT_M = 1e-6

#: A received power outside this window is not a plausible radio reading whatever the model
#: (receiver sensitivity floors sit near −130 dBm; nothing we receive is stronger than +30 dBm).
RSS_ABSOLUTE_MIN_DBM = -150.0
RSS_ABSOLUTE_MAX_DBM = 30.0

#: An RSS reading is "beyond max range" when it is weaker than the model's prediction at
#: ``max_range_m`` by more than this many σ_dB (allowing for fading at the edge of coverage).
RSS_FADE_MARGIN_SIGMA = 4.0

#: A reading stronger than the nominal P0 by more than this is not a reading of this beacon: it
#: would put the receiver within d0 · 10^(−30 / (10 n)) of the transmitter (5 cm at n = 2.3).
RSS_ABOVE_P0_MAX_DB = 30.0

#: With P0 or n unknown, the "beyond max range" edge is taken at the weakest parameters this many
#: prior spreads away from the nominal ones (P0 − k·spread, n + k·spread).
RSS_PRIOR_SPREADS = 3.0

_LN10 = math.log(10.0)


def _as_sensor(sensor_ned: ArrayLike) -> FloatArray:
    s = np.asarray(sensor_ned, dtype=np.float64)
    if s.shape != (3,):
        raise ValueError(f"sensor_ned must have shape (3,), got {s.shape}")
    return s


def _as_sensors(sensors_ned: ArrayLike) -> FloatArray:
    s = np.asarray(sensors_ned, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 3:
        raise ValueError(f"sensors_ned must have shape (N, 3), got {s.shape}")
    return s


def _as_target(target_ne: ArrayLike) -> FloatArray:
    t = np.asarray(target_ne, dtype=np.float64)
    if t.shape != (2,):
        raise ValueError(f"target_ne must have shape (2,), got {t.shape}")
    return t


def slant_range(sensor_ned: ArrayLike, target_ne: ArrayLike) -> float:
    """Slant range r = sqrt(‖Δ‖² + down²) from the sensor to a target on the ground (down = 0)."""
    s = _as_sensor(sensor_ned)
    t = _as_target(target_ne)
    return math.sqrt((t[0] - s[0]) ** 2 + (t[1] - s[1]) ** 2 + s[2] ** 2)


def slant_range_many(sensors_ned: ArrayLike, target_ne: ArrayLike) -> FloatArray:
    """Vectorised :func:`slant_range`: sensors (N, 3) → ranges (N,)."""
    s = _as_sensors(sensors_ned)
    t = _as_target(target_ne)
    delta = t[None, :] - s[:, :2]
    return np.sqrt(np.einsum("ij,ij->i", delta, delta) + s[:, 2] ** 2)


def _geometry_many(sensors_ned: ArrayLike, target_ne: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Return (Δ (N, 2), r (N,)) with r floored at MIN_SLANT_M."""
    s = _as_sensors(sensors_ned)
    t = _as_target(target_ne)
    delta = t[None, :] - s[:, :2]
    r = np.sqrt(np.einsum("ij,ij->i", delta, delta) + s[:, 2] ** 2)
    return delta, np.maximum(r, MIN_SLANT_M)


def horizontal_range_from_slant(slant_m: float, altitude_m: float) -> float:
    """Horizontal distance d = sqrt(slant² − altitude²) to a target on the ground.

    Policy when ``slant_m < |altitude_m|`` (possible with noise when the vehicle is nearly
    overhead): return 0.0, i.e. "directly below", never NaN. The sign of ``altitude_m`` is
    ignored (height above ground or NED down both work). Raises :class:`InputError` for a
    non-finite or negative slant range, ``ValueError`` for a non-finite altitude.
    """
    if not math.isfinite(slant_m) or slant_m < 0.0:
        raise InputError(f"slant range must be finite and >= 0, got {slant_m!r}")
    if not math.isfinite(altitude_m):
        raise ValueError(f"altitude must be finite, got {altitude_m!r}")
    d2 = slant_m * slant_m - altitude_m * altitude_m
    return math.sqrt(d2) if d2 > 0.0 else 0.0


@runtime_checkable
class MeasurementModel(Protocol):
    """What the estimator, the FIM and the simulator need from a measurement model."""

    @property
    def kind(self) -> MeasurementKind:
        """``"range"`` (z in metres) or ``"rss"`` (z in dBm)."""
        ...

    @property
    def sigma(self) -> float:
        """Standard deviation of the measurement noise, in the measurement's own unit."""
        ...

    @property
    def max_range_m(self) -> float:
        """Slant range beyond which readings are rejected."""
        ...

    def predict(self, sensor_ned: ArrayLike, target_ne: ArrayLike) -> float:
        """Noise-free measurement h(target) from a sensor at ``sensor_ned``."""
        ...

    def predict_many(self, sensors_ned: ArrayLike, target_ne: ArrayLike) -> FloatArray:
        """Vectorised predict: sensors (N, 3) → (N,)."""
        ...

    def jacobian(self, sensor_ned: ArrayLike, target_ne: ArrayLike) -> FloatArray:
        """∂h/∂[target_north, target_east], shape (2,)."""
        ...

    def jacobian_many(self, sensors_ned: ArrayLike, target_ne: ArrayLike) -> FloatArray:
        """Vectorised Jacobian: sensors (N, 3) → (N, 2)."""
        ...

    def reject_reason(self, z: float) -> str | None:
        """Why ``z`` is unusable (``None`` when it is fine). Cheap: safe in a hot path."""
        ...

    def check(self, z: float) -> float:
        """Return ``float(z)`` or raise :class:`InputError` with the reject reason."""
        ...

    def to_range(self, z: float) -> float:
        """Invert a measurement to the slant range it implies (metres)."""
        ...

    def from_range(self, range_m: float) -> float:
        """Noise-free measurement at slant range ``range_m`` (the inverse of ``to_range``)."""
        ...


def _checked(model: MeasurementModel, z: float) -> float:
    """``z`` as a float, or InputError with the model's reason for rejecting it."""
    reason = model.reject_reason(z)
    if reason is not None:
        raise InputError(reason)
    return float(z)


def _require_positive(name: str, value: float) -> None:
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")


@dataclass(frozen=True, slots=True, kw_only=True)
class RangeModel:
    """Slant range with additive Gaussian noise: z = r + N(0, sigma_m²), z in metres."""

    sigma_m: float
    max_range_m: float

    def __post_init__(self) -> None:
        _require_positive("sigma_m", self.sigma_m)
        _require_positive("max_range_m", self.max_range_m)

    @property
    def kind(self) -> MeasurementKind:
        return "range"

    @property
    def sigma(self) -> float:
        return self.sigma_m

    def predict(self, sensor_ned: ArrayLike, target_ne: ArrayLike) -> float:
        return slant_range(sensor_ned, target_ne)

    def predict_many(self, sensors_ned: ArrayLike, target_ne: ArrayLike) -> FloatArray:
        return slant_range_many(sensors_ned, target_ne)

    def jacobian(self, sensor_ned: ArrayLike, target_ne: ArrayLike) -> FloatArray:
        return self.jacobian_many(_as_sensor(sensor_ned)[None, :], target_ne)[0]

    def jacobian_many(self, sensors_ned: ArrayLike, target_ne: ArrayLike) -> FloatArray:
        # ∂r/∂t = Δᵀ / r   (Δ = t − s_ne; the height term does not depend on t)
        delta, r = _geometry_many(sensors_ned, target_ne)
        return delta / r[:, None]

    def reject_reason(self, z: float) -> str | None:
        if not math.isfinite(z):
            return f"range is not finite ({z!r})"
        if z <= 0.0:
            return f"range must be > 0 m, got {z!r}"
        if z > self.max_range_m:
            return f"range {z:g} m beyond max_range_m {self.max_range_m:g}"
        return None

    def check(self, z: float) -> float:
        return _checked(self, z)

    def to_range(self, z: float) -> float:
        return float(z)

    def from_range(self, range_m: float) -> float:
        return float(range_m)


@dataclass(frozen=True, slots=True, kw_only=True)
class RssModel:
    """Log-distance path loss: z = p0_dbm − 10 n log10(r / d0_m) + N(0, sigma_db²), z in dBm.

    ``p0_dbm`` is the received power at the reference distance ``d0_m``; ``r`` is the slant
    range. ``p0_spread_db`` and ``path_loss_exponent_spread`` are the 1-σ spreads of Gaussian
    priors on P0 and n around the nominal values (0: known exactly, the default); the estimator
    estimates a parameter whose spread is > 0. Readings are rejected when outside the absolute
    window [RSS_ABSOLUTE_MIN_DBM, RSS_ABSOLUTE_MAX_DBM], stronger than ``p0_dbm`` +
    RSS_ABOVE_P0_MAX_DB, or weaker than the prediction at ``max_range_m`` (with the weakest
    parameters within RSS_PRIOR_SPREADS spreads) by more than RSS_FADE_MARGIN_SIGMA·sigma_db
    ("beyond max range").
    """

    p0_dbm: float
    path_loss_exponent: float
    d0_m: float
    sigma_db: float
    max_range_m: float
    p0_spread_db: float = 0.0
    path_loss_exponent_spread: float = 0.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.p0_dbm):
            raise ValueError(f"p0_dbm must be finite, got {self.p0_dbm!r}")
        if not RSS_ABSOLUTE_MIN_DBM <= self.p0_dbm <= RSS_ABSOLUTE_MAX_DBM:
            raise ValueError(
                f"p0_dbm {self.p0_dbm:g} outside the plausible window "
                f"[{RSS_ABSOLUTE_MIN_DBM:g}, {RSS_ABSOLUTE_MAX_DBM:g}] dBm"
            )
        _require_positive("path_loss_exponent", self.path_loss_exponent)
        _require_positive("d0_m", self.d0_m)
        _require_positive("sigma_db", self.sigma_db)
        _require_positive("max_range_m", self.max_range_m)
        if self.max_range_m <= self.d0_m:
            raise ValueError(
                f"max_range_m ({self.max_range_m:g}) must be greater than d0_m ({self.d0_m:g})"
            )
        for name in ("p0_spread_db", "path_loss_exponent_spread"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0.0:
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")

    @property
    def kind(self) -> MeasurementKind:
        return "rss"

    @property
    def sigma(self) -> float:
        return self.sigma_db

    @property
    def min_plausible_dbm(self) -> float:
        """Weakest accepted reading: prediction at max_range_m minus the fade margin.

        With P0 or n unknown, the prediction uses the weakest parameters within
        RSS_PRIOR_SPREADS prior spreads (exactly the nominal prediction when both are known).
        """
        edge = self.from_range(self.max_range_m) - RSS_FADE_MARGIN_SIGMA * self.sigma_db
        if self.p0_spread_db > 0.0 or self.path_loss_exponent_spread > 0.0:
            k = RSS_PRIOR_SPREADS
            weak_n = self.path_loss_exponent + k * self.path_loss_exponent_spread
            edge = (self.p0_dbm - k * self.p0_spread_db
                    - 10.0 * weak_n * math.log10(self.max_range_m / self.d0_m)
                    - RSS_FADE_MARGIN_SIGMA * self.sigma_db)
        return max(edge, RSS_ABSOLUTE_MIN_DBM)

    @property
    def unknown_p0(self) -> bool:
        """P0 is estimated (its prior spread is > 0)."""
        return self.p0_spread_db > 0.0

    @property
    def unknown_path_loss_exponent(self) -> bool:
        """n is estimated (its prior spread is > 0)."""
        return self.path_loss_exponent_spread > 0.0

    def with_path_loss(self, p0_dbm: float, path_loss_exponent: float) -> RssModel:
        """The same model with other P0 and n (e.g. the estimated ones), spreads kept."""
        return replace(self, p0_dbm=float(p0_dbm), path_loss_exponent=float(path_loss_exponent))

    def predict_with(
        self, sensors_ned: ArrayLike, target_ne: ArrayLike, p0_dbm: float, path_loss_exponent: float
    ) -> FloatArray:
        """:meth:`predict_many` with the given P0 and n instead of the model's."""
        _, r = _geometry_many(sensors_ned, target_ne)
        return p0_dbm - 10.0 * path_loss_exponent * np.log10(r / self.d0_m)

    def jacobian_full_many(
        self, sensors_ned: ArrayLike, target_ne: ArrayLike, p0_dbm: float, path_loss_exponent: float
    ) -> FloatArray:
        """∂z/∂[north, east, P0, n] at the given P0 and n: sensors (N, 3) → (N, 4).

        ∂z/∂t = −10 n / ln 10 · Δᵀ / r², ∂z/∂P0 = 1, ∂z/∂n = −10 log10(r / d0).
        """
        del p0_dbm  # z is linear in P0: its Jacobian does not depend on it
        delta, r = _geometry_many(sensors_ned, target_ne)
        out = np.empty((len(r), 4))
        out[:, :2] = (-10.0 * path_loss_exponent / _LN10) * delta / (r * r)[:, None]
        out[:, 2] = 1.0
        out[:, 3] = -10.0 * np.log10(r / self.d0_m)
        return out

    def predict(self, sensor_ned: ArrayLike, target_ne: ArrayLike) -> float:
        return self.from_range(max(slant_range(sensor_ned, target_ne), MIN_SLANT_M))

    def predict_many(self, sensors_ned: ArrayLike, target_ne: ArrayLike) -> FloatArray:
        _, r = _geometry_many(sensors_ned, target_ne)
        return self.p0_dbm - 10.0 * self.path_loss_exponent * np.log10(r / self.d0_m)

    def jacobian(self, sensor_ned: ArrayLike, target_ne: ArrayLike) -> FloatArray:
        return self.jacobian_many(_as_sensor(sensor_ned)[None, :], target_ne)[0]

    def jacobian_many(self, sensors_ned: ArrayLike, target_ne: ArrayLike) -> FloatArray:
        # ∂z/∂t = −10 n / ln 10 · (1/r) ∂r/∂t = −10 n / ln 10 · Δᵀ / r²
        delta, r = _geometry_many(sensors_ned, target_ne)
        gain = -10.0 * self.path_loss_exponent / _LN10
        return gain * delta / (r * r)[:, None]

    def reject_reason(self, z: float) -> str | None:
        if not math.isfinite(z):
            return f"RSS is not finite ({z!r})"
        if z > RSS_ABSOLUTE_MAX_DBM or z < RSS_ABSOLUTE_MIN_DBM:
            return (
                f"RSS {z:g} dBm outside the plausible window "
                f"[{RSS_ABSOLUTE_MIN_DBM:g}, {RSS_ABSOLUTE_MAX_DBM:g}] dBm"
            )
        if z > self.p0_dbm + RSS_ABOVE_P0_MAX_DB:
            return (
                f"RSS {z:g} dBm above P0 + {RSS_ABOVE_P0_MAX_DB:g} dB "
                f"({self.p0_dbm + RSS_ABOVE_P0_MAX_DB:g} dBm): not this beacon at any range"
            )
        if z < self.min_plausible_dbm:
            return (
                f"RSS {z:g} dBm implies a range beyond max_range_m {self.max_range_m:g} "
                f"(weakest accepted {self.min_plausible_dbm:.1f} dBm)"
            )
        return None

    def check(self, z: float) -> float:
        return _checked(self, z)

    def to_range(self, z: float) -> float:
        # invert z = P0 − 10 n log10(d/d0):  d = d0 · 10^((P0 − z) / (10 n))
        return self.d0_m * 10.0 ** ((self.p0_dbm - z) / (10.0 * self.path_loss_exponent))

    def from_range(self, range_m: float) -> float:
        if not range_m > 0.0:
            raise ValueError(f"range must be > 0, got {range_m!r}")
        return self.p0_dbm - 10.0 * self.path_loss_exponent * math.log10(range_m / self.d0_m)
