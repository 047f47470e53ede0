"""Target estimators behind one interface: batch nonlinear least squares and an EKF.

Pure math (numpy, filterpy): no I/O, no asyncio, no MAVLink. The unknown is the beacon's
horizontal position x = [north_m, east_m] on the ground (down = 0); the sensor's altitude comes
with every measurement, so predictions use the slant range (see :mod:`companion.maths.measurement`).
Residuals live in the measurement's own domain: metres for range input, dB for RSS input.

Two forms, as in filterpy (STYLE 9): pure functions (:func:`innovation`, :func:`gauss_newton`,
:func:`ekf_predict`, :func:`ekf_update`) that take and return arrays, and thin classes
(:class:`LeastSquaresEstimator`, :class:`EkfEstimator`) that keep state, counters and the last
innovation / its variance / the Mahalanobis distance for gating and logs.

Policies (documented here once, tested in tests/test_estimator.py):

- **Bounded cost.** The least-squares cost is evaluated exactly over a bounded working set: a
  sliding window of the newest ``window_size`` accepted measurements plus a ``reservoir`` of at
  most ``reservoir_size`` older ones. A measurement leaving the window while the fix is
  *established* is linearised at the current estimate and folded into an information-form prior
  (Λ, η): cost_prior(x) = xᵀΛx − 2ηᵀx + c (marginalisation of a linear-Gaussian term). While the
  fix is not established (ambiguous or too young) it goes to the reservoir instead, so that a
  prior is never linearised on the wrong side of a mirror ambiguity; when the reservoir is full
  it is thinned to every other element and later arrivals are sub-sampled at the doubled stride
  (information from the ambiguous phase is dropped, never misplaced).
- **Mirror ambiguity.** The solve is multi-start on each of the first
  ``min_gating_measurements`` accepted measurements, every 5th while not established and every
  ``multistart_every``-th afterwards (warm Gauss–Newton from the best, and the runner-up while
  there is one, in between). Seeds: the current best and runner-up, their mirrors across the
  principal axis of the sensor positions, and the lowest local minima among ``circle_samples``
  points on the horizontal range circle of the closest measurement; each is screened with a few
  Gauss–Newton iterations and the best three distinct ones are refined. A runner-up counts only
  if it is *distinct*: farther than ``merge_distance_m`` and outside the best's local confidence
  region (dᵀ I d > ``ambiguity_chi2``, I the information at the best). On every update the raw
  mirror image of the best is also costed, since on a near-straight track it is often not a
  local minimum of its own. If the runner-up's cost is within ``ambiguity_chi2`` (Δχ², default
  9) of the best, the estimate is flagged ``ambiguous``, carries the runner-up in
  ``alternative_ne`` and its covariance is inflated by d dᵀ (d = runner-up − best), so that the
  1-σ ellipse reaches the mirror point and no covariance-bound check treats it as certain.
- **First fix.** While the sensor positions span less than ``min_baseline_m`` (one
  measurement, or hovering) and there is no prior yet, the estimate is the centre of the sensor positions with
  covariance R̄²·I, R̄ the mean horizontal range implied by the measurements: the target is
  somewhere on a circle of radius R̄, and the estimate says so. It is flagged ambiguous and not
  converged.
- **Gating.** Once established (not ambiguous, baseline wide enough, at least
  ``min_gating_measurements`` accepted), a measurement whose normalised innovation
  |ν|/√S exceeds ``gate_k`` (default 4) is rejected and counted, S = H P Hᵀ + σ². After
  ``max_consecutive_gated`` consecutive rejections the estimator assumes it, not the world, is
  wrong: it takes those measurements back into the working set, drops the prior (linearised at
  the suspect fix) and "established", and re-runs the multi-start (``lockout_recoveries``).
- **Robust loss.** Huber on normalised residuals e = (z − h(x))/σ with threshold ``huber_k``
  (IRLS weights w = min(1, k/|e|)); covariance P = (Jᵀ W J + Λ + I/max_range²)⁻¹ with J = H/σ,
  i.e. (JᵀWJ)⁻¹σ² in the measurement's units. The last term is a weak "within max range" prior
  that keeps P finite along unobservable directions. Gauss–Newton stops at a step below 1 % of
  the current 1-σ radius.
- **Invalid values** (NaN, inf, ≤ 0, beyond max range, implausible RSS, non-finite sensor
  position) are rejected and counted before anything else and never reach the solver.
- **Determinism.** No randomness: the same measurement sequence gives bit-identical estimates.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from filterpy.kalman import update as kf_update
from numpy.typing import ArrayLike, NDArray

from companion.errors import InputError
from companion.maths.measurement import MeasurementKind, MeasurementModel, horizontal_range_from_slant

__all__ = [
    "EkfEstimator",
    "EkfStep",
    "Estimate",
    "GaussNewtonResult",
    "Innovation",
    "LeastSquaresEstimator",
    "Measurement",
    "RejectReason",
    "TargetEstimator",
    "UpdateResult",
    "ekf_predict",
    "ekf_update",
    "gauss_newton",
    "huber_cost",
    "innovation",
    "make_estimator",
]

FloatArray = NDArray[np.float64]
RejectReason = Literal["invalid", "gated"]

_NAN = math.nan

#: While not established, the full multi-start runs every this many accepted measurements.
_BOOTSTRAP_MULTISTART_EVERY = 5


# --------------------------------------------------------------------------------------------
# Values
# --------------------------------------------------------------------------------------------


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

    ``cov`` is a read-only copy. ``converged``: a well-posed fix (solver met its tolerance, the
    geometry is not degenerate and the fix is not ambiguous). ``ambiguous``: another, distinct
    position explains the data almost as well (``alternative_ne``, when known); the covariance
    then already includes the mirror direction. ``rejected``: measurements rejected so far
    (invalid + gated). Compared by identity (it holds an array); compare fields explicitly.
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


# --------------------------------------------------------------------------------------------
# Pure functions
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Innovation:
    """ν = z − h(x), S = H P Hᵀ + R, d = |ν| / √S (scalar measurement)."""

    nu: float
    s: float
    mahalanobis: float


def innovation(z: float, z_pred: float, h: ArrayLike, p: ArrayLike, r_var: float) -> Innovation:
    """Innovation, its variance and the Mahalanobis distance of one scalar measurement."""
    hv = np.asarray(h, dtype=np.float64)
    pm = np.asarray(p, dtype=np.float64)
    if hv.shape != (2,):
        raise ValueError(f"H must have shape (2,), got {hv.shape}")
    if pm.shape != (2, 2):
        raise ValueError(f"P must have shape (2, 2), got {pm.shape}")
    nu = float(z) - float(z_pred)  # ν = z − h(x)
    s = float(hv @ pm @ hv) + float(r_var)  # S = H P Hᵀ + R
    return Innovation(nu=nu, s=s, mahalanobis=abs(nu) / math.sqrt(s) if s > 0 else math.inf)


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


def _total_cost(
    model: MeasurementModel,
    sensors: FloatArray,
    z: FloatArray,
    x: FloatArray,
    *,
    huber_k: float,
    prior: tuple[FloatArray, FloatArray, float],
) -> float:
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
                if _total_cost(model, s, zz, x_try, huber_k=huber_k, prior=prior_t) <= cost:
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


def _covariance(info: FloatArray, max_range_m: float) -> FloatArray:
    """P = (info + I/max_range²)⁻¹, symmetrised."""
    p = np.linalg.inv(info + np.eye(2) / max_range_m**2)
    return 0.5 * (p + p.T)


def ekf_predict(x: ArrayLike, p: ArrayLike, q: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Static-target prediction: x⁻ = x (F = I), P⁻ = P + Q."""
    xv = np.array(x, dtype=np.float64)
    pm = np.asarray(p, dtype=np.float64)
    qm = np.asarray(q, dtype=np.float64)
    if xv.shape != (2,):
        raise ValueError(f"x must have shape (2,), got {xv.shape}")
    if pm.shape != (2, 2) or qm.shape != (2, 2):
        raise ValueError(f"P and Q must have shape (2, 2), got {pm.shape} and {qm.shape}")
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
    if xv.shape != (2,):
        raise ValueError(f"x must have shape (2,), got {xv.shape}")
    inn = innovation(z, z_pred, hv, pm, r_var)
    hm = hv.reshape(1, 2)
    z_lin = np.array([inn.nu + float(hv @ xv)])
    out: Any = kf_update(xv, pm, z_lin, np.array([[float(r_var)]]), hm, return_all=True)
    x_new, p_new, _y, k_gain = out[0], out[1], out[2], out[3]
    p_new = 0.5 * (p_new + p_new.T)
    return EkfStep(
        x=np.asarray(x_new, dtype=np.float64).reshape(2),
        p=np.asarray(p_new, dtype=np.float64),
        innovation=inn,
        gain=np.asarray(k_gain, dtype=np.float64).reshape(2),
    )


