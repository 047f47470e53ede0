"""The estimators' values and their one interface: measurements in, estimates and update results out.

``Measurement``, ``Estimate`` and ``UpdateResult`` are frozen values (``Estimate.cov`` a read-only
copy); ``Innovation`` is what the pure :func:`companion.estimation.kalman.innovation` returns;
``TargetEstimator`` is the protocol both estimators implement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.maths.measurement import MeasurementKind, MeasurementModel

__all__ = [
    "Estimate",
    "FloatArray",
    "Innovation",
    "Measurement",
    "RejectReason",
    "TargetEstimator",
    "UpdateResult",
]

FloatArray = NDArray[np.float64]
RejectReason = Literal["invalid", "gated"]


@dataclass(frozen=True, slots=True, kw_only=True)
class Measurement:
    """One beacon reading paired with the sensor position at its time (local NED, metres).

    ``value`` is a slant range in metres (kind "range") or a received power in dBm ("rss").
    """

    time_s: float
    sensor_north_m: float
    sensor_east_m: float
    sensor_down_m: float
    value: float
    kind: MeasurementKind

    @property
    def sensor_ned(self) -> FloatArray:
        return np.array([self.sensor_north_m, self.sensor_east_m, self.sensor_down_m])


def _readonly_cov(cov: ArrayLike) -> FloatArray:
    c = np.array(cov, dtype=np.float64, copy=True)
    if c.shape != (2, 2):
        raise ValueError(f"cov must have shape (2, 2), got {c.shape}")
    c.setflags(write=False)
    return c


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class Estimate:
    """The target's estimated horizontal position with its covariance (m²).

    ``cov`` is a read-only copy: the position's marginal covariance (with an unknown path loss,
    the position block of the inverse information). ``converged``: a well-posed fix (solver met
    its tolerance, the geometry is not degenerate, the fix is not ambiguous and not held on the
    search area's edge). ``ambiguous``: another, distinct position explains the data almost as
    well (``alternative_ne``, when known); the covariance then already includes the mirror
    direction. ``rejected``: measurements rejected so far (invalid + gated).

    RSS only (None for range): ``p0_dbm`` and ``path_loss_exponent``, the path loss the fix
    uses (the estimates when unknown, the configured values when known), with their marginal
    1-σ ``p0_sigma_db`` and ``path_loss_exponent_sigma`` (0 when known).
    ``outside_area_pull``: the data pull the fix outside the search area (plus margin); it is
    held on the area's edge instead (a beacon outside the area, or a wrong model).
    ``cov_scale``: the factor the covariance was widened by for the residuals' scale and
    correlation (1: not widened). Compared by identity (it holds an array); compare fields
    explicitly.
    """

    north_m: float
    east_m: float
    cov: FloatArray
    n_measurements: int
    time_s: float
    converged: bool
    rejected: int
    ambiguous: bool = False
    alternative_ne: tuple[float, float] | None = None
    p0_dbm: float | None = None
    p0_sigma_db: float | None = None
    path_loss_exponent: float | None = None
    path_loss_exponent_sigma: float | None = None
    outside_area_pull: bool = False
    cov_scale: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "cov", _readonly_cov(self.cov))

    @property
    def position_ne(self) -> FloatArray:
        return np.array([self.north_m, self.east_m])

    @property
    def sigma_m(self) -> float:
        """1-σ radius: sqrt of the largest eigenvalue of ``cov`` (for "covariance below a bound")."""
        return math.sqrt(max(float(np.linalg.eigvalsh(self.cov)[-1]), 0.0))


@dataclass(frozen=True, slots=True, kw_only=True)
class UpdateResult:
    """What happened to one measurement, with the innovation for gating and logs.

    ``innovation`` ν = z − h(x̂⁻), ``innovation_var`` S = H P⁻ Hᵀ + σ² and ``mahalanobis``
    |ν|/√S are taken against the estimate *before* this measurement (NaN when there was none or
    the value was invalid).
    """

    accepted: bool
    reason: RejectReason | None
    detail: str
    innovation: float
    innovation_var: float
    mahalanobis: float


@runtime_checkable
class TargetEstimator(Protocol):
    """One interface for all target estimators."""

    @property
    def model(self) -> MeasurementModel: ...

    @property
    def accepted(self) -> int: ...

    @property
    def rejected_invalid(self) -> int: ...

    @property
    def rejected_gated(self) -> int: ...

    @property
    def lockout_recoveries(self) -> int: ...

    @property
    def last_result(self) -> UpdateResult | None: ...

    def update(self, measurement: Measurement) -> UpdateResult:
        """Take one measurement; raise :class:`InputError` only if its kind is not the model's."""
        ...

    def estimate(self) -> Estimate | None:
        """The current estimate, or None before the first accepted measurement."""
        ...

    def reset(self) -> None:
        """Forget everything (measurements, prior, counters)."""
        ...


@dataclass(frozen=True, slots=True)
class Innovation:
    """ν = z − h(x), S = H P Hᵀ + R, d = |ν| / √S (scalar measurement)."""

    nu: float
    s: float
    mahalanobis: float

