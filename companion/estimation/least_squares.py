"""The paper's batch nonlinear least squares over all ranges, with bounded cost per update.

The unknown is the beacon's horizontal position x = [north_m, east_m] on the ground, and for an
RSS model with a prior spread on P0 and/or n those parameters too (the state θ of
:mod:`companion.estimation.state`); the pure solver is
:func:`companion.estimation.gauss_newton.gauss_newton`, the candidate fixes (multi-start,
mirror rival) are :class:`companion.estimation.candidates.CandidateSearch`.

Policies (tested in tests/test_estimator.py; the EKF in :mod:`companion.estimation.ekf` shares
the gate and the invalid-value rule):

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
- **Unknown path loss** (RSS, ``RssModel.p0_spread_db`` / ``path_loss_exponent_spread`` > 0).
  The state is [north, east, P0?, n?]; the parameters' Gaussian prior is part of the prior
  (Λ, η, c) from the start and survives a lockout recovery. With n unknown a measurement
  leaving the window is folded in exactly in P0 and n and linearised in the position only
  (:func:`companion.estimation.state.bilinear_row`: the prior's bilinear term u(θ)ᵀMu(θ), 5×5):
  P0, n and the range trade off along a curved valley, and readings linearised in all of θ
  while n is still loose pin the prior to a point the fix later leaves (summed over hundreds
  of readings: a fix metres off with a 1-σ that says decimetres). Everything above works on θ; the
  published ``Estimate.cov`` is the position's marginal (the position block of the inverse
  information, i.e. the inverse of its Schur complement), and ``p0_dbm``/``p0_sigma_db``,
  ``path_loss_exponent``/``path_loss_exponent_sigma`` the parameters' estimates and marginal
  1-σ (the nominal values and 0 when known). With both spreads 0 the state is the position only
  and the arithmetic is the 2-D estimator's, bit for bit.
- **The search area is a prior** (``area``: the box the beacon is in, the caller's margin
  included). θ is solved within the box (bounded Gauss–Newton, :func:`gauss_newton`); no
  estimate leaves it. A fix held on the box's edge by data that pull outwards is published with
  ``outside_area_pull`` set and not ``converged``; after ``PULL_WARN_AFTER`` such solves in a
  row a warning "beacon outside the search area?" is logged (once per episode).
- **Honest covariance** (``inflate_covariance``). The readings' errors are taken as
  C = σ² (v_w I + c_s K), K_ij = exp(−|x_i − x_j| / L) over the receivers' 3-D positions
  (log-normal shadowing correlated over ``shadowing_m`` = L, the same at a place whenever the
  vehicle comes back), and the published covariance is the least-squares fix's sandwich
  covariance under C: v_w A⁻¹ + c_s A⁻¹ Gᵀ K G A⁻¹ over the working set (A the information,
  G = W J; :mod:`companion.estimation.correlated`). c_s and v_w are variance-component moment
  estimates from the working set's residuals that allow for the share of the field the fit
  absorbs; c_s counts when it exceeds twice its white-noise standard deviation, and is at least
  (``shadowing_db`` / σ)²; v_w is at least 1 (never less noise than configured), and when no
  shared share counts it is max(1, χ²/dof) as before (χ² the cost at the fix, dof = terms −
  unknowns). The kernel is over positions, not time, so a place circled ten times counts once
  per correlation length. The gate then uses S = H P Hᵀ + (v_w + c_s) σ². ``Estimate.cov_scale``
  is the factor on the major axis' variance. Readings folded into the prior count as white (the
  kernel needs positions); a fix held on a local peak of the shadowing far from the beacon is
  a second minimum no covariance at the first one describes (docs/rss.md). Off by default (the
  range estimator of the paper results keeps σ as given); the configuration turns it on for RSS.
- **Determinism.** No randomness: the same measurement sequence gives bit-identical estimates.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from companion.estimation._base import (
    NAN,
    Counted,
    accepted_result,
    check_positive,
    check_positive_int,
    invalid_reason,
    rejected_result,
)
from companion.estimation.candidates import Candidate, CandidateSearch
from companion.estimation.correlated import honest_covariance
from companion.estimation.gauss_newton import (
    full_covariance,
    huber_weights,
    position_covariance,
)
from companion.estimation.kalman import innovation
from companion.estimation.state import (
    BILINEAR_DIM,
    AreaBox,
    Prior,
    StateModel,
    bilinear_row,
    split_prior,
)
from companion.estimation.types import Estimate, FloatArray, Innovation, Measurement, UpdateResult
from companion.maths.measurement import MeasurementModel, RssModel

__all__ = [
    "PULL_WARN_AFTER",
    "LeastSquaresEstimator",
]

log = logging.getLogger(__name__)

#: While not established, the full multi-start runs every this many accepted measurements.
_BOOTSTRAP_MULTISTART_EVERY = 5

#: Solves in a row with the fix held on the search box's edge before the warning is logged.
PULL_WARN_AFTER = 10


@dataclass(slots=True)
class _Prior:
    """Information-form summary of marginalised measurements (and the parameters' Gaussian
    prior): cost = θᵀΛθ − 2ηᵀθ + c, plus u(θ)ᵀ M u(θ)/σ² with n unknown (``m``: readings
    folded in exactly in the path loss, :func:`bilinear_row`). ``count``: marginalised
    measurements."""

    lam: FloatArray = field(default_factory=lambda: np.zeros((2, 2)))
    eta: FloatArray = field(default_factory=lambda: np.zeros(2))
    c: float = 0.0
    count: int = 0
    m: FloatArray | None = None

    @classmethod
    def initial(cls, state: StateModel) -> _Prior:
        """The prior before any measurement: the parameters' (nothing for a position-only state)."""
        if state.dim == 2:
            return cls()
        lam, eta, c = split_prior(state.param_prior())[:3]
        m = np.zeros((BILINEAR_DIM, BILINEAR_DIM)) if "n" in state.free else None
        return cls(lam=lam, eta=eta, c=c, m=m)

    def as_tuple(self) -> Prior:
        if self.m is None:
            return self.lam, self.eta, self.c
        return self.lam, self.eta, self.c, self.m

    def fold(self, state: StateModel, sigma: float, sensor: FloatArray, z: float, x_lin: FloatArray,
             *, gate_k: float, huber_k: float) -> None:
        """Fold one measurement in, linearised at x_lin.

        e(x) ≈ e0 − J (x − x_lin), e0 = (z − h(x_lin))/σ, J = H/σ; with Huber weight w:
        w (e0 + J x_lin − J x)² = x (w JᵀJ) x − 2 w (e0 + J x_lin) J x + w (e0 + J x_lin)².
        A measurement beyond the gate at x_lin is dropped (an outlier of the established fix).
        """
        e0 = (z - state.predict(sensor, x_lin)) / sigma
        if abs(e0) > gate_k:
            return
        w = float(huber_weights(np.array([e0]), huber_k)[0])
        if self.m is not None:
            # n unknown: exact in P0 and n, linearised in the position only (bilinear_row)
            a = bilinear_row(state, sensor, z, x_lin)
            self.m = self.m + w * np.outer(a, a)
            self.count += 1
            return
        j = state.jacobian(sensor, x_lin) / sigma
        b = e0 + float(j @ x_lin)
        self.lam = self.lam + w * np.outer(j, j)
        self.eta = self.eta + w * b * j
        self.c += w * b * b
        self.count += 1