# --------------------------------------------------------------------------------------------
# Shared bits of the classes
# --------------------------------------------------------------------------------------------


def _invalid_reason(model: MeasurementModel, m: Measurement) -> str | None:
    if m.kind != model.kind:
        raise InputError(f"measurement kind {m.kind!r} does not match the model ({model.kind!r})")
    if not (
        math.isfinite(m.sensor_north_m)
        and math.isfinite(m.sensor_east_m)
        and math.isfinite(m.sensor_down_m)
        and math.isfinite(m.time_s)
    ):
        return "sensor position or time is not finite"
    return model.reject_reason(m.value)


def _rejected(reason: RejectReason, detail: str, inn: Innovation | None) -> UpdateResult:
    return UpdateResult(
        accepted=False,
        reason=reason,
        detail=detail,
        innovation=inn.nu if inn else _NAN,
        innovation_var=inn.s if inn else _NAN,
        mahalanobis=inn.mahalanobis if inn else _NAN,
    )


def _accepted(inn: Innovation | None, detail: str = "") -> UpdateResult:
    return UpdateResult(
        accepted=True,
        reason=None,
        detail=detail,
        innovation=inn.nu if inn else _NAN,
        innovation_var=inn.s if inn else _NAN,
        mahalanobis=inn.mahalanobis if inn else _NAN,
    )


