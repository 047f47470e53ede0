"""Extended Kalman filter on the static target [north, east], seeded by least squares.

The thin class over :func:`companion.estimation.kalman.ekf_predict` and
:func:`companion.estimation.kalman.ekf_update`: it keeps x, P, the counters and the last
innovation, and delegates the first fix (and any re-bootstrap) to a
:class:`companion.estimation.least_squares.LeastSquaresEstimator`. With an RSS model whose path
loss is unknown the state is the least-squares estimator's θ = [north, east, P0?, n?] and the
published covariance the position block of P (its marginal).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import replace
from typing import Any

import numpy as np

from companion.estimation._base import (
    NAN,
    Counted,
    accepted_result,
    check_positive_int,
    invalid_reason,
    rejected_result,
)
from companion.estimation.kalman import ekf_predict, ekf_update, innovation
from companion.estimation.least_squares import PULL_WARN_AFTER, LeastSquaresEstimator
from companion.estimation.types import Estimate, FloatArray, Measurement, UpdateResult
from companion.maths.measurement import MeasurementModel, RssModel

__all__ = ["EKF_SEED_FRACTION", "NIS_WINDOW", "EkfEstimator"]

log = logging.getLogger(__name__)

#: Accepted updates whose normalised innovation squares ν²/S give the noise scale that widens the
#: published covariance (``inflate_covariance``); at least a tenth of them before it is used.
NIS_WINDOW = 200

#: With an unknown path loss the filter takes over from least squares once the position's 1-σ is
#: below this fraction of the distance from the sensor (see ``EkfEstimator._well_seeded``).
EKF_SEED_FRACTION = 0.05


class EkfEstimator(Counted):
    """Extended Kalman filter on the static target [north, east], seeded by least squares.

    An EKF cannot resolve the mirror ambiguity (it linearises around one side), so until the
    internal :class:`LeastSquaresEstimator` (same options) reports an established fix from at
    least ``init_measurements`` accepted measurements, updates go to it and :meth:`estimate`
    returns its estimate. Then the filter starts from that fix (x, P) and runs
    predict (P += q·Δt on the position) / update (Joseph form, see :func:`ekf_update`), with
    the same Mahalanobis gate. After ``max_consecutive_gated`` consecutive gated measurements it
    goes back to bootstrapping, seeded with those measurements.

    The least-squares options ``area`` and ``inflate_covariance`` apply here too: the state is
    projected into the area's box after each update (``outside_area_pull`` when the position had
    to be moved), and the published covariance is widened by max(1, mean ν²/S) over the last
    NIS_WINDOW accepted updates and the noise in the gate by the same factor.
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
        check_positive_int("init_measurements", init_measurements)
        self._model = model
        self.process_noise_m2_s = float(process_noise_m2_s)
        self.init_measurements = int(init_measurements)
        self._nls_options = dict(nls_options)
        self._boot_template = LeastSquaresEstimator(model, **nls_options)  # validates options
        self.gate_k = self._boot_template.gate_k
        self.max_consecutive_gated = self._boot_template.max_consecutive_gated
        self._state = self._boot_template.state_model
        self.inflate_covariance = self._boot_template.inflate_covariance
        self.reset()

    def reset(self) -> None:
        self._boot: LeastSquaresEstimator | None = LeastSquaresEstimator(
            self._model, **self._nls_options
        )
        self._x: FloatArray | None = None
        self._p: FloatArray | None = None
        self._t_last = NAN
        self._gated_recent: deque[Measurement] = deque(maxlen=self.max_consecutive_gated)
        self._recoveries = 0
        self._accepted = 0
        self._rejected_invalid = 0
        self._rejected_gated = 0
        self._last: UpdateResult | None = None
        self._estimate: Estimate | None = None
        self._nis: deque[float] = deque(maxlen=NIS_WINDOW)
        self._pulled = False
        self._pull_run = 0

    @property
    def initialised(self) -> bool:
        """True once the filter runs on its own (after the least-squares bootstrap)."""
        return self._x is not None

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
        reason = invalid_reason(self._model, m)
        if reason is not None:
            res = self._count(rejected_result("invalid", reason, None))
            self._publish()
            return res
        if self._x is None or self._p is None:  # pragma: no cover - boot is None => initialised
            raise RuntimeError("EKF not initialised")
        dt = max(float(m.time_s) - self._t_last, 0.0)
        # predict: static target, x⁻ = x, P⁻ = P + q Δt I (on the position only)
        state = self._state
        q = self.process_noise_m2_s * dt * np.eye(2)
        if state.dim > 2:
            q_full = np.zeros((state.dim, state.dim))
            q_full[:2, :2] = q
            q = q_full
        x_pred, p_pred = ekf_predict(self._x, self._p, q)
        sensor = m.sensor_ned
        z_pred = state.predict(sensor, x_pred)
        h = state.jacobian(sensor, x_pred)
        r_var = self._model.sigma**2 * self._noise_scale2()
        inn = innovation(float(m.value), z_pred, h, p_pred, r_var)
        if inn.mahalanobis > self.gate_k:
            self._gated_recent.append(m)
            if len(self._gated_recent) >= self.max_consecutive_gated:
                return self._rebootstrap()
            res = self._count(
                rejected_result(
                    "gated", f"normalised innovation {inn.mahalanobis:.2f} > {self.gate_k:g}", inn
                )
            )
            self._publish()
            return res
        self._gated_recent.clear()
        # update: ν, S, K = P Hᵀ/S, x⁺ = x⁻ + Kν, Joseph-form P⁺
        step = ekf_update(x_pred, p_pred, float(m.value), z_pred=z_pred, h=h, r_var=r_var)
        self._x = state.clip(step.x)  # the search area (and the parameters' bounds) as a box
        self._pulled = bool(np.any(self._x[:2] != step.x[:2]))
        self._note_pull()
        self._p = step.p
        if self.inflate_covariance:
            self._nis.append(inn.nu * inn.nu / (inn.s - r_var + self._model.sigma**2))
        self._t_last = float(m.time_s)
        res = self._count(accepted_result(inn))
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
        full = boot.state_estimate()
        if (boot.established and boot.accepted >= self.init_measurements and not est.ambiguous
                and full is not None and self._well_seeded(est, m)):
            if self._state.dim == 2:
                self._x, self._p = est.position_ne, np.array(est.cov)
            else:
                self._x, self._p = full
            self._t_last = est.time_s
            self._boot = None
            self._nis.clear()
        return res

    def _well_seeded(self, est: Estimate, m: Measurement) -> bool:
        """With an unknown path loss, hand over only a fix that is good enough to linearise at.

        P0, n and the range trade off along a valley that a linearised filter started far from
        the truth does not get out of: wait until the position's 1-σ is below EKF_SEED_FRACTION
        of the distance to the latest sensor position. (A position-only state starts as before.)
        """
        if self._state.dim == 2:
            return True
        d = math.hypot(est.north_m - m.sensor_north_m, est.east_m - m.sensor_east_m)
        return est.sigma_m < EKF_SEED_FRACTION * max(d, abs(m.sensor_down_m))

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

    def _noise_scale2(self) -> float:
        """max(1, mean ν²/S) over the recent accepted updates (1 without inflation or data)."""
        if not self.inflate_covariance or len(self._nis) < NIS_WINDOW // 10:
            return 1.0
        return max(1.0, float(np.mean(self._nis)))

    def _note_pull(self) -> None:
        self._pull_run = self._pull_run + 1 if self._pulled else 0
        if self._pull_run == PULL_WARN_AFTER and self._x is not None:
            log.warning("beacon outside the search area? the data have pulled the estimate against "
                        "the area's edge for %d updates in a row (fix held at %.1f, %.1f m)",
                        self._pull_run, self._x[0], self._x[1])

    def _publish(self) -> None:
        if self._x is None or self._p is None:
            return
        scale = self._noise_scale2()
        p = self._p if scale == 1.0 else scale * self._p
        extra: dict[str, Any] = {}
        if isinstance(self._model, RssModel):
            p0, n = self._state.params(self._x)
            sig = {"p0": 0.0, "n": 0.0}
            for i, name in enumerate(self._state.free):
                sig[name] = math.sqrt(max(float(p[2 + i, 2 + i]), 0.0))
            extra = {"p0_dbm": p0, "p0_sigma_db": sig["p0"], "path_loss_exponent": n,
                     "path_loss_exponent_sigma": sig["n"]}
        self._estimate = Estimate(
            north_m=float(self._x[0]),
            east_m=float(self._x[1]),
            cov=p if self._state.dim == 2 else p[:2, :2],
            n_measurements=self._accepted,
            time_s=self._t_last,
            converged=not self._pulled,
            rejected=self._rejected_invalid + self._rejected_gated,
            ambiguous=False,
            alternative_ne=None,
            outside_area_pull=self._pulled,
            cov_scale=scale,
            **extra,
        )