class LeastSquaresEstimator(Counted):
    """The paper's batch least squares over all ranges, with bounded cost per update.

    See the module docstring for the working set, prior, multi-start, gating, first-fix,
    path-loss, search-area and covariance policies. Options are keyword-only and validated
    (``ValueError``). ``area``: (north_min, north_max, east_min, east_max) the estimate must stay
    in (None: unbounded). ``inflate_covariance``: widen the covariance by the residuals' scale
    and their correlation over ``shadowing_m`` metres of the receiver's position, the shared
    share at least (``shadowing_db`` / σ)².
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
        area: AreaBox | None = None,
        inflate_covariance: bool = False,
        shadowing_m: float = 5.0,
        shadowing_db: float = 0.0,
    ) -> None:
        check_positive_int("window_size", window_size, 2)
        check_positive_int("reservoir_size", reservoir_size, 2)
        check_positive_int("min_gating_measurements", min_gating_measurements)
        check_positive_int("max_consecutive_gated", max_consecutive_gated)
        check_positive_int("multistart_every", multistart_every)
        check_positive_int("circle_samples", circle_samples, 4)
        check_positive_int("max_iter", max_iter)
        for name, value in (
            ("huber_k", huber_k),
            ("gate_k", gate_k),
            ("ambiguity_chi2", ambiguity_chi2),
            ("min_baseline_m", min_baseline_m),
            ("merge_distance_m", merge_distance_m),
            ("shadowing_m", shadowing_m),
        ):
            check_positive(name, value)
        if area is not None:
            if len(area) != 4 or not all(math.isfinite(v) for v in area):
                raise ValueError(f"area must be 4 finite numbers (n_min, n_max, e_min, e_max), got {area!r}")
            if not (area[0] < area[1] and area[2] < area[3]):
                raise ValueError(f"area must have n_min < n_max and e_min < e_max, got {area!r}")
        self._model = model
        self._state = StateModel.of(model, area=None if area is None else tuple(map(float, area)))  # type: ignore[arg-type]
        self.area = area
        self.inflate_covariance = bool(inflate_covariance)
        if not (shadowing_db >= 0.0 and math.isfinite(shadowing_db)):
            raise ValueError(f"shadowing_db must be finite and >= 0, got {shadowing_db!r}")
        self.shadowing_m = float(shadowing_m)
        self.shadowing_db = float(shadowing_db)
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
        self._search = CandidateSearch(
            state=self._state,
            huber_k=self.huber_k,
            ambiguity_chi2=self.ambiguity_chi2,
            merge_distance_m=self.merge_distance_m,
            circle_samples=self.circle_samples,
            max_iter=self.max_iter,
        )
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
        self._prior = _Prior.initial(self._state)
        self._best: Candidate | None = None
        self._alt: Candidate | None = None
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
        self._time_s = NAN
        # the published fix's full state and covariance (= the estimate's for a 2-D state)
        self._theta: FloatArray | None = None
        self._cov_full: FloatArray | None = None
        self._noise_scale2 = 1.0  # max(1, χ²/dof) of the last solve (1 without inflation)
        self._pull_run = 0  # solves in a row held on the box's edge

    @property
    def state_model(self) -> StateModel:
        """The unknowns: position, plus the path-loss parameters an RSS model leaves unknown."""
        return self._state

    def state_estimate(self) -> tuple[FloatArray, FloatArray] | None:
        """The published fix's full state θ and covariance (copies), or None before a fix."""
        if self._theta is None or self._cov_full is None:
            return None
        return self._theta.copy(), np.array(self._cov_full)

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
        """Λ of the prior (a copy): 1/m² on the position; with an unknown path loss (p × p) it
        includes the parameters' own prior."""
        return self._prior.lam.copy()

    # -- update --------------------------------------------------------------------------------

    def _update(self, m: Measurement) -> UpdateResult:
        reason = invalid_reason(self._model, m)
        if reason is not None:
            self._rejected_invalid += 1
            self._refresh_rejected()
            return rejected_result("invalid", reason, None)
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
                return rejected_result(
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
            self._prior = _Prior.initial(self._state)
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
        return accepted_result(inn, detail)

    def _innovation(self, sensor: FloatArray, z: float) -> Innovation | None:
        est = self._estimate
        if est is None:
            return None
        r_var = self._model.sigma**2 * self._noise_scale2
        if self._state.dim == 2 or self._theta is None or self._cov_full is None:
            x = est.position_ne
            return innovation(z, self._model.predict(sensor, x), self._model.jacobian(sensor, x),
                              est.cov, r_var)
        # the parameters' uncertainty adds to the predicted reading's: S = H P Hᵀ + σ² over θ
        theta = self._theta
        return innovation(z, self._state.predict(sensor, theta), self._state.jacobian(sensor, theta),
                          self._cov_full, r_var)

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
        """Fold one measurement into the prior, linearised at x_lin (:meth:`_Prior.fold`)."""
        self._prior.fold(self._state, self._model.sigma, sensor, z, x_lin, gate_k=self.gate_k,
                         huber_k=self.huber_k)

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
        prior = self._prior.as_tuple()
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
            self._best, self._alt = self._search.warm(sensors, z, prior, self._best, self._alt)
        else:
            self._since_multistart = 0
            self._best, self._alt = self._search.multistart(
                sensors, z, centre, axis, prior, self._best, self._alt
            )
        best = self._best
        if best is None:  # pragma: no cover - both branches set it
            raise RuntimeError("no candidate after the solve")
        self._alt = self._search.with_mirror(sensors, z, centre, axis, prior, best, self._alt)
        # A fix that is poorly determined in one direction (collinear sensors with the target on
        # their line: along-track known, cross-track not) is still published with its honest,
        # elongated covariance: replacing it by the circle estimate would throw away the
        # along-track information (e.g. that the target is behind the vehicle).
        self._degenerate = False
        self._weak = self._prior.count == 0 and math.sqrt(
            self._max_eig_cov(best.info)
        ) > self._mean_radius(sensors, z, best.x)
        self._publish(sensors, z)

    def _mean_radius(self, sensors: FloatArray, z: FloatArray, theta: FloatArray | None) -> float:
        """Mean horizontal range the readings imply (with θ's path loss, or the nominal one)."""
        return self._state.mean_horizontal_radius(sensors, z, theta)

    def _max_eig_cov(self, info: FloatArray) -> float:
        return float(np.linalg.eigvalsh(position_covariance(info, self._state))[-1])

    def _circle_estimate(self, sensors: FloatArray, z: FloatArray, centre: FloatArray) -> None:
        r_mean = self._mean_radius(sensors, z, None)
        var = max(r_mean * r_mean, self.min_baseline_m**2)
        state = self._state
        theta = state.clip(state.initial(centre))
        cov_full = np.diag(np.concatenate((np.full(2, var), state.spreads() ** 2)))
        self._established = False
        self._theta, self._cov_full = theta, cov_full
        self._pull_run = 0
        self._estimate = Estimate(
            north_m=float(theta[0]),
            east_m=float(theta[1]),
            cov=var * np.eye(2),
            n_measurements=self._accepted,
            time_s=self._time_s,
            converged=False,
            rejected=self._rejected_invalid + self._rejected_gated,
            ambiguous=True,
            alternative_ne=None,
            **self._path_loss_fields(theta, cov_full),
        )

    def _path_loss_fields(self, theta: FloatArray, cov_full: FloatArray) -> dict[str, Any]:
        """The Estimate's P0 / n fields: estimates and marginal 1-σ (nominal and 0 when known)."""
        model = self._model
        if not isinstance(model, RssModel):
            return {}
        p0, n = self._state.params(theta)
        sig = {"p0": 0.0, "n": 0.0}
        for i, name in enumerate(self._state.free):
            sig[name] = math.sqrt(max(float(cov_full[2 + i, 2 + i]), 0.0))
        return {"p0_dbm": p0, "p0_sigma_db": sig["p0"], "path_loss_exponent": n,
                "path_loss_exponent_sigma": sig["n"]}

    def _honest(self, sensors: FloatArray, z: FloatArray, best: Candidate,
                cov_full: FloatArray) -> tuple[float, FloatArray, float]:
        """(the readings' variance factor for the gate, the covariance, its widening) at the best
        fix (:func:`companion.estimation.correlated.honest_covariance`); without inflation (1,
        A⁻¹, 1)."""
        if not self.inflate_covariance:
            return 1.0, cov_full, 1.0
        return honest_covariance(self._state, self._model.sigma, sensors, z, best.x, best.cost, cov_full,
                                 huber_k=self.huber_k, shadowing_m=self.shadowing_m,
                                 shadowing_db=self.shadowing_db, prior_count=self._prior.count)

    def _note_pull(self, pulled: bool) -> None:
        """Count solves held on the box's edge; warn once per episode after PULL_WARN_AFTER."""
        if not pulled:
            self._pull_run = 0
            return
        self._pull_run += 1
        if self._pull_run == PULL_WARN_AFTER:
            best = self._best
            where = "" if best is None else f" (fix held at {best.x[0]:.1f}, {best.x[1]:.1f} m)"
            log.warning(
                "beacon outside the search area? the data have pulled the estimate against the "
                "area's edge for %d solves in a row%s", self._pull_run, where)

    def _publish(self, sensors: FloatArray, z: FloatArray) -> None:
        best = self._best
        if best is None:  # pragma: no cover - _solve always sets it on this path
            return
        state = self._state
        noise2, cov_full, scale2 = self._honest(sensors, z, best, full_covariance(best.info, state))
        self._noise_scale2 = noise2
        cov = cov_full if state.dim == 2 else np.array(cov_full[:2, :2])
        alt = self._alt
        ambiguous = alt is not None and alt.cost - best.cost < self.ambiguity_chi2
        alternative: tuple[float, float] | None = None
        if ambiguous and alt is not None:
            d = alt.x[:2] - best.x[:2]
            cov = cov + np.outer(d, d)  # 1-σ ellipse reaches the mirror point
            if state.dim > 2:
                cov_full = np.array(cov_full)
                cov_full[:2, :2] = cov
            alternative = (float(alt.x[0]), float(alt.x[1]))
        pulled = best.at_bound
        self._note_pull(pulled)
        self._theta = best.x
        self._cov_full = cov if state.dim == 2 else cov_full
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
            converged=best.converged and not ambiguous and not pulled,
            rejected=self._rejected_invalid + self._rejected_gated,
            ambiguous=ambiguous,
            alternative_ne=alternative,
            outside_area_pull=pulled,
            cov_scale=scale2,
            **self._path_loss_fields(best.x, cov_full),
        )