def _check_positive_int(name: str, value: int, minimum: int = 1) -> None:
    if int(value) != value or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _check_positive(name: str, value: float) -> None:
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")


@dataclass(slots=True)
class _Candidate:
    x: FloatArray
    cost: float
    info: FloatArray
    converged: bool


# --------------------------------------------------------------------------------------------
# Nonlinear least squares
# --------------------------------------------------------------------------------------------


@dataclass(slots=True)
class _Prior:
    """Information-form summary of marginalised measurements: cost = xᵀΛx − 2ηᵀx + c."""

    lam: FloatArray = field(default_factory=lambda: np.zeros((2, 2)))
    eta: FloatArray = field(default_factory=lambda: np.zeros(2))
    c: float = 0.0
    count: int = 0

    def as_tuple(self) -> tuple[FloatArray, FloatArray, float]:
        return self.lam, self.eta, self.c


class _Counted:
    """The counters and read-only views both estimators share (the TargetEstimator protocol)."""

    _model: MeasurementModel
    _accepted: int
    _rejected_invalid: int
    _rejected_gated: int
    _recoveries: int
    _last: UpdateResult | None

    @property
    def model(self) -> MeasurementModel:
        return self._model

    @property
    def accepted(self) -> int:
        return self._accepted

    @property
    def rejected_invalid(self) -> int:
        return self._rejected_invalid

    @property
    def rejected_gated(self) -> int:
        return self._rejected_gated

    @property
    def lockout_recoveries(self) -> int:
        """Times ``max_consecutive_gated`` gated measurements in a row forced a re-solve."""
        return self._recoveries

    @property
    def last_result(self) -> UpdateResult | None:
        return self._last


class LeastSquaresEstimator(_Counted):
    """The paper's batch least squares over all ranges, with bounded cost per update.

    See the module docstring for the working set, prior, multi-start, gating and first-fix
    policies. Options are keyword-only and validated (``ValueError``).
    """

    def __init__(
        self,
        model: MeasurementModel,
        *,
        window_size: int = 300,
        reservoir_size: int = 64,
        huber_k: float = 1.5,
        gate_k: float = 4.0,
        min_gating_measurements: int = 10,
        max_consecutive_gated: int = 10,
        ambiguity_chi2: float = 9.0,
        min_baseline_m: float = 1.0,
        multistart_every: int = 20,
        circle_samples: int = 36,
        merge_distance_m: float = 0.5,
        max_iter: int = 20,
    ) -> None:
        _check_positive_int("window_size", window_size, 2)
        _check_positive_int("reservoir_size", reservoir_size, 2)
        _check_positive_int("min_gating_measurements", min_gating_measurements)
        _check_positive_int("max_consecutive_gated", max_consecutive_gated)
        _check_positive_int("multistart_every", multistart_every)
        _check_positive_int("circle_samples", circle_samples, 4)
        _check_positive_int("max_iter", max_iter)
        for name, value in (
            ("huber_k", huber_k),
            ("gate_k", gate_k),
            ("ambiguity_chi2", ambiguity_chi2),
            ("min_baseline_m", min_baseline_m),
            ("merge_distance_m", merge_distance_m),
        ):
            _check_positive(name, value)
        self._model = model
        self.window_size = int(window_size)
        self.reservoir_size = int(reservoir_size)
        self.huber_k = float(huber_k)
        self.gate_k = float(gate_k)
        self.min_gating_measurements = int(min_gating_measurements)
        self.max_consecutive_gated = int(max_consecutive_gated)
        self.ambiguity_chi2 = float(ambiguity_chi2)
        self.min_baseline_m = float(min_baseline_m)
        self.multistart_every = int(multistart_every)
        self.circle_samples = int(circle_samples)
        self.merge_distance_m = float(merge_distance_m)
        self.max_iter = int(max_iter)
        self.reset()

    # -- state ---------------------------------------------------------------------------------

    def reset(self) -> None:
        w, k = self.window_size, self.reservoir_size
        self._win_s = np.zeros((w, 3))
        self._win_z = np.zeros(w)
        self._win_n = 0  # filled slots
        self._win_next = 0  # ring index of the next slot (= the oldest once full)
        self._res_s = np.zeros((k, 3))
        self._res_z = np.zeros(k)
        self._res_n = 0
        self._res_stride = 1
        self._res_skip = 0
        self._prior = _Prior()
        self._best: _Candidate | None = None
        self._alt: _Candidate | None = None
        self._estimate: Estimate | None = None
        self._established = False
        self._weak = False
        self._degenerate = True
        self._since_multistart = 0
        self._consecutive_gated = 0
        self._gated_recent: list[tuple[FloatArray, float]] = []
        self._recoveries = 0
        self._accepted = 0
        self._rejected_invalid = 0
        self._rejected_gated = 0
        self._last: UpdateResult | None = None
        self._time_s = _NAN

    @property
    def established(self) -> bool:
        """True once outliers are gated: unambiguous, non-degenerate, enough measurements."""
        return self._established

    @property
    def working_set_size(self) -> int:
        """Measurements the cost is evaluated over exactly (window + reservoir); bounded."""
        return self._win_n + self._res_n

    @property
    def prior_count(self) -> int:
        """Measurements summarised in the linearised prior."""
        return self._prior.count

    @property
    def prior_information(self) -> FloatArray:
        """Λ of the marginalised prior (a copy), in 1/m²."""
        return self._prior.lam.copy()

    def estimate(self) -> Estimate | None:
        return self._estimate

    # -- update --------------------------------------------------------------------------------

    def update(self, measurement: Measurement) -> UpdateResult:
        result = self._update(measurement)
        self._last = result
        return result

    def _update(self, m: Measurement) -> UpdateResult:
        reason = _invalid_reason(self._model, m)
        if reason is not None:
            self._rejected_invalid += 1
            self._refresh_rejected()
            return _rejected("invalid", reason, None)
        sensor = m.sensor_ned
        z = float(m.value)
        inn = self._innovation(sensor, z)
        detail = ""
        if self._established and inn is not None and inn.mahalanobis > self.gate_k:
            self._consecutive_gated += 1
            if self._consecutive_gated < self.max_consecutive_gated:
                self._gated_recent.append((sensor, z))
                self._rejected_gated += 1
                self._refresh_rejected()
                return _rejected(
                    "gated", f"normalised innovation {inn.mahalanobis:.2f} > {self.gate_k:g}", inn
                )
            # Too many in a row: the estimate is more likely wrong than the world. Take the
            # gated ones back, drop the prior (it was linearised at the suspect fix) and
            # re-run the multi-start.
            replay = list(self._gated_recent)
            self._gated_recent.clear()
            for s_old, z_old in replay:
                self._insert(s_old, z_old)
            self._rejected_gated -= len(replay)
            self._accepted += len(replay)
            self._recoveries += 1
            self._prior = _Prior()
            self._established = False
            detail = (
                f"accepted with {len(replay)} previously gated measurements after "
                f"{self._consecutive_gated} in a row; prior dropped, re-running the multi-start"
            )
        self._consecutive_gated = 0
        self._gated_recent.clear()
        self._insert(sensor, z)
        self._accepted += 1
        self._time_s = float(m.time_s)
        self._solve()
        return _accepted(inn, detail)

    def _innovation(self, sensor: FloatArray, z: float) -> Innovation | None:
        est = self._estimate
        if est is None:
            return None
        x = est.position_ne
        return innovation(
            z,
            self._model.predict(sensor, x),
            self._model.jacobian(sensor, x),
            est.cov,
            self._model.sigma**2,
        )

    def _refresh_rejected(self) -> None:
        est = self._estimate
        if est is not None:  # a new value: published estimates never change under a holder
            self._estimate = replace(est, rejected=self._rejected_invalid + self._rejected_gated)

    # -- working set ---------------------------------------------------------------------------

    def _insert(self, sensor: FloatArray, z: float) -> None:
        i = self._win_next
        if self._win_n == self.window_size:
            self._evict(self._win_s[i].copy(), float(self._win_z[i]))
        else:
            self._win_n += 1
        self._win_s[i] = sensor
        self._win_z[i] = z
        self._win_next = (i + 1) % self.window_size

    def _evict(self, sensor: FloatArray, z: float) -> None:
        best = self._best
        if self._established and best is not None:
            self._marginalise(sensor, z, best.x)
            return
        # Not established: keep a time-uniform sub-sample in the reservoir.
        self._res_skip += 1
        if self._res_skip < self._res_stride:
            return
        self._res_skip = 0
        if self._res_n == self.reservoir_size:
            keep = self._res_n // 2
            self._res_s[:keep] = self._res_s[: self._res_n : 2][:keep]
            self._res_z[:keep] = self._res_z[: self._res_n : 2][:keep]
            self._res_n = keep
            self._res_stride *= 2
        self._res_s[self._res_n] = sensor
        self._res_z[self._res_n] = z
        self._res_n += 1

    def _marginalise(self, sensor: FloatArray, z: float, x_lin: FloatArray) -> None:
        """Fold one measurement into the prior, linearised at x_lin.

        e(x) ≈ e0 − J (x − x_lin), e0 = (z − h(x_lin))/σ, J = H/σ; with Huber weight w:
        w (e0 + J x_lin − J x)² = x (w JᵀJ) x − 2 w (e0 + J x_lin) J x + w (e0 + J x_lin)².
        A measurement beyond the gate at x_lin is dropped (an outlier of the established fix).
        """
        sigma = self._model.sigma
        e0 = (z - self._model.predict(sensor, x_lin)) / sigma
        if abs(e0) > self.gate_k:
            return
        j = self._model.jacobian(sensor, x_lin) / sigma
        w = float(huber_weights(np.array([e0]), self.huber_k)[0])
        b = e0 + float(j @ x_lin)
        self._prior.lam = self._prior.lam + w * np.outer(j, j)
        self._prior.eta = self._prior.eta + w * b * j
        self._prior.c += w * b * b
        self._prior.count += 1

    def _working_set(self) -> tuple[FloatArray, FloatArray]:
        s = np.concatenate((self._win_s[: self._win_n], self._res_s[: self._res_n]))
        z = np.concatenate((self._win_z[: self._win_n], self._res_z[: self._res_n]))
        return s, z

    # -- solve ---------------------------------------------------------------------------------

    def _solve(self) -> None:
        sensors, z = self._working_set()
        horiz = sensors[:, :2]
        centre = horiz.mean(axis=0)
        spread = horiz - centre
        scatter = spread.T @ spread / len(z)
        evals, evecs = np.linalg.eigh(scatter)
        baseline = 2.0 * math.sqrt(max(float(evals[-1]), 0.0))  # ~ extent along the main axis
        if self._prior.count == 0 and baseline < self.min_baseline_m:
            self._degenerate = True
            self._circle_estimate(sensors, z, centre)
            return
        axis = evecs[:, -1]
        self._since_multistart += 1
        # Multi-start on every update of the first min_gating_measurements, then every
        # BOOTSTRAP_MULTISTART_EVERY while not established, then every multistart_every;
        # in between, warm Gauss–Newton from the best (and the runner-up while there is one).
        every = self.multistart_every if self._established else _BOOTSTRAP_MULTISTART_EVERY
        if (
            self._best is not None
            and self._accepted > self.min_gating_measurements
            and self._since_multistart < every
        ):
            self._best = self._refine(sensors, z, self._best.x)
            alt = self._alt
            self._alt = None if alt is None else self._refine(sensors, z, alt.x)
            if self._alt is not None and self._alt.cost < self._best.cost:
                self._best, self._alt = self._alt, self._best
            if self._alt is not None and not self._distinct(self._best, self._alt.x):
                self._alt = None
        else:
            self._since_multistart = 0
            self._multistart(sensors, z, centre, axis)
        best = self._best
        if best is None:  # pragma: no cover - both branches set it
            raise RuntimeError("no candidate after the solve")
        # The mirror image of the best fix across the principal axis of the sensor positions is
        # always a contender, even where it is not a local minimum of its own (a flat valley).
        mirrored = centre + (2.0 * np.outer(axis, axis) - np.eye(2)) @ (best.x - centre)
        if self._distinct(best, mirrored) and (
            self._alt is None or not self._alt.cost - best.cost < self.ambiguity_chi2
        ):
            cost = _total_cost(
                self._model, sensors, z, mirrored, huber_k=self.huber_k, prior=self._prior.as_tuple()
            )
            if cost - best.cost < self.ambiguity_chi2:
                self._alt = _Candidate(x=mirrored, cost=cost, info=best.info, converged=False)
        # A fix that is poorly determined in one direction (collinear sensors with the target on
        # their line: along-track known, cross-track not) is still published with its honest,
        # elongated covariance: replacing it by the circle estimate would throw away the
        # along-track information (e.g. that the target is behind the vehicle).
        self._degenerate = False
        self._weak = self._prior.count == 0 and math.sqrt(
            self._max_eig_cov(best.info)
        ) > self._mean_radius(sensors, z)
        self._publish()

    def _mean_radius(self, sensors: FloatArray, z: FloatArray) -> float:
        radii = [
            horizontal_range_from_slant(self._model.to_range(float(zk)), float(sk[2]))
            for sk, zk in zip(sensors, z, strict=True)
        ]
        return float(np.mean(radii))

    def _refine(
        self, sensors: FloatArray, z: FloatArray, x0: FloatArray, max_iter: int | None = None
    ) -> _Candidate:
        r = gauss_newton(
            self._model,
            sensors,
            z,
            x0,
            huber_k=self.huber_k,
            prior=self._prior.as_tuple(),
            max_iter=self.max_iter if max_iter is None else max_iter,
        )
        return _Candidate(x=r.x, cost=r.cost, info=r.info, converged=r.converged)

    def _distinct(self, best: _Candidate, other: FloatArray) -> bool:
        """``other`` is a different explanation, not a point of best's own basin.

        Farther than merge_distance_m, and outside best's local confidence region:
        dᵀ I_best d > ambiguity_chi2 (in a quadratic basin that is where Δcost would exceed the
        threshold; a rival with a lower cost there is a second basin, e.g. the mirror image).
        """
        d = other - best.x
        return bool(
            np.hypot(d[0], d[1]) > self.merge_distance_m
            and float(d @ best.info @ d) > self.ambiguity_chi2
        )

    def _circle_points(self, sensors: FloatArray, z: FloatArray) -> FloatArray:
        """Seeds on the horizontal range circle of the closest measurement."""
        k = int(np.argmin(z)) if self._model.kind == "range" else int(np.argmax(z))
        radius = horizontal_range_from_slant(self._model.to_range(float(z[k])), sensors[k, 2])
        ang = 2.0 * math.pi * np.arange(self.circle_samples) / self.circle_samples
        pts = sensors[k, :2][None, :] + radius * np.stack((np.cos(ang), np.sin(ang)), axis=1)
        return np.asarray(pts, dtype=np.float64)

    def _multistart(
        self, sensors: FloatArray, z: FloatArray, centre: FloatArray, axis: FloatArray
    ) -> None:
        reflect = 2.0 * np.outer(axis, axis) - np.eye(2)  # mirror across the principal axis

        def mirror(x: FloatArray) -> FloatArray:
            return np.asarray(centre + reflect @ (x - centre), dtype=np.float64)

        seeds: list[FloatArray] = []
        for cand in (self._best, self._alt):
            if cand is not None:
                seeds += [cand.x, mirror(cand.x)]
        circle = self._circle_points(sensors, z)
        prior = self._prior.as_tuple()
        costs = np.array(
            [_total_cost(self._model, sensors, z, p, huber_k=self.huber_k, prior=prior) for p in circle]
        )
        # the best few circle seeds that are local minima along the circle
        n = len(circle)
        local = [i for i in range(n) if costs[i] <= costs[i - 1] and costs[i] <= costs[(i + 1) % n]]
        local.sort(key=lambda i: (costs[i], i))
        seeds += [circle[i] for i in local[:4]]
        if self._best is None:
            seeds.append(mirror(circle[local[0]]) if local else centre)

        # screen every seed with a few iterations, then finish the best three distinct ones
        screened = [self._refine(sensors, z, s, max_iter=4) for s in seeds]
        screened.sort(key=lambda c: c.cost)  # stable: ties keep seed order (deterministic)
        finalists: list[_Candidate] = []
        for c in screened:
            if all(np.hypot(*(c.x - f.x)) > self.merge_distance_m for f in finalists):
                finalists.append(c)
            if len(finalists) == 3:
                break
        refined = [c if c.converged else self._refine(sensors, z, c.x) for c in finalists]
        refined.sort(key=lambda c: c.cost)
        best = refined[0]
        self._best = best
        self._alt = next((c for c in refined[1:] if self._distinct(best, c.x)), None)

    def _max_eig_cov(self, info: FloatArray) -> float:
        return float(np.linalg.eigvalsh(_covariance(info, self._model.max_range_m))[-1])

    def _circle_estimate(self, sensors: FloatArray, z: FloatArray, centre: FloatArray) -> None:
        r_mean = self._mean_radius(sensors, z)
        var = max(r_mean * r_mean, self.min_baseline_m**2)
        self._established = False
        self._estimate = Estimate(
            north_m=float(centre[0]),
            east_m=float(centre[1]),
            cov=var * np.eye(2),
            n_measurements=self._accepted,
            time_s=self._time_s,
            converged=False,
            rejected=self._rejected_invalid + self._rejected_gated,
            ambiguous=True,
            alternative_ne=None,
        )

    def _publish(self) -> None:
        best = self._best
        if best is None:  # pragma: no cover - _solve always sets it on this path
            return
        cov = _covariance(best.info, self._model.max_range_m)
        alt = self._alt
        ambiguous = alt is not None and alt.cost - best.cost < self.ambiguity_chi2
        alternative: tuple[float, float] | None = None
        if ambiguous and alt is not None:
            d = alt.x - best.x
            cov = cov + np.outer(d, d)  # 1-σ ellipse reaches the mirror point
            alternative = (float(alt.x[0]), float(alt.x[1]))
        # a weak fix (1-σ radius above the mean range) is published but not established: no
        # gating, no prior folded at it, no EKF seeded from it
        self._established = (
            (not ambiguous) and (not self._weak) and self._accepted >= self.min_gating_measurements
        )
        self._estimate = Estimate(
            north_m=float(best.x[0]),
            east_m=float(best.x[1]),
            cov=cov,
            n_measurements=self._accepted,
            time_s=self._time_s,
            converged=best.converged and not ambiguous,
            rejected=self._rejected_invalid + self._rejected_gated,
            ambiguous=ambiguous,
            alternative_ne=alternative,
        )


# --------------------------------------------------------------------------------------------
# EKF
# --------------------------------------------------------------------------------------------


class EkfEstimator(_Counted):
    """Extended Kalman filter on the static target [north, east], seeded by least squares.

    An EKF cannot resolve the mirror ambiguity (it linearises around one side), so until the
    internal :class:`LeastSquaresEstimator` (same options) reports an established fix from at
    least ``init_measurements`` accepted measurements, updates go to it and :meth:`estimate`
    returns its estimate. Then the filter starts from that fix (x, P) and runs
    predict (P += q·Δt·I) / update (Joseph form, see :func:`ekf_update`), with the same
    Mahalanobis gate. After ``max_consecutive_gated`` consecutive gated measurements it goes
    back to bootstrapping, seeded with those measurements.
    """

    def __init__(
        self,
        model: MeasurementModel,
        *,
        process_noise_m2_s: float = 1e-6,
        init_measurements: int = 10,
        **nls_options: Any,
    ) -> None:
        if not math.isfinite(process_noise_m2_s) or process_noise_m2_s < 0:
            raise ValueError(f"process_noise_m2_s must be finite and >= 0, got {process_noise_m2_s!r}")
        _check_positive_int("init_measurements", init_measurements)
        self._model = model
        self.process_noise_m2_s = float(process_noise_m2_s)
        self.init_measurements = int(init_measurements)
        self._nls_options = dict(nls_options)
        self._boot_template = LeastSquaresEstimator(model, **nls_options)  # validates options
        self.gate_k = self._boot_template.gate_k
        self.max_consecutive_gated = self._boot_template.max_consecutive_gated
        self.reset()

    def reset(self) -> None:
        self._boot: LeastSquaresEstimator | None = LeastSquaresEstimator(
            self._model, **self._nls_options
        )
        self._x: FloatArray | None = None
        self._p: FloatArray | None = None
        self._t_last = _NAN
        self._gated_recent: deque[Measurement] = deque(maxlen=self.max_consecutive_gated)
        self._recoveries = 0
        self._accepted = 0
        self._rejected_invalid = 0
        self._rejected_gated = 0
        self._last: UpdateResult | None = None
        self._estimate: Estimate | None = None

    @property
    def initialised(self) -> bool:
        """True once the filter runs on its own (after the least-squares bootstrap)."""
        return self._x is not None

    def estimate(self) -> Estimate | None:
        return self._estimate

    def update(self, measurement: Measurement) -> UpdateResult:
        result = self._update(measurement)
        self._last = result
        return result

    def _count(self, result: UpdateResult) -> UpdateResult:
        if result.accepted:
            self._accepted += 1
        elif result.reason == "invalid":
            self._rejected_invalid += 1
        else:
            self._rejected_gated += 1
        return result

    def _update(self, m: Measurement) -> UpdateResult:
        if self._boot is not None:
            return self._boot_update(m)
        reason = _invalid_reason(self._model, m)
        if reason is not None:
            res = self._count(_rejected("invalid", reason, None))
            self._publish()
            return res
        if self._x is None or self._p is None:  # pragma: no cover - boot is None => initialised
            raise RuntimeError("EKF not initialised")
        dt = max(float(m.time_s) - self._t_last, 0.0)
        # predict: static target, x⁻ = x, P⁻ = P + q Δt I
        x_pred, p_pred = ekf_predict(self._x, self._p, self.process_noise_m2_s * dt * np.eye(2))
        sensor = m.sensor_ned
        z_pred = self._model.predict(sensor, x_pred)
        h = self._model.jacobian(sensor, x_pred)
        r_var = self._model.sigma**2
        inn = innovation(float(m.value), z_pred, h, p_pred, r_var)
        if inn.mahalanobis > self.gate_k:
            self._gated_recent.append(m)
            if len(self._gated_recent) >= self.max_consecutive_gated:
                return self._rebootstrap()
            res = self._count(
                _rejected(
                    "gated", f"normalised innovation {inn.mahalanobis:.2f} > {self.gate_k:g}", inn
                )
            )
            self._publish()
            return res
        self._gated_recent.clear()
        # update: ν, S, K = P Hᵀ/S, x⁺ = x⁻ + Kν, Joseph-form P⁺
        step = ekf_update(x_pred, p_pred, float(m.value), z_pred=z_pred, h=h, r_var=r_var)
        self._x, self._p = step.x, step.p
        self._t_last = float(m.time_s)
        res = self._count(_accepted(inn))
        self._publish()
        return res

    def _boot_update(self, m: Measurement) -> UpdateResult:
        boot = self._boot
        if boot is None:  # pragma: no cover - callers check
            raise RuntimeError("not bootstrapping")
        res = self._count(boot.update(m))
        est = boot.estimate()
        if est is None:
            return res
        self._estimate = replace(
            est,
            n_measurements=self._accepted,
            rejected=self._rejected_invalid + self._rejected_gated,
        )
        if boot.established and boot.accepted >= self.init_measurements and not est.ambiguous:
            self._x = est.position_ne
            self._p = np.array(est.cov)
            self._t_last = est.time_s
            self._boot = None
        return res

    def _rebootstrap(self) -> UpdateResult:
        """Too many consecutive gated measurements: restart from least squares on them."""
        replay = list(self._gated_recent)
        self._gated_recent.clear()
        self._recoveries += 1
        self._rejected_gated -= len(replay) - 1  # they are re-counted by the bootstrap below
        self._x = None
        self._p = None
        self._boot = LeastSquaresEstimator(self._model, **self._nls_options)
        res: UpdateResult | None = None
        for past in replay:
            res = self._boot_update(past)
        if res is None:  # pragma: no cover - replay holds at least the current measurement
            raise RuntimeError("empty replay")
        return replace(
            res,
            detail=f"{len(replay)} consecutive gated measurements; back to the least-squares "
            "bootstrap",
        )

    def _publish(self) -> None:
        if self._x is None or self._p is None:
            return
        self._estimate = Estimate(
            north_m=float(self._x[0]),
            east_m=float(self._x[1]),
            cov=self._p,
            n_measurements=self._accepted,
            time_s=self._t_last,
            converged=True,
            rejected=self._rejected_invalid + self._rejected_gated,
            ambiguous=False,
            alternative_ne=None,
        )


# --------------------------------------------------------------------------------------------
# Factory
# --------------------------------------------------------------------------------------------


def make_estimator(
    kind: Literal["nls", "ekf"], model: MeasurementModel, **options: Any
) -> TargetEstimator:
    """Build an estimator by name: "nls" → LeastSquaresEstimator, "ekf" → EkfEstimator."""
    if kind == "nls":
        return LeastSquaresEstimator(model, **options)
    if kind == "ekf":
        return EkfEstimator(model, **options)
    raise ValueError(f"unknown estimator kind {kind!r} (expected 'nls' or 'ekf')")
